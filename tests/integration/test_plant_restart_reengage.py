"""A restarted plant is a new engagement: the tri-rotor re-engaged at t = 0 of its trajectory.

The bundled ``ffb-sitl`` tri-rotor runs in lockstep as a child process; 8 s into a level
circle (radius 1 m, 20 s a turn: the reference is then 1.9 m from the start point) it is
killed (SIGKILL) and a new one started on the same port, back at the start point at rest.
The companion must restart its trajectory at t = 0 from the restarted plant's state
(reference equal to the trajectory's start, run time still monotonic), fly it without a
crash (tilt bound) and track its nominal response again (model-match bound; in lockstep
with no noise the re-engaged flight repeats the first start exactly), and leave the failsafe
the outage entered (entries == exits). The old behaviour (the trajectory clock going on across
the restart) meets the restarted plant with a reference 1.9 m away: it crashes.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.trajectories import DEFAULT_START, Helix
from tests.utils.event_recorder import EventRecorder

pytestmark = pytest.mark.timeout(240)

RATE_HZ = 250.0
#: Flight time of the first engagement before the restart, s (trajectory time).
RESTART_AT_S = 8.0
#: Flight time of the second engagement, s (trajectory time).
AFTER_S = 6.0
#: Largest roll or pitch allowed after the restart, rad (the failsafe envelope is 1 rad; the
#: circle flown from rest needs about 1.3 mrad).
MAX_TILT_RAD = 0.05
#: Largest |y - y_nominal| over x, y, z after the restart, m (the first start: 10.8 mm).
MAX_MODEL_MATCH_M = 0.02


def _fly_with_restart(tmp_path: Path):
    """The loop over a restart; returns (result, loop, trajectory, events)."""
    traj = Helix(climb=0.0, start=DEFAULT_START)
    opts = PlantOptions(vehicle="trirotor", lockstep=True, initial_position=DEFAULT_START)
    first = PlantProcess(opts, log_path=str(tmp_path / "plant1.log")).start()
    second = PlantProcess(opts, port=first.port, log_path=str(tmp_path / "plant2.log"))
    cfg = LoopConfig(
        vehicle="trirotor",
        rate_hz=RATE_HZ,
        duration_s=None,
        lockstep=True,
        record=True,
        # a plant's Python start-up takes tens of seconds on a loaded machine
        first_state_timeout_s=60.0,
        lost_link_abort_s=60.0,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    law, _ = build_law("trirotor", "ffb", cfg.dt)
    link = MavlinkLink(LinkConfig(connection=first.connection))
    stop = threading.Event()
    tel = EventRecorder()
    loop = Loop(cfg, link, law, traj, telemetry=tel, stop_event=stop)

    def faults() -> None:
        t_end = time.monotonic() + 180.0
        while loop.steps < RESTART_AT_S * RATE_HZ and time.monotonic() < t_end:
            time.sleep(0.002)
        first.proc.kill()
        first.proc.wait(5)
        second.start()
        while loop.plant_restarts < 1 and time.monotonic() < t_end:
            time.sleep(0.005)
        steps_then = loop.steps
        while loop.steps < steps_then + AFTER_S * RATE_HZ and time.monotonic() < t_end:
            time.sleep(0.005)
        stop.set()

    th = threading.Thread(target=faults, daemon=True)
    try:
        link.open()
        th.start()
        res = loop.run()
    finally:
        stop.set()
        th.join(30)
        link.close()
        first.stop()
        second.stop()
    return res, loop, traj, tel.events


def test_a_restarted_trirotor_is_re_engaged_at_the_start_of_its_trajectory(tmp_path: Path):
    res, loop, traj, events = _fly_with_restart(tmp_path)
    log = res.log
    assert log is not None and loop.plant_restarts == 1
    # the restart's frame: the run time jumps over the outage (the new plant's start-up)
    jumps = np.flatnonzero(np.diff(log.t) > 0.25)
    assert len(jumps) == 1 and np.all(np.diff(log.t) > 0), "run time monotonic, one outage"
    k = int(jumps[0]) + 1
    n = len(log.t) - k
    assert n >= AFTER_S * RATE_HZ - 1 and k >= n, (k, n)
    pos = [log.channels.index(c) for c in ("x", "y", "z")]
    tilt = [log.channels.index(c) for c in ("roll", "pitch")]
    # no crash: every later sample inside the tilt bound, no failsafe after the first step,
    # every failsafe entry (the outage's) left
    peak_tilt = float(np.max(np.abs(log.output[k:][:, tilt])))
    assert peak_tilt < MAX_TILT_RAD, f"tilt {peak_tilt:.3f} rad after the restart"
    assert not np.any(log.extra["failsafe"][k:]), "in failsafe after the re-engagement"
    kinds = [e.kind for e in res.events]
    assert kinds.count("failsafe_enter") == kinds.count("failsafe_leave") >= 1
    assert not loop.failsafe.active
    # the trajectory restarted at t = 0: the first reference on the new plant is the
    # trajectory's start point (where the new plant is), not a point further along the
    # circle (the last one before the restart was 1.9 m away, where the old plant was)
    r0 = traj.reference(0.0)
    assert np.max(np.abs(log.reference[k] - r0)) < 1e-12, (log.reference[k], r0)
    assert np.linalg.norm(log.reference[k - 1][pos] - r0[pos]) > 1.5
    assert np.linalg.norm(log.output[k - 1][pos] - r0[pos]) > 1.0  # the old plant, far along
    assert np.max(np.abs(log.output[k][pos] - r0[pos])) < 1e-3  # the new one, at the start
    # tracking: the restarted flight follows its nominal response as the first start did
    match = np.max(np.abs(log.output[k:][:, pos] - log.nominal[k:][:, pos]))
    assert match < MAX_MODEL_MATCH_M, f"model match {match:.4f} m after the restart"
    # ... and, being a new engagement by the same rule, is the first start again: the same
    # outputs at the same trajectory time (lockstep, no noise: deterministic plant)
    replay = np.max(np.abs(log.output[k:] - log.output[:n]))
    assert replay < 1e-6, f"the re-engaged flight differs from the first by {replay:.2e}"
    # the run's record says so
    assert res.summary["plant_restarts"] == 1 and res.summary["engagements"] == 2
    assert res.summary["failsafe_exits"] == res.summary["failsafe_events"] >= 1
    engaged = [e for e in events if e["kind"] == "engaged"]
    assert len(engaged) == 1 and engaged[0]["t"] == pytest.approx(log.t[k], abs=1e-9)
