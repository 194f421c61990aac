"""The exported Lua script inside the real ArduCopter 4.6.3 SITL (``--model quad``), through MAVLink.

One firmware start for the module: the tri-rotor's script and ``.parm`` from ``ffb export
ardupilot-lua --vehicle trirotor --out DIR/`` (``SCR_ENABLE 1`` is in the ``.parm``, given as
a ``--defaults`` file, so scripting runs from the first boot). A ground-station link on
``udpin:127.0.0.1:14752`` (system 255) arms the vehicle; the companion's packets are
SET_ACTUATOR_CONTROL_TARGET packed as system 1 component 191 on the same socket. The
outputs are read in SERVO_OUTPUT_RAW (asked at 100 Hz). The tests run in file order on
one vehicle: disarmed first, then armed.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from companion.ardupilot.parameters import parse_parm
from companion.cli import main
from tests.utils.arducopter import ArduCopterSitl, GroundLink, M
from tests.utils.firmware import needs_arducopter

pytestmark = needs_arducopter

PORT = 14752
COMMANDED = [0.25, 0.5, 0.75, -0.5, 0.0, 0.5]
#: The tri-rotor's default map: PWM 1000..2000 over [0, 1] (motors) and [-1, 1] (servos).
COMMANDED_PWM = [1250, 1500, 1750, 1250, 1500, 1750]
SERVO_RATE_HZ = 100.0
TIMEOUT_MS = 100


class Vehicle:
    def __init__(self, tmp: Path) -> None:
        self.out = tmp / "export"
        self.out.mkdir()
        assert (
            main(["export", "ardupilot-lua", "--vehicle", "trirotor", "--out", f"{self.out}/"]) == 0
        )
        self.script = self.out / "ffb_actuators.lua"
        self.parm = self.out / "ffb_actuators.parm"
        self.sitl = ArduCopterSitl(tmp / "run", PORT, defaults=[self.parm], scripts=[self.script])
        self.gcs = GroundLink(PORT)
        self.companion = apm.MAVLink(None, 1, 191)

    def send(self, controls, system: int = 1, component: int = 191, target: int = 1) -> None:
        mav = (
            self.companion
            if (system, component) == (1, 191)
            else apm.MAVLink(None, system, component)
        )
        values = list(controls) + [0.0] * (8 - len(controls))
        msg = apm.MAVLink_set_actuator_control_target_message(
            int(time.monotonic() * 1e6), 0, target, 0, values
        )
        self.gcs.conn.write(msg.pack(mav))

    def stream(self, controls, seconds: float, rate_hz: float = 100.0, **source) -> float:
        """Send ``controls`` at ``rate_hz`` for ``seconds``; returns the last send time."""
        end = time.monotonic() + seconds
        last = time.monotonic()
        while time.monotonic() < end:
            self.send(controls, **source)
            last = time.monotonic()
            self.gcs.pump(1.0 / rate_hz)
        return last

    def outputs(self) -> list[int]:
        so = self.gcs.seen["SERVO_OUTPUT_RAW"][-1][1]
        return [getattr(so, f"servo{i}_raw") for i in range(1, 7)]

    def outputs_since(self, t: float) -> list[tuple[float, list[int]]]:
        return [
            (at, [getattr(m, f"servo{i}_raw") for i in range(1, 7)])
            for at, m in self.gcs.seen["SERVO_OUTPUT_RAW"]
            if at >= t
        ]

    def named(self, name: str) -> float | None:
        values = [m.value for _, m in self.gcs.seen.get("NAMED_VALUE_FLOAT", []) if m.name == name]
        return values[-1] if values else None

    def report_after_sent(self, name: str = "ffb_rej", seconds: float = 5.0) -> None:
        """Until a counter report of the script (its ``name`` value) that counts everything
        sent so far: ArduCopter hands the script what arrives on the link in order, so the
        packets sent before a REQUEST_MESSAGE are in the script's queue when the request is
        answered; the script's update that sends the first report after that answer may have
        read its queue before it, the update of the next report read it after. At most
        ``seconds`` (reports come every second)."""
        assert self.gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYSTEM_TIME) is not None
        answered = len(self.gcs.seen.get("NAMED_VALUE_FLOAT", []))

        def reported() -> bool:
            after = [m.name for _, m in self.gcs.seen.get("NAMED_VALUE_FLOAT", [])[answered:]]
            starts = [i for i, n in enumerate(after) if n == "ffb_acc"]  # each report's first
            return len(starts) >= 2 and name in after[starts[1] :]

        assert self.gcs.pump(seconds, reported), f"no {name} report within {seconds:g} s"

    def armed(self) -> bool:
        hb = [m for _, m in self.gcs.seen["HEARTBEAT"] if m.get_srcComponent() == 1][-1]
        return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    v = Vehicle(tmp_path_factory.mktemp("arducopter_lua"))
    v.sitl.start()
    try:
        assert v.gcs.wait_text("ffb: actuator script running", 40.0), v.gcs.texts
        assert v.gcs.set_interval(M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, SERVO_RATE_HZ) == 0
        v.gcs.pump(1.0)
        yield v
    finally:
        v.sitl.stop()
        v.gcs.close()


def test_every_parameter_of_the_parm_exists_and_reads_back_as_written(vehicle):
    wanted = parse_parm(vehicle.parm.read_text())
    assert len(wanted) >= 15
    got = {name: vehicle.gcs.param(name) for name in wanted}
    assert got == wanted


def test_the_script_starts_and_reports_itself(vehicle):
    assert any(t == "ffb: actuator script running" for _, t in vehicle.gcs.texts)
    assert not any(t.startswith("Lua:") for _, t in vehicle.gcs.texts), vehicle.gcs.texts


def test_companion_check_prints_version_verdict_rates_got_and_the_script_s_report(vehicle):
    """``ffb companion --check`` on the port the ground link holds (closed for it, then
    reopened), early: before ArduCopter has a home, so it sends no LOCAL_POSITION_NED."""
    vehicle.gcs.close()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "companion",
            "--check",
            "--profile",
            "autopilot",
            "--output",
            "ardupilot_lua",
            "--vehicle",
            "trirotor",
            "--mavlink",
            f"udpin:127.0.0.1:{PORT}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).parents[2],
    )
    out = proc.stdout
    assert proc.returncode == 0, (out, proc.stderr)
    lines = out.splitlines()
    assert "version: 4.6.3" in lines, out
    assert "output ardupilot_lua: honoured" in out, out
    att = next(line for line in lines if line.startswith("stream ATTITUDE:"))
    assert float(att.split()[2]) >= 200.0, att  # asked 250 Hz
    # the real firmware sends no LOCAL_POSITION_NED on the ground: said with the rate got
    assert "stream LOCAL_POSITION_NED: 0.0 Hz (requested 250 Hz)" in lines, out
    got = next(line for line in lines if line.startswith("rates got:"))
    assert "LOCAL_POSITION_NED 0 Hz, asked 250 Hz" in got, got
    assert "refusing: LOCAL_POSITION_NED does not arrive" in got, got  # the tri-rotor needs it
    script = next(line for line in lines if line.startswith("Lua script:"))
    assert script.startswith("Lua script: running ("), script
    rate = float(script.split("(")[1].split()[0])
    assert 100.0 <= rate <= 600.0, script
    print(out)
    vehicle.gcs = GroundLink(PORT)
    assert vehicle.gcs.pump(5.0, vehicle.gcs.heard)
    assert vehicle.gcs.set_interval(M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, SERVO_RATE_HZ) == 0
    vehicle.gcs.pump(1.0)


def test_disarmed_the_companion_s_commands_are_not_applied(vehicle):
    assert not vehicle.armed()
    before = vehicle.outputs()
    t = time.monotonic()
    vehicle.stream(COMMANDED, 0.5)
    during = vehicle.outputs_since(t)
    assert len(during) >= 20
    assert all(out == before for _, out in during), (before, during[-1])
    assert before[:3] == [1000, 1000, 1000]  # the motor library's disarmed minimum


def test_armed_as_a_ground_station_arms(vehicle):
    # the wait for the pre-arm checks runs at speedup 1 (the rig's fast boot, GroundLink.
    # fast_forward_to_prearm, is left off here: with it two CI runs each failed one of this
    # module's stream checks, a SERVO_OUTPUT_RAW sample inside a stream not the commanded PWM,
    # though 13 runs of the module alone passed; the cause is not known)
    deadline = time.monotonic() + 60.0
    result = None
    while time.monotonic() < deadline:
        result = vehicle.gcs.arm(True)
        if result == M.MAV_RESULT_ACCEPTED:
            break
        vehicle.gcs.pump(2.0)  # EKF and sensor checks settle about 20 s after boot
    assert result == M.MAV_RESULT_ACCEPTED
    assert vehicle.gcs.pump(3.0, vehicle.armed)


def test_decodes_the_companion_s_messages_to_the_mapped_pwm(vehicle):
    t = time.monotonic()
    vehicle.stream(COMMANDED, 0.6)
    seen = vehicle.outputs_since(t + 0.2)
    assert seen and all(out == COMMANDED_PWM for _, out in seen), seen[-1]
    vehicle.report_after_sent("ffb_app")  # the counters (reported every second) after it
    assert vehicle.named("ffb_acc") is not None and vehicle.named("ffb_acc") >= 55
    assert vehicle.named("ffb_app") >= 40


def test_a_silent_companion_releases_the_outputs_within_the_timeout_and_says_so(vehicle):
    """Counted in ArduCopter's clock, the one the script's timeout counts in (SERVO_OUTPUT_RAW's
    ``time_usec``; ArduCopter's own physics may run it faster than the wall's while it
    catches up after falling behind): from the last sample sent before the last command
    (so up to one sample interval early) to the first sample with the motors released."""
    last = vehicle.stream(COMMANDED, 0.5)
    vehicle.gcs.pump(0.5)
    after = vehicle.outputs_since(last)
    released_at = next(at for at, out in after if out[:3] != COMMANDED_PWM[:3])
    samples = vehicle.gcs.seen["SERVO_OUTPUT_RAW"]
    before_last = [m for at, m in samples if at <= last][-1]
    released = next(m for at, m in samples if at == released_at)
    delay_ms = 1e-3 * (released.time_usec - before_last.time_usec)
    wall_ms = 1e3 * (released_at - last)
    # the script's timeout, one scheduler pass (400 Hz) and one SERVO_OUTPUT_RAW interval
    assert delay_ms <= TIMEOUT_MS + 2.5 + 1e3 / SERVO_RATE_HZ + 25.0, (delay_ms, wall_ms)
    assert delay_ms >= TIMEOUT_MS - 1e3 / SERVO_RATE_HZ, (delay_ms, wall_ms)  # held until then
    final = after[-1][1]
    assert final[3:] == [1500, 1500, 1500]  # the servos centred by the script
    assert all(pwm < 1250 for pwm in final[:3])  # the motors back with ArduPilot (idle)
    assert any(
        t == "ffb: companion silent, outputs released" for at, t in vehicle.gcs.texts if at > last
    )
    print(
        f"released {delay_ms:.1f} ms of ArduCopter's clock after the last command "
        f"({wall_ms:.1f} ms wall)"
    )


@pytest.mark.parametrize(
    "source",
    [
        {"system": 2, "component": 191},
        {"system": 1, "component": 200},
    ],
    ids=["other-system", "other-component"],
)
def test_packets_from_others_are_ignored(vehicle, source):
    """Delivered to the script, which counts and drops them."""
    vehicle.gcs.pump(0.3)
    before = vehicle.outputs()
    rejected = vehicle.named("ffb_rej") or 0.0
    t = time.monotonic()
    vehicle.stream(COMMANDED, 0.4, **source)
    assert all(out == before for _, out in vehicle.outputs_since(t)), before
    vehicle.report_after_sent("ffb_rej")
    assert vehicle.named("ffb_rej") >= rejected + 30


@pytest.mark.parametrize(
    "source",
    [{"system": 1, "component": 1}, {"target": 7}],
    ids=["as-the-autopilot", "other-target"],
)
def test_packets_the_router_drops_never_reach_the_script(vehicle, source):
    """ArduPilot's MAVLink routing drops a packet from its own system/component (1/1) and
    does not hand one addressed to another system to its scripts."""
    vehicle.gcs.pump(0.3)
    before = vehicle.outputs()
    rejected = vehicle.named("ffb_rej")
    t = time.monotonic()
    vehicle.stream(COMMANDED, 0.4, **source)
    assert all(out == before for _, out in vehicle.outputs_since(t)), before
    vehicle.report_after_sent("ffb_rej")
    assert vehicle.named("ffb_rej") == rejected


def test_all_nan_is_the_companion_s_release(vehicle):
    vehicle.stream(COMMANDED, 0.3)
    t = time.monotonic()
    vehicle.stream([math.nan] * 8, 0.1)
    vehicle.gcs.pump(0.3)
    assert vehicle.outputs()[3:] == [1500, 1500, 1500]
    assert any(
        txt == "ffb: outputs released by the companion" for at, txt in vehicle.gcs.texts if at >= t
    )


def test_exported_with_allow_disarmed_it_applies_while_disarmed(vehicle):
    assert vehicle.gcs.arm(False) == M.MAV_RESULT_ACCEPTED
    assert vehicle.gcs.pump(3.0, lambda: not vehicle.armed())
    bench = vehicle.out / "bench"
    assert (
        main(
            [
                "export",
                "ardupilot-lua",
                "--vehicle",
                "trirotor",
                "--allow-disarmed",
                "--out",
                f"{bench}/",
            ]
        )
        == 0
    )
    shutil.copy(bench / "ffb_actuators.lua", vehicle.sitl.workdir / "scripts" / "ffb_actuators.lua")
    t = time.monotonic()
    # MAV_CMD_SCRIPTING, SCRIPTING_CMD_STOP_AND_RESTART: the scripts are loaded again
    assert vehicle.gcs.command(42701, 3) == M.MAV_RESULT_ACCEPTED
    assert vehicle.gcs.pump(
        10.0,
        lambda: any(
            txt == "ffb: actuator script running" for at, txt in vehicle.gcs.texts if at > t
        ),
    )
    t = time.monotonic()
    vehicle.stream(COMMANDED, 0.6)
    assert not vehicle.armed()
    seen = vehicle.outputs_since(t + 0.2)
    assert seen and all(out == COMMANDED_PWM for _, out in seen), seen[-1]
