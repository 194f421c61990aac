"""A ground station (MAVSDK) beside the companion on the emulated autopilots (``--autopilot``).

MAVSDK arms the emulated PX4 and gets ATTITUDE at the rate it asked; on ``udpin`` the
emulation serves the companion and a ground station at once, each with its own streams;
another system's actuator commands never reach the plant (the companion's do); a quiet
ground station is forgotten; the companion flies with a ground station connected (which
arms the vehicle, as a person at a ground station would). On ``udpin`` plant time starts
with the companion's first packet: before it a ground station gets HEARTBEAT and answers,
no streams. Everything on 127.0.0.1.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from autopilot_helpers import emulated_autopilot, plant_thread

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import free_udp_port
from companion.runtime.run import CompanionRun
from companion.trajectories import SquareWaves
from mavlink_defs import connect
from tests.utils.mavsdk_gcs import check_rate_and_arming, ground_station

pytestmark = pytest.mark.timeout(120)

RATE_HZ = 50.0


def test_mavsdk_arms_the_emulated_px4_and_gets_attitude_at_the_rate_it_asked():
    """As against the real PX4 on its 14540 link: the autopilot sends to MAVSDK's port."""
    port = free_udp_port()
    with emulated_autopilot(port, "px4-1.15"), ground_station(f"udpin://127.0.0.1:{port}") as gs:
        rate = gs.attitude_rate(RATE_HZ)
        arm = gs.arm()
        disarm = gs.disarm()
    print(f"emulated px4-1.15, MAVSDK: discovered {gs.discovered_s:.2f} s, {rate}, {arm}")
    check_rate_and_arming(rate, arm, disarm, RATE_HZ)


class _StandInCompanion:
    """pymavlink as the companion (1/191) on ``udpout`` to a listening emulation: HEARTBEAT
    at 1 Hz, and every message it receives recorded with its arrival time."""

    def __init__(self, port: int) -> None:
        self.conn = connect(f"udpout:127.0.0.1:{port}", 1, 191)
        self.seen: list[tuple[float, object]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # ONBOARD_CONTROLLER, INVALID
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                self.seen.append((time.monotonic(), m))

    def rate_hz(self, mtype: str, t0: float, t1: float) -> float:
        n = sum(1 for t, m in list(self.seen) if t0 <= t < t1 and m.get_type() == mtype)
        return n / (t1 - t0)

    def last_stamp_us(self) -> int:
        att = [m for _, m in list(self.seen) if m.get_type() == "ATTITUDE"]
        return int(att[-1].time_boot_ms) * 1000

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.conn.close()


def _setpoints(conn, stamp_us: int, n: int = 5) -> None:
    for _ in range(n):
        conn.mav.set_actuator_control_target_send(stamp_us, 0, 1, 1, [0.3] * 8)


def test_a_ground_station_beside_the_companion_gets_its_own_streams_and_cannot_drive_the_plant():
    port = free_udp_port()
    with plant_thread(
        port,
        "ardupilot-4.6",
        pilot_arm_s=None,
        connection=f"udpin:127.0.0.1:{port}",
        ground_station_timeout_s=2.5,
    ) as plant:
        companion = _StandInCompanion(port)
        intruder = connect(f"udpout:127.0.0.1:{port}", 2, 1)
        try:
            deadline = time.monotonic() + 10
            while plant.link.peer is None and time.monotonic() < deadline:
                time.sleep(0.05)
            companion.conn.mav.command_long_send(1, 1, 511, 0, 30, 1e6 / 20.0, 0, 0, 0, 0, 0)
            with ground_station(f"udpout://127.0.0.1:{port}") as gs:
                assert len(plant.ground_stations) == 1
                t0 = time.monotonic()
                rate = gs.attitude_rate(RATE_HZ)
                companion_hz = companion.rate_hz("ATTITUDE", t0 + 1.0, time.monotonic())
                arm = gs.arm()
                # armed: the companion's setpoints are applied, a stranger's never
                rejected = plant.counters.rejected
                _setpoints(intruder, companion.last_stamp_us())
                intruder.mav.hil_actuator_controls_send(companion.last_stamp_us(), [0.9] * 16, 0, 0)
                time.sleep(0.5)
                intruder_rejected = plant.counters.rejected - rejected
                foreign_applied = list(plant.applied)
                _setpoints(companion.conn, companion.last_stamp_us())
                time.sleep(0.5)
                own_applied = list(plant.applied)
            t_gone = time.monotonic()
            while len(plant.ground_stations) and time.monotonic() - t_gone < 5.0:
                time.sleep(0.05)
            forgotten_s = time.monotonic() - t_gone
        finally:
            companion.close()
            intruder.close()
    print(
        f"ground station {rate}, companion at {companion_hz:.1f} Hz (asked 20), {arm}; "
        f"stranger's commands rejected {intruder_rejected}, forgotten after {forgotten_s:.2f} s"
    )
    assert rate["result"] == "SUCCESS"
    assert rate["got_hz_autopilot"] == pytest.approx(RATE_HZ, rel=0.05)
    assert rate["got_hz"] == pytest.approx(RATE_HZ, rel=0.3)  # wall clock: the machine's load
    assert companion_hz == pytest.approx(20.0, rel=0.3)  # its own rate, not the station's
    assert arm["result"] == "SUCCESS" and arm["armed"]
    assert foreign_applied == [] and intruder_rejected == 6
    assert own_applied and all(c == pytest.approx((0.3,) * 4) for _, c in own_applied)
    assert 1.5 <= forgotten_s < 4.5  # quiet for the 2.5 s timeout (1 s since its last HEARTBEAT)


def test_the_companion_flies_with_a_ground_station_connected_which_arms_the_vehicle():
    port = free_udp_port()
    cfg = LoopConfig(
        vehicle="quadrotor", duration_s=2.0, failsafe=FailsafeConfig(state_timeout_s=0.5)
    )
    link = LinkConfig(
        connection=f"udpout:127.0.0.1:{port}", profile="autopilot", output="ardupilot_lua"
    )
    result: dict = {}
    with plant_thread(
        port, "ardupilot-4.6", pilot_arm_s=None, connection=f"udpin:127.0.0.1:{port}"
    ) as plant:
        run = threading.Thread(
            target=lambda: result.update(res=CompanionRun(cfg, link, SquareWaves()).run()),
            daemon=True,
        )
        run.start()
        with ground_station(f"udpout://127.0.0.1:{port}") as gs:
            arm = gs.arm(attempts=5)  # before the companion is up: it waits for an armed vehicle
            deadline = time.monotonic() + 60
            while plant.link.peer is None and time.monotonic() < deadline:
                time.sleep(0.05)  # plant time (and so every stream) starts with the companion
            rate = gs.attitude_rate(RATE_HZ, settle_s=0.5, window_s=1.0)
        run.join(60)
        applied = len(plant.applied)
    res = result["res"]
    print(f"flight with a ground station: {arm}, {rate}, {applied} commands applied")
    assert arm["result"] == "SUCCESS"
    # in the plant's clock; per wall second it is what a loaded machine's real-time loop keeps
    assert rate["got_hz_autopilot"] == pytest.approx(RATE_HZ, rel=0.05)
    assert res.summary["failsafe_events"] == 0, [e.reason for e in res.events]
    assert np.isfinite(res.log.output).all() and res.log.t[-1] >= 1.9
    assert applied >= 50  # the companion's commands drove the plant
