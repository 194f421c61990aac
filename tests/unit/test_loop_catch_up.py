"""The loop's catch-up over skipped control periods, over a scripted link (no sockets).

Frames come every period, then one comes three periods after the last (two states lost),
then one period apart again, then a gap longer than the failsafe's state timeout. The law
must be stepped on the references of the two skipped periods before the frame's own step,
only the frames' own commands sent, and the count given in the summary; after the long
gap (which entered the failsafe in lockstep) the law restarts from the state with no
catch-up.
"""

from __future__ import annotations

import numpy as np

from companion.runtime.config import FailsafeConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.loop import Loop
from tests.unit.test_loop_reengagement import PERIOD_US, Ramp, ScriptedLink


def test_skipped_periods_are_stepped_on_their_references_and_not_sent() -> None:
    times = [k * PERIOD_US for k in range(10)]  # 0 .. 9 periods
    times += [12 * PERIOD_US, 13 * PERIOD_US]  # periods 10 and 11 lost
    times += [13 * PERIOD_US + 200_000]  # 0.2 s later: beyond the 0.1 s state timeout
    link = ScriptedLink([(t, True) for t in times])
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=None,
        lockstep=True,
        record=True,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    stepped: list[float] = []  # the roll reference of every law step, in order
    resets: list[int] = []
    step, reset = law.step, law.reset
    law.step = lambda r, frame: (stepped.append(float(r[0])), step(r, frame))[-1]
    law.reset = lambda frame: (resets.append(frame.time_usec), reset(frame))[-1]
    res = Loop(cfg, link, law, Ramp()).run()
    roll_at = [float(Ramp().reference(k * PERIOD_US / 1e6)[0]) for k in range(14)]
    # periods 0-9 one step each, then 10 and 11 caught up before 12's own step, then 13
    assert stepped[:14] == roll_at
    assert res.summary["loop"]["catch_up_steps"] == 2
    # only the frames were answered (and the stop's safe output)
    answered = [t for t, _ in link.sent]
    assert answered[: len(times)] == times
    # the long gap: the failsafe restarted the law from the state, nothing caught up
    assert resets[-1] == times[-1]
    assert len(stepped) == 14 + 1
    assert np.all(np.isfinite(np.array([u for _, u in link.sent])))


def test_time_stamp_jitter_makes_no_skipped_period() -> None:
    """Whole-millisecond stamps around a 4 ms period (a frame 2 ms late, then the next on
    time: gaps of 6 and 2 ms) step the law once per frame, with no catch-up."""
    times = [0, 4000, 8000, 14000, 16000, 20000, 24000]
    link = ScriptedLink([(t, True) for t in times])
    cfg = LoopConfig(vehicle="quadrotor", duration_s=None, lockstep=True, record=False)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    stepped: list[int] = []
    step = law.step
    law.step = lambda r, frame: (stepped.append(frame.time_usec), step(r, frame))[-1]
    res = Loop(cfg, link, law, Ramp()).run()
    assert stepped == times
    assert res.summary["loop"]["catch_up_steps"] == 0
