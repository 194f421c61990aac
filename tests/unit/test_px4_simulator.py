"""The plant as PX4's simulator (sitl_plant/backends/px4_simulator.py), against a fake PX4.

The fake PX4 is a TCP client speaking simulator_mavlink as PX4 does: HEARTBEAT and
SET_MESSAGE_INTERVAL first, then one HIL_ACTUATOR_CONTROLS per HIL_SENSOR, stamped with
the sensor's ``time_usec``.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from mavlink_defs import load_dialect
from sitl_plant.backends.px4_simulator import (
    N_CONTROLS,
    Px4SimulatorConfig,
    Px4SimulatorServer,
    map_controls,
    output_to_setpoint,
)
from sitl_plant.plant import Plant, PlantConfig
from vehicle_defs.outputs import Output, default_outputs

D = load_dialect()


class FakePx4:
    """A TCP client that talks to the plant as PX4's simulator_mavlink does.

    :meth:`synced` answers the first HIL_SENSOR and returns the one now awaiting an answer
    (the plant runs on without waiting until PX4's first answer); :meth:`step` answers it
    and returns the next. Every other message lands in :attr:`seen`.
    """

    def __init__(self, address: tuple[str, int], hsq_interval_us: float = 5000.0) -> None:
        self.sock = socket.create_connection(address, timeout=5)
        self.mav = D.MAVLink(None, 2, 1)
        self.mav.robust_parsing = True
        self.pending: list = []
        self.seen: list = []
        self.current = None
        self.sock.sendall(
            D.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(self.mav)
            + D.MAVLink_command_long_message(
                0, 0, 511, 0, 115, hsq_interval_us, 0, 0, 0, 0, 0
            ).pack(self.mav)
        )

    def _read(self, timeout: float) -> bool:
        self.sock.settimeout(max(timeout, 1e-3))
        try:
            data = self.sock.recv(65536)
        except TimeoutError:
            return False
        if not data:
            return False
        self.pending += self.mav.parse_buffer(data) or []
        return True

    def next_sensor(self, timeout: float = 3.0):
        """The next HIL_SENSOR (others go to :attr:`seen`), or None."""
        end = time.monotonic() + timeout
        while True:
            while self.pending:
                m = self.pending.pop(0)
                if m.get_type() == "HIL_SENSOR":
                    return m
                self.seen.append(m)
            left = end - time.monotonic()
            if left <= 0 or not self._read(left):
                if not self.pending:
                    return None

    def synced(self):
        """Answer the first HIL_SENSOR; return the one awaiting an answer after it."""
        first = self.next_sensor()
        assert first is not None and first.time_usec == 4000
        self.answer(first.time_usec, [0.0] * 6)
        # the plant's answer: the next HIL_SENSOR, however long a loaded machine takes to
        # send it (with a short wait, ``first`` would be returned again and what came with
        # it counted as seen); then whatever else it has sent already
        last = self.next_sensor()
        assert last is not None and last.time_usec > first.time_usec
        while self._read(0.1):
            pass
        while (m := self.next_sensor(0.0)) is not None:
            last = m
        self.current = last
        return last

    def step(self, controls: Sequence[float], timeout: float = 3.0):
        """Answer the current HIL_SENSOR with ``controls``; return the next one."""
        self.answer(self.current.time_usec, controls)
        self.current = self.next_sensor(timeout)
        return self.current

    def quiet_for(self, seconds: float) -> list:
        """The HIL_SENSOR messages arriving within ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0 and self._read(left):
            pass
        got = [m for m in self.pending if m.get_type() == "HIL_SENSOR"]
        self.seen += [m for m in self.pending if m.get_type() != "HIL_SENSOR"]
        self.pending = []
        return got

    def answer(self, time_usec: int, controls: Sequence[float]) -> None:
        ctl = list(controls) + [0.0] * (N_CONTROLS - len(controls))
        self.sock.sendall(
            D.MAVLink_hil_actuator_controls_message(time_usec, ctl, 129, 1).pack(self.mav)
        )

    def close(self) -> None:
        self.sock.close()


class Running:
    """A simulator server on a free loopback port, in a thread."""

    def __init__(self, vehicle: str = "trirotor", **cfg) -> None:
        self.steps: list[tuple[int, object, tuple[float, ...]]] = []
        cfg.setdefault("speed", None)
        cfg.setdefault("answer_timeout_s", 1.0)
        self.server = Px4SimulatorServer(
            PlantConfig(vehicle=vehicle),
            Px4SimulatorConfig(port=0, **cfg),
            on_step=lambda t, r, u: self.steps.append((t, r, tuple(u))),
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> Running:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.stop.set()
        self.thread.join(5)
        assert not self.thread.is_alive()


# ---- the output map ------------------------------------------------------------------


def test_default_trirotor_map_reads_motors_from_outputs_1_to_3_and_servos_from_4_to_6() -> None:
    outputs = default_outputs("trirotor")
    controls = [0.25, 0.5, 0.75, -0.5, 0.0, 1.0] + [0.9] * 10
    mapped = map_controls(controls, outputs)
    assert mapped.setpoints == (0.25, 0.5, 0.75, -0.5, 0.0, 1.0)
    assert not mapped.clamped


def test_output_index_is_the_vehicle_files_channel_and_a_reversed_pwm_reads_reversed() -> None:
    # motor1 on output 5 (1100-1900 us), servo1 on output 2 wired reversed (2000 us at -1)
    motor = Output("motor1", 5, 1100, 1900, "motor", 1, 0.0, 1.0)
    servo = Output("servo1", 2, 2000, 1000, "servo", 1, -1.0, 1.0)
    controls = [0.0] * N_CONTROLS
    controls[4] = 0.25  # PX4: (pwm - 1100) / 800 -> pwm 1300 -> normalised 0.25
    controls[1] = 0.5  # PX4: (pwm - 1500) / 500 -> pwm 1750 -> reversed: (2000-1750)/1000*2-1
    mapped = map_controls(controls, [motor, servo])
    assert mapped.setpoints == pytest.approx((0.25, -0.5), abs=1e-12)


def test_reversible_trainer_rotors_pass_minus_one_to_one() -> None:
    outputs = default_outputs("quadrotor")
    mapped = map_controls([-1.0, -0.25, 0.25, 1.0] + [0.0] * 12, outputs)
    assert mapped.setpoints == pytest.approx((-1.0, -0.25, 0.25, 1.0), abs=1e-12)


def test_out_of_range_is_clamped_and_flagged_nan_drops_the_answer() -> None:
    outputs = default_outputs("trirotor")
    mapped = map_controls([1.5, -0.2, 0.5, -3.0, 0.0, 0.0] + [0.0] * 10, outputs)
    assert mapped.clamped
    assert mapped.setpoints == (1.0, 0.0, 0.5, -1.0, 0.0, 0.0)
    bad = map_controls([0.5, math.nan] + [0.0] * 14, outputs)
    assert bad.setpoints is None and "non-finite" in bad.reason and "motor2" in bad.reason
    short = map_controls([0.5] * 8, outputs)
    assert short.setpoints is None and "8 controls" in short.reason


def test_output_to_setpoint_of_a_motor_at_the_pwm_limits() -> None:
    motor = Output("motor1", 1, 1000, 2000, "motor", 1, 0.0, 1.0)
    assert output_to_setpoint(motor, 0.0) == 0.0
    assert output_to_setpoint(motor, 1.0) == 1.0


def test_config_rejects_what_cannot_work() -> None:
    with pytest.raises(ValueError, match="gps_rate_hz"):
        Px4SimulatorConfig(gps_rate_hz=7.0)
    with pytest.raises(ValueError, match="speed"):
        Px4SimulatorConfig(speed=0.0)
    with pytest.raises(ValueError, match="latitude"):
        Px4SimulatorConfig(home=(95.0, 0.0, 0.0))


# ---- the lockstep ------------------------------------------------------------------------


def test_one_step_per_answer_stamped_with_px4s_clock() -> None:
    with Running() as run:
        px4 = FakePx4(run.server.address)
        m = px4.synced()
        stamps = [m.time_usec]
        for _ in range(20):  # from the first answer on, every step waits for its answer
            stamps.append(px4.step([0.5, 0.5, 0.5]).time_usec)
        quiet = px4.quiet_for(0.4)  # the answer withheld: no further step
        after = px4.step([0.5, 0.5, 0.5])
        px4.close()
    assert all(b - a == 4000 for a, b in zip(stamps, stamps[1:]))
    assert quiet == []
    assert after.time_usec == stamps[-1] + 4000
    assert run.server.counters.answers_missed == 0
    assert run.server.counters.stale_answers <= 1  # the first answer, to a step run on unanswered


def test_answers_drive_the_motors_through_the_map() -> None:
    with Running() as run:
        px4 = FakePx4(run.server.address)
        px4.synced()
        for _ in range(200):  # 0.8 s of plant time at motor setpoint 0.6
            px4.step([0.6, 0.6, 0.6, 0.0, 0.0, 0.0])
        px4.close()
    applied = [u for _, _, u in run.steps[-50:]]
    f32 = 0.6000000238418579  # 0.6 as the float32 of the wire
    assert all(u == (f32, f32, f32, 0.0, 0.0, 0.0) for u in applied)
    plant = run.server.plant
    w_max = plant.spec.scale[0]
    # first-order motor dynamics towards 0.6 of the top speed
    assert plant.x[12] == pytest.approx(0.6 * w_max, rel=0.02)


def test_at_rest_on_the_ground_the_imu_reads_minus_g_and_the_gps_the_home() -> None:
    with Running(gps_rate_hz=10.0) as run:
        px4 = FakePx4(run.server.address)
        sensors = [px4.synced()]
        for _ in range(60):
            sensors.append(px4.step([0.0] * 6))
        px4.close()
    gps = [m for m in px4.seen if m.get_type() == "HIL_GPS"]
    g = run.server.plant.spec.params.g
    mean_z = sum(s.zacc for s in sensors) / len(sensors)
    assert mean_z == pytest.approx(-g, abs=0.02)  # noise 0.03 m/s^2 per sample
    assert abs(sum(s.xacc for s in sensors) / len(sensors)) < 0.02
    assert all(s.fields_updated == 0b1_1111_1111_1111 for s in sensors)
    lat, lon, alt = run.server.cfg.home
    assert gps and all(m.fix_type == 3 for m in gps)
    assert all(abs(m.lat - lat * 1e7) < 20 and abs(m.lon - lon * 1e7) < 20 for m in gps)
    assert all(abs(m.alt - alt * 1e3) < 100 for m in gps)
    assert run.server.plant.on_ground


def test_hil_gps_at_its_rate_and_state_quaternion_at_the_interval_px4_asked() -> None:
    with Running(gps_rate_hz=10.0) as run:
        px4 = FakePx4(run.server.address, hsq_interval_us=20000.0)
        m = px4.synced()
        t_first = m.time_usec
        n = 0
        while m.time_usec < t_first + 1_000_000:
            m = px4.step([0.0] * 6)
            n += 1
        while px4._read(0.2):  # what the last steps sent after their HIL_SENSOR
            pass
        px4.close()
    # counted by their plant-time stamps, not by when a loaded machine delivered them (a
    # step re-sent after its answer timed out sends its messages again: counted once), over
    # the window's last 0.9 s (the schedule starts at the step that read the request)
    start, end = t_first + 100_000, t_first + 1_000_000
    stamps: dict[str, set[int]] = {"HIL_GPS": set(), "HIL_STATE_QUATERNION": set()}
    for x in px4.seen + px4.pending:
        if x.get_type() in stamps and start <= x.time_usec < end:
            stamps[x.get_type()].add(x.time_usec)
    # 1 s of plant time: 250 steps; in 0.9 s 9 GPS fixes (10 Hz) and 45 ground-truth states,
    # every 20 ms as asked
    assert n == 250
    assert len(stamps["HIL_GPS"]) == 9
    hsq = sorted(stamps["HIL_STATE_QUATERNION"])
    assert len(hsq) == 45 and set(np.diff(hsq)) == {20_000}, hsq
    assert run.server.counters.interval_requests == 1


def test_malformed_input_is_counted_and_dropped() -> None:
    with Running() as run:
        px4 = FakePx4(run.server.address)
        m = px4.synced()
        good = D.MAVLink_hil_actuator_controls_message(m.time_usec, [0.3] * 16, 129, 1).pack(
            px4.mav
        )
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF  # bad CRC
        px4.sock.sendall(bytes(corrupt))
        px4.answer(m.time_usec, [math.nan] + [0.0] * 15)
        after = px4.step([0.3] * 6)
        px4.close()
    c = run.server.counters
    assert c.malformed == 2  # the bad CRC and the NaN answer
    assert after is not None and after.time_usec == m.time_usec + 4000  # the session went on


def test_px4_restarting_gets_a_fresh_plant_and_clock() -> None:
    with Running() as run:
        px4 = FakePx4(run.server.address)
        px4.synced()
        for _ in range(100):
            m = px4.step([0.9, 0.9, 0.9])  # climbs
        z_before = run.server.plant.spec.outputs(run.server.plant.x)[8]
        px4.close()
        px4 = FakePx4(run.server.address)
        m2 = px4.next_sensor()
        z_after = run.server.plant.spec.outputs(run.server.plant.x)[8]
        px4.close()
        end = time.monotonic() + 3
        while run.server.counters.sessions < 2 and time.monotonic() < end:
            time.sleep(0.01)
    assert m.time_usec >= 100 * 4000
    assert z_before > 0.05  # it had lifted off
    assert m2.time_usec == 4000  # PX4's new clock starts again
    assert z_after == 0.0  # on the ground again
    assert run.server.counters.sessions == 2


def test_a_missing_answer_times_out_counted_and_the_step_runs_on() -> None:
    with Running(answer_timeout_s=0.5) as run:
        px4 = FakePx4(run.server.address)
        m = px4.synced()
        t0 = time.monotonic()
        nxt = px4.next_sensor(timeout=2.0)  # no answer given
        waited = time.monotonic() - t0
        px4.close()
    assert nxt.time_usec == m.time_usec + 4000
    assert 0.3 <= waited <= 1.0  # the timeout ran from the step's sending, 0.1 s before
    assert run.server.counters.answers_missed >= 1


@pytest.mark.wall_clock
def test_real_time_pacing_holds_plant_time_to_the_wall_clock() -> None:
    with Running(speed=1.0) as run:
        px4 = FakePx4(run.server.address)
        m = px4.synced()
        t0, s0 = time.monotonic(), m.time_usec
        while m.time_usec < s0 + 500_000:
            m = px4.step([0.0] * 6)
        wall = time.monotonic() - t0
        px4.close()
    assert wall == pytest.approx(0.5, abs=0.05)  # after a 0.1 s stall (synced): no catching up
    assert run.server.counters.slips >= 1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ffb_sitl_px4_simulator_serves_a_session_and_exits_at_its_duration() -> None:
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_plant.cli",
            "--px4-simulator",
            "--px4-port",
            str(port),
            "--duration",
            "0.5",
            "--log-level",
            "INFO",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        px4 = None
        end = time.monotonic() + 20
        while px4 is None and time.monotonic() < end:
            try:
                px4 = FakePx4(("127.0.0.1", port))
            except OSError:
                time.sleep(0.1)
        assert px4 is not None, "ffb-sitl did not listen"
        m = px4.synced()
        while m is not None:
            m = px4.step([0.0] * 6)
        px4.close()
        proc.send_signal(signal.SIGINT)  # the session ended at 0.5 s; stop listening
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "duration 0.5 s reached" in err
    assert out == ""


def test_ffb_sitl_px4_simulator_refuses_the_companion_lockstep() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "sitl_plant.cli", "--px4-simulator", "--lockstep"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert r.returncode == 2 and "--px4-simulator" in r.stderr


def test_a_slow_touchdown_rests_on_the_ground_a_fast_one_crashes() -> None:
    stopped = [0.0] * 6
    for z0, crashes in ((0.02, False), (2.0, True)):  # free fall: 0.6 m/s, 6.3 m/s at impact
        plant = Plant(
            PlantConfig(vehicle="trirotor", initial_position=(0.0, 0.0, z0), ground_contact=True)
        )
        plant.x[12:18] = [0.0] * 6  # motors stopped
        for _ in range(1000):  # 1 s at 1 kHz
            plant.advance(stopped, 1)
        assert plant.crash_reason is not None if crashes else plant.crash_reason is None, z0
        if not crashes:
            assert plant.on_ground and not plant.crashed  # supported: reads as held at rest
            assert plant.spec.outputs(plant.x)[8] == 0.0
            assert plant.spec.outputs(plant.x)[11] == 0.0
