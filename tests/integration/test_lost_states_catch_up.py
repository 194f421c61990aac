"""Lockstep, trainer square waves with 3 % of the state frames lost on the link
(``ffb-sitl --link-loss 0,0.03``; the plant steps on with the last command when a frame
goes unanswered): the loop steps the law once for every control period a lost frame
skipped (``Loop._catch_up``), so the discrete controller and its nominal model keep the
plant's time, and the Ff/Fb overshoot stays within 2 %.

Before the catch-up the controller fell one step behind the plant per lost frame, which
stretched the feedforward's transient: with link seeds 4, 6 and 7 the same flights
overshot 2.56 / 0.00, 3.27 / 4.85 and 3.73 / 1.60 % (roll / pitch), against 0.26 / 0.25 %
with no loss; with the catch-up 0.48 / 0.22, 0.24 / 0.22 and 0.47 / 0.24 %.
"""

from __future__ import annotations

import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, default_trajectory_name, make_trajectory

pytestmark = pytest.mark.timeout(120)

#: Share of the plant's state frames the link loses, and the loss decisions' seed.
STATE_LOSS, LINK_SEED = 0.03, 6


def test_lost_state_frames_are_caught_up_and_the_overshoot_stays_within_two_percent():
    opts = PlantOptions(
        vehicle="quadrotor",
        lockstep=True,
        initial_position=DEFAULT_START,
        extra=["--link-loss", f"0,{STATE_LOSS}", "--link-seed", str(LINK_SEED)],
    )
    cfg = LoopConfig(
        vehicle="quadrotor",
        mode="ffb",
        duration_s=8.0,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=2.0),
        record=False,
    )
    traj = make_trajectory(default_trajectory_name("quadrotor"), "quadrotor")
    with PlantProcess(opts) as plant:
        s = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run().summary
    over = {k: s["channels"][k]["overshoot_pct"] for k in ("roll", "pitch")}
    steps, caught_up = s["loop"]["steps"], s["loop"]["catch_up_steps"]
    print(
        f"\n{STATE_LOSS:.0%} of the states lost: overshoot % {over}, {caught_up} periods caught up"
    )
    # every 8 s flight period is either a step on a state or a caught-up one
    assert steps + caught_up == pytest.approx(8.0 * cfg.rate_hz, abs=2)
    assert 0.01 * steps < caught_up < 0.06 * steps
    assert all(v <= 2.0 for v in over.values()), over
    assert s["failsafe_events"] == 0
    assert s["actuators"]["saturated_steps"] == 0
