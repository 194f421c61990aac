"""In lockstep the failsafe counts plant time: the machine's speed changes nothing, a lost
stretch of plant time trips it.

The plant is ``ffb-sitl`` in lockstep over UDP on 127.0.0.1 (a child process, always
stopped); the companion runs in this process so that the test can slow its loop.
"""

from __future__ import annotations

import os
import random
import signal
import threading
import time

import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.loop import Loop
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.trajectories import SquareWaves

pytestmark = pytest.mark.timeout(120)

#: Summary fields that measure the machine, not the flight.
TIMING = {("loop", "p50_step_us"), ("loop", "p99_step_us")}


def _flight_fields(summary: dict) -> dict:
    """The summary without its timing fields (the compute-time quantiles)."""
    out = {k: v for k, v in summary.items()}
    out["loop"] = {k: v for k, v in summary["loop"].items() if ("loop", k) not in TIMING}
    return out


def _fly(plant_extra=(), during=None) -> tuple[dict, list]:
    """2 s of the trainer's square waves in lockstep, state timeout 100 ms (plant time).

    ``during(plant)`` runs in a thread beside the run.
    Returns the summary and the failsafe transitions.
    """
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=2.0,
        lockstep=True,
        record=False,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    traj = SquareWaves(roll_amplitude=0.02, pitch_amplitude=0.04, roll_period=1.0)
    opts = PlantOptions(vehicle="quadrotor", lockstep=True, seed=3, extra=list(plant_extra))
    with PlantProcess(opts) as plant:
        run = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj)
        th = None
        if during is not None:
            th = threading.Thread(target=during, args=(plant,), daemon=True)
            th.start()
        try:
            res = run.run()
        finally:
            if th is not None:
                th.join(10)
    return res.summary, res.events


def test_a_slowed_companion_and_a_stalled_plant_give_the_same_lockstep_summary(monkeypatch):
    """Every step of the companion sleeps 1-5 ms and the plant is stopped (SIGSTOP) for
    0.3 s of wall time, three times the state timeout: nothing of the flight changes."""
    ref, ref_events = _fly()
    rng = random.Random(5)
    slept: list[float] = []
    stalled: list[int] = []
    process = Loop._process

    def slow_process(self, frame):
        process(self, frame)
        pause = rng.uniform(0.001, 0.005)
        slept.append(pause)
        time.sleep(pause)

    def stall(plant):
        t_end = time.monotonic() + 60.0
        while len(slept) < 100 and time.monotonic() < t_end:  # 0.4 s of plant time flown
            time.sleep(0.001)
        os.kill(plant.proc.pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(plant.proc.pid, signal.SIGCONT)
        stalled.append(len(slept))

    monkeypatch.setattr(Loop, "_process", slow_process)
    slow, slow_events = _fly(during=stall)
    assert len(slept) == 501 and sum(slept) > 1.0  # the slowed run did sleep, > 1 s in all
    assert stalled and 100 <= stalled[0] < 200  # the plant was stopped in the flight
    assert ref_events == slow_events == []
    assert ref["failsafe_events"] == 0 and ref["loop"]["steps"] == 501
    assert _flight_fields(slow) == _flight_fields(ref)


def test_a_lockstep_link_cut_of_half_a_second_of_plant_time_enters_the_failsafe():
    """The plant's link loses every packet stamped in [1.0, 1.5) s of plant time; the
    lockstep plant goes on holding the last command. The first frame after the cut
    (1.5 s) is 504 ms of plant time after the last one: the failsafe enters on it (plant
    time 1.5 s, not the wall time the cut took) and leaves on it, the frame being valid."""
    summary, events = _fly(plant_extra=["--link-cut", "1.0,0.5"])
    assert [(e.kind, e.reason) for e in events] == [
        ("failsafe_enter", "no state for 100 ms"),
        ("failsafe_leave", "fresh valid state (was: no state for 100 ms)"),
    ]
    assert [e.time for e in events] == [1.5, 1.5]
    assert summary["failsafe_events"] == 1
    assert summary["loop"]["steps"] == 501 - 125  # the 125 frames of the cut never arrived
    again, _ = _fly(plant_extra=["--link-cut", "1.0,0.5"])
    assert _flight_fields(again) == _flight_fields(summary)
