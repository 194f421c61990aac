"""Real ArduCopter SITL flying on the plant as its JSON physics (``--model JSON``).

One plant (:class:`JsonPhysicsServer` in a thread of this process, so its clock and
counters can be read) serves ArduCopter ``-I 1`` on 127.0.0.1:9012; ArduCopter's
MAVLink goes to 127.0.0.1:14651 (``--serial0 udpclient``), where pymavlink listens.
The vehicle is the hinged trainer at rest with a yaw of 0.5 rad (NED), so the
attitude ArduCopter's estimator reports can be compared with the plant's.

Shown, in order: ArduCopter runs on the plant's clock; its ATTITUDE is the plant's;
its EKF sets the origin at the configured home (the time it takes is printed); a
restarted ArduCopter (killed, started again: frame_count goes back) is detected and
the plant reset. ArduCopter is stopped (SIGKILL of its process group) before the plant.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from sitl_plant.backends.ardupilot_json import (
    JsonPhysics,
    JsonPhysicsServer,
    JsonServerConfig,
    json_port,
    sitl_parameter_file,
)
from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.utils.firmware import arducopter_dir, needs_arducopter

pytestmark = needs_arducopter

INSTANCE = 1
MAVLINK_PORT = 14651
HOME = (47.397742, 8.545594, 488.0)
YAW_NED = 0.5  # rad; the paper's frame has psi = -yaw
SPEEDUP = 2
#: wall seconds ArduCopter may take from start to its EKF origin (measured about 10 s at speedup 2)
ORIGIN_TIMEOUT_S = 60.0


def _start_arducopter(workdir: Path, extra_parm: str = "") -> subprocess.Popen[bytes]:
    """ArduCopter on the JSON physics of instance 1, with the physics' SITL parameters
    (:func:`sitl_parameter_file`) and ``extra_parm`` (lines of a ``.parm`` file) after the
    SITL defaults."""
    ap = arducopter_dir()
    assert ap is not None
    (workdir / "ffb_sitl.parm").write_text(sitl_parameter_file())
    defaults = f"{ap / 'copter.parm'},{workdir / 'ffb_sitl.parm'}"
    if extra_parm:
        (workdir / "extra.parm").write_text(extra_parm)
        defaults += f",{workdir / 'extra.parm'}"
    home = ",".join(str(v) for v in (*HOME, 0))
    return subprocess.Popen(
        [
            str(ap / "arducopter"),
            "--model",
            "JSON:127.0.0.1",
            "--speedup",
            str(SPEEDUP),
            "--defaults",
            defaults,
            "-w",
            "-I",
            str(INSTANCE),
            "--home",
            home,
            "--serial0",
            f"udpclient:127.0.0.1:{MAVLINK_PORT}",
            "--serial1",
            "none",
            "--serial2",
            "none",
        ],
        cwd=workdir,
        stdout=(workdir / "arducopter.log").open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _kill(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL the process group (ArduCopter ignores SIGTERM while its physics is silent)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)


@dataclass
class Rig:
    physics: JsonPhysics
    server: JsonPhysicsServer
    thread: threading.Thread
    mav: Any
    arducopter: subprocess.Popen[bytes]
    started: float
    tmp: Path

    def stop_physics(self) -> None:
        """Stop the physics server (after ArduCopter)."""
        self.server.stop.set()
        self.thread.join(10)
        assert not self.thread.is_alive()

    def recv(self, kind: str, timeout_s: float) -> Any:
        """The next message of type ``kind`` (None after ``timeout_s`` wall seconds)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.mav.recv_match(type=[kind, "HEARTBEAT"], blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT" and not getattr(self, "_asked", False):
                self.ask_streams()
            if msg.get_type() == kind:
                return msg
        return None

    def ask_streams(self) -> None:
        """A ground station's HEARTBEAT and the streams this test reads."""
        self._asked = True
        m = self.mav.mav
        m.heartbeat_send(6, 8, 0, 0, 0)  # GCS, invalid autopilot
        for msg_id, hz in (
            (30, 20.0),
            (33, 5.0),
            (2, 2.0),
            (49, 1.0),
        ):  # ATTITUDE, GPI, SYSTEM_TIME, ORIGIN
            m.command_long_send(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)

    def restart_arducopter(self, extra_parm: str = "") -> None:
        """Kill ArduCopter, forget what it sent, start a new one (fresh directory)."""
        _kill(self.arducopter)
        time.sleep(0.3)
        while self.mav.recv_match(blocking=False) is not None:
            pass
        workdir = self.tmp / f"ap{time.monotonic_ns()}"
        workdir.mkdir()
        self._asked = False
        self.arducopter = _start_arducopter(workdir, extra_parm)


def _serve(physics: JsonPhysics) -> tuple[JsonPhysicsServer, threading.Thread]:
    server = JsonPhysicsServer(physics, JsonServerConfig(port=json_port(9002, INSTANCE)))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    return server, thread


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    tmp = tmp_path_factory.mktemp("ardupilot_json")
    physics = JsonPhysics(
        PlantConfig(vehicle="quadrotor", initial_attitude=(0.0, 0.0, -YAW_NED)),
        SensorConfig(home=HOME),
    )
    server, thread = _serve(physics)
    mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{MAVLINK_PORT}", source_system=255)
    workdir = tmp / "ap0"
    workdir.mkdir()
    r = Rig(physics, server, thread, mav, _start_arducopter(workdir), time.monotonic(), tmp)
    try:
        yield r
    finally:
        _kill(r.arducopter)  # ArduCopter first, then the physics
        r.stop_physics()
        mav.close()
        for log in tmp.glob("*/arducopter.log"):
            tail = log.read_bytes()[-600:].decode(errors="replace")
            print(f"--- {log}:\n{tail}")


def test_arducopter_runs_on_the_plants_clock(rig: Rig) -> None:
    first = rig.recv("ATTITUDE", 30.0)
    assert first is not None, "no ATTITUDE from ArduCopter within 30 s"
    offsets = []
    steps0, boot0 = rig.physics.counters.steps, first.time_boot_ms / 1e3
    t_end = time.monotonic() + 6.0
    while time.monotonic() < t_end:
        msg = rig.recv("ATTITUDE", 2.0)
        assert msg is not None
        offsets.append(rig.physics.time_s - msg.time_boot_ms / 1e3)
    c = rig.physics.counters
    print(
        f"plant time - ATTITUDE time: {min(offsets) * 1e3:.1f} .. {max(offsets) * 1e3:.1f} ms "
        f"over {len(offsets)} messages; {c.steps} steps, {c.repeats} repeats, rate {rig.physics.rate_hz} Hz"
    )
    # ArduCopter's boot clock is the physics time (plus the time the message took to reach us)
    assert all(-0.005 <= o <= 0.25 for o in offsets), offsets
    assert max(offsets) - min(offsets) < 0.2
    # one step per frame: ArduCopter's clock advanced by the plant's steps (at least 1 s of
    # physics in these 6 s of wall time, even on a loaded machine)
    steps = c.steps - steps0
    assert steps >= rig.physics.rate_hz
    assert msg.time_boot_ms / 1e3 - boot0 == pytest.approx(steps / rig.physics.rate_hz, abs=0.25)
    assert c.malformed == 0 and c.restarts == 0
    pwm, u = rig.physics.last_pwm, rig.physics.plant.u_applied  # type: ignore[union-attr]
    print(f"disarmed ArduCopter's PWM {pwm[:8]} us -> trainer voltages {u} V")
    assert len(pwm) == 16 and len(set(u)) == 1  # the four rotors alike: no torque at rest


def test_arducopters_attitude_is_the_plants(rig: Rig) -> None:
    msg = rig.recv("ATTITUDE", 10.0)
    assert msg is not None
    print(f"ArduCopter ATTITUDE roll {msg.roll:.5f} pitch {msg.pitch:.5f} yaw {msg.yaw:.5f} rad")
    assert abs(msg.roll) < math.radians(0.5) and abs(msg.pitch) < math.radians(0.5)
    # yaw from its compass (ArduPilot's own field model at home) and the plant's attitude
    assert abs(math.remainder(msg.yaw - YAW_NED, 2 * math.pi)) < math.radians(3.0)


def test_ekf_origin_and_position_at_the_configured_home(rig: Rig) -> None:
    origin = rig.recv("GPS_GLOBAL_ORIGIN", ORIGIN_TIMEOUT_S)
    took = time.monotonic() - rig.started
    assert origin is not None, f"no EKF origin within {ORIGIN_TIMEOUT_S} s"
    print(
        f"EKF origin {took:.1f} s (wall) after ArduCopter's start, plant time {rig.physics.time_s:.1f} s"
    )
    assert origin.latitude / 1e7 == pytest.approx(HOME[0], abs=1e-6)
    assert origin.longitude / 1e7 == pytest.approx(HOME[1], abs=1e-6)
    assert origin.altitude / 1e3 == pytest.approx(HOME[2], abs=0.5)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        gpi = rig.recv("GLOBAL_POSITION_INT", 2.0)
        if gpi is not None and gpi.lat != 0:
            break
    assert gpi is not None and gpi.lat != 0
    north = (gpi.lat / 1e7 - HOME[0]) * 111_195.0
    east = (gpi.lon / 1e7 - HOME[1]) * 111_195.0 * math.cos(math.radians(HOME[0]))
    assert math.hypot(north, east) < 1.0, (north, east)  # metres from home: the trainer's pivot
    assert gpi.alt / 1e3 == pytest.approx(HOME[2], abs=1.0)


def test_a_restarted_arducopter_is_detected_and_the_plant_reset(rig: Rig) -> None:
    """The new ArduCopter sends the 32-channel packet (SERVO_32_ENABLE 1) and runs its
    physics at 1000 Hz (SIM_RATE_HZ 1000: it walks its frame_rate there 1 Hz per frame)."""
    before = rig.physics.time_s
    assert before > 5.0
    rig.restart_arducopter("SERVO_32_ENABLE 1\nSIM_RATE_HZ 1000\n")
    deadline = time.monotonic() + 30.0
    msg = None
    while time.monotonic() < deadline and msg is None:
        msg = rig.recv("ATTITUDE", 1.0)
    assert msg is not None, "no ATTITUDE from the restarted ArduCopter within 30 s"
    c = rig.physics.counters
    print(
        f"restart: plant time {before:.1f} s -> {rig.physics.time_s:.1f} s, restarts {c.restarts}, "
        f"frame rate {rig.physics.rate_hz} Hz after {c.rate_changes} changes"
    )
    assert c.restarts == 1 and c.malformed == 0
    assert len(rig.physics.last_pwm) == 32  # the 32-channel packet, magic 29569
    assert rig.physics.rate_hz == 1000 and c.rate_changes >= 1
    assert rig.physics.time_s < before  # reset, then counting from 0 again
    assert msg.time_boot_ms / 1e3 < before
    assert abs(msg.roll) < math.radians(0.5) and abs(msg.pitch) < math.radians(0.5)


def test_the_trirotor_stands_on_the_ground_under_a_disarmed_arducopter(rig: Rig) -> None:
    """ArduCopter restarted on a tri-rotor plant: it stands level at home, not crashed."""
    _kill(rig.arducopter)
    rig.stop_physics()
    rig.physics = JsonPhysics(PlantConfig(vehicle="trirotor"), SensorConfig(home=HOME))
    rig.server, rig.thread = _serve(rig.physics)
    rig.restart_arducopter()
    msg = rig.recv("ATTITUDE", 30.0)
    assert msg is not None, "no ATTITUDE from ArduCopter on the tri-rotor within 30 s"
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:
        msg = rig.recv("ATTITUDE", 2.0) or msg
    plant = rig.physics.plant
    assert plant is not None
    print(
        f"tri-rotor: plant time {rig.physics.time_s:.1f} s, on the ground {plant.on_ground}, "
        f"crashed {plant.crash_reason}, PWM {rig.physics.last_pwm[:6]} us -> setpoints "
        f"{[round(u, 3) for u in plant.u_applied]}; ATTITUDE roll {msg.roll:.5f} pitch {msg.pitch:.5f}"
    )
    assert rig.physics.time_s > 3.0
    assert plant.on_ground and not plant.crashed
    assert plant.u_applied[:3] == [0.0, 0.0, 0.0]  # motor outputs at their minimum: stopped
    assert abs(msg.roll) < math.radians(0.5) and abs(msg.pitch) < math.radians(0.5)
