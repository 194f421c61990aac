"""Lockstep, trainer square waves through an 8 ms link delay (``ffb-sitl --link-delay-ms 8``):
the feedback fed the nominal output delay-matched to the loop (``loop_delay_s``) keeps the
Ff/Fb overshoot within 2 %; with the designed wiring the delay makes it overshoot beyond.
"""

from __future__ import annotations

import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, default_trajectory_name, make_trajectory

pytestmark = pytest.mark.timeout(120)

DELAY_MS = 8.0


def _flight(loop_delay_ms: float) -> dict:
    opts = PlantOptions(
        vehicle="quadrotor",
        lockstep=True,
        initial_position=DEFAULT_START,
        extra=["--link-delay-ms", repr(DELAY_MS)],
    )
    cfg = LoopConfig(
        vehicle="quadrotor",
        mode="ffb",
        duration_s=8.0,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=2.0),
        loop_delay_s=loop_delay_ms / 1000.0,
        record=False,
    )
    traj = make_trajectory(default_trajectory_name("quadrotor"), "quadrotor")
    with PlantProcess(opts) as plant:
        return CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run().summary


def test_matched_loop_delay_keeps_the_overshoot_within_two_percent():
    matched, designed = _flight(DELAY_MS), _flight(0.0)
    over = {
        name: {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
        for name, s in (("matched", matched), ("designed", designed))
    }
    print(f"\n8 ms link delay, trainer Ff/Fb overshoot %: {over}")
    assert matched["design"]["loop_delay_matched_s"] == DELAY_MS / 1000.0
    assert "loop_delay_matched_s" not in designed["design"]
    for k in ("roll", "pitch"):
        assert over["matched"][k] <= 2.0, over
        assert over["designed"][k] > 2.0, over
    for s in (matched, designed):
        assert s["failsafe_events"] == 0
        assert s["actuators"]["saturated_steps"] == 0
        assert s["duration_s"] >= 7.9
