"""The real PX4 SITL against the plant as its simulator (simulator_mavlink over TCP, lockstep).

One PX4 start for the module: instance 1 (simulator port 4561, offboard MAVLink link
local 14581 -> 127.0.0.1:14541), airframe 10016 (none_iris: simulator_mavlink), the
tri-rotor plant starting on the ground at the home point yawed 0.6 rad (NWU; -0.6 rad
NED). A ground station (pymavlink, system 255) listens on 14541.
"""

from __future__ import annotations

import math
import time

import pytest

from sitl_plant.plant import PlantConfig
from tests.firmware.px4_rig import Px4Rig
from tests.utils.firmware import needs_px4

pytestmark = needs_px4

YAW_NWU = 0.6


@pytest.fixture(scope="module")
def rig():
    r = Px4Rig(PlantConfig(vehicle="trirotor", initial_attitude=(0.0, 0.0, YAW_NWU)))
    r.start()
    try:
        yield r
    finally:
        r.stop()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def test_ekf_converges_to_the_plants_position(rig: Px4Rig) -> None:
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


def test_ekf_global_position_is_the_plants_home(rig: Px4Rig) -> None:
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


def test_attitude_matches_the_plants_including_the_heading(rig: Px4Rig) -> None:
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


def test_px4_arms_for_a_ground_station_and_its_outputs_reach_the_plant(rig: Px4Rig) -> None:
    answers_before = rig.server.counters.answers
    disarmed = [s for *_, s in rig.truth[-250:]]
    assert all(all(v == 0.0 for v in s) for s in disarmed)  # disarmed: PX4 sends zeros
    ack = rig.arm()
    assert ack is not None and ack.result == 0, f"arming refused: {ack}\n{rig.px4.log()[-2000:]}"
    assert rig.armed(), "no armed HEARTBEAT"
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
    rig.command(400, 0.0)
