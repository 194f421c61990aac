"""The real PX4 SITL against the plant as its simulator (simulator_mavlink over TCP, lockstep).

One PX4 start for the module: instance 1 (simulator port 4561, offboard MAVLink link
local 14581 -> 127.0.0.1:14541), airframe 10016 (none_iris: simulator_mavlink), the
tri-rotor plant starting on the ground at the home point yawed 0.6 rad (NWU; -0.6 rad
NED). A ground station (pymavlink, system 255) listens on 14541.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from sitl_plant.backends.px4_simulator import Px4SimulatorConfig, Px4SimulatorServer
from sitl_plant.plant import PlantConfig
from tests.firmware.px4_process import Px4Process
from tests.utils.firmware import needs_px4

pytestmark = needs_px4

INSTANCE = 1
SIM_PORT = 4560 + INSTANCE
GCS_PORT = 14540 + INSTANCE
PX4_SYSTEM = INSTANCE + 1
YAW_NWU = 0.6


class Rig:
    """PX4 + plant + ground station, with what each saw."""

    def __init__(self) -> None:
        self.truth: list[tuple[float, int, tuple[float, ...], tuple[float, ...]]] = []
        self.server = Px4SimulatorServer(
            PlantConfig(vehicle="trirotor", initial_attitude=(0.0, 0.0, YAW_NWU)),
            Px4SimulatorConfig(port=SIM_PORT, sessions=1),
            on_step=self._on_step,
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{GCS_PORT}", source_system=255, source_component=190
        )
        self.px4 = Px4Process(
            INSTANCE, env={"PX4_SYS_AUTOSTART": "10016", "PX4_SIM_HOST_ADDR": "127.0.0.1"}
        )
        self.connected_at: float | None = None
        self.messages: queue.Queue = queue.Queue()
        self.first_seen: dict[str, float] = {}
        self._closing = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)

    def _on_step(self, t_us, readings, setpoints) -> None:
        if self.connected_at is None:
            self.connected_at = time.monotonic()
        plant = self.server.plant
        y = plant.spec.outputs(plant.x)
        ned = (y[6], -y[7], -y[8])
        euler_ned = (y[0], -y[1], -y[2])
        self.truth.append((time.monotonic(), t_us, ned + euler_ned, tuple(setpoints)))

    def latest_truth(self) -> tuple[float, ...]:
        return self.truth[-1][2]

    def _read(self) -> None:
        """Reader thread: every message into the queue; the first time each kind arrives
        (the first GLOBAL_POSITION_INT only once it holds a position)."""
        while not self._closing.is_set():
            m = self.gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "GLOBAL_POSITION_INT" and m.lat == 0:
                kind = "GLOBAL_POSITION_INT (no position)"
            self.first_seen.setdefault(kind, time.monotonic())
            self.messages.put(m)

    def recv(self, kinds: list[str], timeout: float):
        """The next message of one of ``kinds`` (others dropped), or None."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            try:
                m = self.messages.get(timeout=left)
            except queue.Empty:
                return None
            if m.get_type() in kinds:
                return m
        return None

    def start(self) -> None:
        self.thread.start()
        self.reader.start()
        self.px4.start()

    def stop(self) -> None:
        self.server.stop.set()
        self.px4.stop()
        self.thread.join(5)
        self._closing.set()
        self.reader.join(5)
        self.gcs.close()


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    r.start()
    try:
        yield r
    finally:
        r.stop()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_ekf_converges_to_the_plants_position(rig: Rig) -> None:
    first = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and first is None:
        first = rig.recv(["LOCAL_POSITION_NED"], 1.0)
    assert first is not None, f"no LOCAL_POSITION_NED from PX4 in 30 s\n{rig.px4.log()[-3000:]}"
    assert rig.connected_at is not None
    converged_s = rig.first_seen["LOCAL_POSITION_NED"] - rig.connected_at
    errors = []
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        m = rig.recv(["LOCAL_POSITION_NED"], 1.0)
        if m is None:
            continue
        t = rig.latest_truth()
        errors.append(max(abs(m.x - t[0]), abs(m.y - t[1]), abs(m.z - t[2])))
    print(
        f"\nPX4 local position valid {converged_s:.2f} s after its connection; "
        f"max |LOCAL_POSITION_NED - truth| over 3 s: {max(errors):.3f} m ({len(errors)} samples)"
    )
    assert len(errors) > 20
    assert max(errors) < 0.3
    assert converged_s < 20


def test_ekf_global_position_is_the_plants_home(rig: Rig) -> None:
    lat0, lon0, alt0 = rig.server.cfg.home
    found = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        m = rig.recv(["GLOBAL_POSITION_INT"], 1.0)
        if m is not None and m.lat != 0:
            found = m
            break
    assert found is not None, (
        f"no GLOBAL_POSITION_INT with a position in 30 s\n{rig.px4.log()[-2000:]}"
    )
    assert rig.connected_at is not None
    global_s = rig.first_seen["GLOBAL_POSITION_INT"] - rig.connected_at
    north = (found.lat / 1e7 - lat0) * math.pi / 180 * 6.371e6
    east = (found.lon / 1e7 - lon0) * math.pi / 180 * 6.371e6 * math.cos(math.radians(lat0))
    up = found.alt / 1e3 - alt0
    print(
        f"\nPX4 global position {global_s:.2f} s after its connection: {north:.3f} m N, "
        f"{east:.3f} m E, {up:.3f} m up of the plant's home"
    )
    assert abs(north) < 0.5 and abs(east) < 0.5 and abs(up) < 0.5


def test_attitude_matches_the_plants_including_the_heading(rig: Rig) -> None:
    diffs = []
    end = time.monotonic() + 15.0
    while time.monotonic() < end and len(diffs) < 100:
        m = rig.recv(["ATTITUDE"], 1.0)
        if m is None:
            continue
        t = rig.latest_truth()
        d = (abs(m.roll - t[3]), abs(m.pitch - t[4]), abs(_wrap(m.yaw - t[5])))
        if d[2] < 0.05 or diffs:  # the heading converges from the magnetometer first
            diffs.append(d)
    assert len(diffs) == 100, "PX4's heading never came within 0.05 rad of the plant's"
    worst = [max(d[i] for d in diffs) for i in range(3)]
    print(
        f"\nmax |ATTITUDE - truth| roll {worst[0]:.4f} pitch {worst[1]:.4f} yaw {worst[2]:.4f} rad "
        f"(plant yaw NED {-YAW_NWU} rad)"
    )
    assert worst[0] < 0.02 and worst[1] < 0.02 and worst[2] < 0.05


def test_px4_arms_for_a_ground_station_and_its_outputs_reach_the_plant(rig: Rig) -> None:
    answers_before = rig.server.counters.answers
    disarmed = [s for *_, s in rig.truth[-250:]]
    assert all(all(v == 0.0 for v in s) for s in disarmed)  # disarmed: PX4 sends zeros
    ack = None
    for _ in range(20):  # PX4 may still deny while its checks settle
        rig.gcs.mav.command_long_send(PX4_SYSTEM, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = rig.recv(["COMMAND_ACK"], 1.0)
        if ack is not None and ack.command == 400 and ack.result == 0:
            break
        time.sleep(0.5)
    assert ack is not None and ack.result == 0, f"arming refused: {ack}\n{rig.px4.log()[-2000:]}"
    hb = None
    end = time.monotonic() + 3
    while time.monotonic() < end:
        hb = rig.recv(["HEARTBEAT"], 1.0)
        if hb is not None and hb.get_srcSystem() == PX4_SYSTEM and hb.base_mode & 128:
            break
    assert hb is not None and hb.base_mode & 128, "no armed HEARTBEAT"
    time.sleep(1.0)
    armed = [s for *_, s in rig.truth[-100:]]
    motors = [s[0:3] for s in armed]
    # at idle: every motor turning on average (its controller may clip one at 0 for a step)
    means = [sum(m[i] for m in motors) / len(motors) for i in range(3)]
    assert all(0.0 < v < 0.3 for v in means) and all(0.0 <= v < 0.3 for m in motors for v in m)
    assert rig.server.counters.answers > answers_before + 200
    c = rig.server.counters
    print(
        f"\narmed at idle: mean motor setpoints {means} over 100 steps; {c.answers} answers to {c.steps} steps, "
        f"{c.answers_missed} missed, {c.malformed} malformed, {c.slips} slips"
    )
    assert c.malformed == 0
    rig.gcs.mav.command_long_send(PX4_SYSTEM, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
