"""The hinged trainer's square waves flown through the real PX4: Ff/Fb against feedback only.

One PX4 start for the module (instance 2, the airframe ``ffb export px4-airframe --vehicle
quadrotor`` writes: four reversible rotors), the plant as its simulator (lockstep, real-time
pace), the companion on the Zenoh route with the attitude from PX4's estimator. A ground
station arms PX4 and switches it to OFFBOARD once the companion streams. Two 8 s runs of
the default square waves (0.025 rad roll, 0.05 rad pitch, inside the rotors' 24 V): Ff/Fb,
then feedback only with the same K. The paper's contrast must survive the real firmware:
Ff/Fb overshoots at most :data:`FFB_MAX_PCT`, feedback only at least 5 %.
"""

from __future__ import annotations

import os
import time

import pytest
from px4_flight import Px4Flight, require_flown

from tests.utils.firmware import needs_px4

pytestmark = [needs_px4, pytest.mark.timeout(300)]

RUN_S = 8.0
#: Ff/Fb overshoot bound through PX4, %.
FFB_MAX_PCT = 2.0
#: Feedback-only overshoot, at least, %.
FB_MIN_PCT = 5.0
#: The least plant time a run must have flown (the first steps are at 1 s, pitch's second at 5 s).
MIN_FLOWN_S = 6.0


@pytest.fixture(scope="module")
def flight():
    with Px4Flight("quadrotor") as f:
        f.serve_router()
        yield f


def fly(flight: Px4Flight, mode: str) -> dict:
    t0 = time.monotonic()
    flight.start_companion("--mode", mode, "--duration", str(RUN_S))
    t_off = flight.arm_and_offboard()
    rc = flight.wait_companion(3 * RUN_S + 60)
    s = flight.summary()
    ch = s["channels"]
    print(
        f"\ntrainer {mode} through PX4: overshoot roll {ch['roll']['overshoot_pct']:.2f} % pitch "
        f"{ch['pitch']['overshoot_pct']:.2f} %; plant {s['duration_s']:.1f} s in "
        f"{time.monotonic() - t_off:.1f} s wall (test {time.monotonic() - t0:.1f} s); failsafe "
        f"{s['failsafe_events']}; saturated steps {s['actuators']['saturated_steps']}; deadline "
        f"misses {s['loop']['deadline_misses']} of {s['loop']['steps']}; load "
        f"{os.getloadavg()[0]:.1f}"
    )
    assert rc == 0, flight.log()[-3000:]
    require_flown(s, time.monotonic() - t_off, MIN_FLOWN_S)
    return s


def test_ffb_square_waves_through_px4_overshoot_little(flight: Px4Flight) -> None:
    s = fly(flight, "ffb")
    over = {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
    assert all(v is not None and v <= FFB_MAX_PCT for v in over.values()), over
    assert s["actuators"]["saturated_steps"] == 0


def test_feedback_only_through_px4_overshoots(flight: Px4Flight) -> None:
    s = fly(flight, "fb")
    over = {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
    assert all(v is not None and v >= FB_MIN_PCT for v in over.values()), over
