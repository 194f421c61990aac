"""The tri-rotor's helix through the real ArduCopter 4.6.3 and the Lua route, held to its
target: model match at most 0.05 m on x, y and z after 2 s, no failsafe, no saturated step
(the helix flight of ``bench/bench_ardupilot_flight.py``).

One ArduCopter start (``--model JSON``, ``-I 6``, the tri-rotor's exported script and
``.parm``, and the physics' SITL parameters: ArduPilot's simulated gyro drift off) on the
plant as its JSON physics; :func:`tests.utils.arducopter.json_physics_rig`
arms it from a ground station on serial1, waits for LOCAL_POSITION_NED and from then on has
the physics pace ArduCopter to real time (ArduCopter at SIM_SPEEDUP :data:`PHYSICS_PACE`,
each reply at its step's wall time). The test then waits for both EKF3 cores to fuse GPS and
:data:`EKF_SETTLE_S` more of ArduCopter's clock, the estimate converging (flown at once, the
helix met ArduCopter's estimate while it still converged), and the ground station stops its
LOCAL_POSITION_NED stream (SET_MESSAGE_INTERVAL -1): during the flight it asks nothing of
ArduCopter (serial0's streams were measured the same with and without it). The companion
(``--profile autopilot --output ardupilot_lua --trajectory helix --takeoff 4
--loop-delay-ms 6``, state from ArduCopter's EKF on serial0) flies 10 s of plant time and
writes its summary (``--json``); the model match is the one it reports, on the state it sees.

Measured: docs/autopilot.md ("The helix and ArduPilot's simulated gyro drift").

ArduCopter and the physics run in lockstep: on an overloaded machine ArduCopter's clock
falls behind the wall clock and the companion's wall-time loop sees a slowed vehicle; below
:data:`MIN_PACE` of real time over the flight the test is skipped with the measured
figures, never passed.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from sitl_plant.plant import PlantConfig
from sitl_plant.sensors import SensorConfig
from tests.firmware.test_ardupilot_flight_targets import (
    LOOP_DELAY_MS,
    PacedPhysics,
    flight_figures,
    skip_when_overloaded,
)
from tests.utils.arducopter import JSON_HOME, PHYSICS_PACE, fly_companion, json_physics_rig
from tests.utils.firmware import needs_arducopter

pytestmark = [needs_arducopter, pytest.mark.timeout(300)]

#: ArduCopter's ``-I`` (physics on 127.0.0.1:9062) and its serial0 / serial1 ports, apart from
#: the other ArduCopter tests' instances.
INSTANCE, COMPANION_PORT, GCS_PORT = 6, 14768, 14769
#: Plant seconds flown (the 4 s take-off from the ground included).
HELIX_S = 10.0
#: Model match, at most, m (x, y, z; after the companion's 2 s settle time).
MATCH_MAX_M = 0.05
#: What ArduCopter says when each of its two EKF3 cores starts fusing GPS.
EKF_ON_GPS = ("EKF3 IMU0 is using GPS", "EKF3 IMU1 is using GPS")
#: Seconds of ArduCopter's clock (the physics time) the estimate is left to settle on GPS
#: before the companion starts: flown at once, the helix met its estimate while it still
#: converged (LOCAL_POSITION_NED up to 0.03 m off the truth on x and y, against 0.013 m
#: after 10 s).
EKF_SETTLE_S = 10.0
#: Wall seconds, at most, the rig waits for the EKF's switch to GPS.
EKF_GPS_WAIT_S = 60.0


def wait_estimate_settled(physics: PacedPhysics, gcs: Any) -> None:
    """Wait until both EKF3 cores fuse GPS, then :data:`EKF_SETTLE_S` of ArduCopter's clock
    (bounded in wall time; fails naming what did not come)."""

    def on_gps() -> bool:
        return all(any(say in t for _, t in gcs.texts) for say in EKF_ON_GPS)

    assert gcs.pump(EKF_GPS_WAIT_S, on_gps), f"EKF not on GPS: {[t for _, t in gcs.texts[-6:]]}"
    since = physics.time_s
    settled = gcs.pump(EKF_SETTLE_S * 4, lambda: physics.time_s - since >= EKF_SETTLE_S)
    assert settled, f"ArduCopter's clock ran {physics.time_s - since:.1f} s of {EKF_SETTLE_S} s"


@pytest.fixture(scope="module")
def helix_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[PacedPhysics, Any]]:
    """The tri-rotor's ArduCopter, started, armed and with a position, its ground link quiet."""
    physics = PacedPhysics(PlantConfig(vehicle="trirotor"), SensorConfig(home=JSON_HOME))
    tmp = tmp_path_factory.mktemp("helix_rig")
    with json_physics_rig(
        tmp, physics, "trirotor", COMPANION_PORT, GCS_PORT, INSTANCE,
        need_position=True, physics_pace=PHYSICS_PACE,
    ) as gcs:  # fmt: skip
        wait_estimate_settled(physics, gcs)
        m = mavutil.mavlink
        ack = gcs.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1)
        assert ack == m.MAV_RESULT_ACCEPTED, f"ground link's stream not stopped: {ack}"
        yield physics, gcs


def test_helix_through_arducopter_matches_the_model(
    tmp_path: Path, helix_rig: tuple[PacedPhysics, Any]
) -> None:
    physics, gcs = helix_rig
    flight = fly_companion(
        tmp_path, gcs, COMPANION_PORT, "trirotor", HELIX_S,
        "--trajectory", "helix", "--takeoff", "4", "--loop-delay-ms", f"{LOOP_DELAY_MS:g}",
    )  # fmt: skip
    s, text = flight.summary, flight.output
    match = {k: s["channels"][k]["model_match_max"] for k in ("x", "y", "z")}
    common, pace = flight_figures(physics, flight, gcs.collections)
    figures = (
        "model match " + ", ".join(f"{k} {v:.4f} m" for k, v in match.items()) + f"; {common}; "
        "the companion's warnings: "
        + str([ln.split(" ", 3)[-1] for ln in text.splitlines() if "WARNING" in ln][:8])
    )
    print(f"\ntri-rotor helix through ArduCopter: {figures}")
    skip_when_overloaded(pace, figures)
    assert s["duration_s"] >= HELIX_S - 0.1, figures
    assert all(v is not None and v <= MATCH_MAX_M for v in match.values()), figures
    assert s["failsafe_events"] == 0, figures
    assert s["actuators"]["saturated_steps"] == 0, figures
