"""Shared helper of the closed-loop integration tests: one lockstep run against ``ffb-sitl``.

The plant runs as a child process (``ffb-sitl``, never imported) on a free
127.0.0.1 port and is always stopped.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.run import CompanionRun
from companion.trajectories import DEFAULT_START, default_trajectory_name, make_trajectory


def run_closed_loop(
    vehicle: str,
    mode: str = "ffb",
    duration: float = 10.0,
    *,
    trajectory=None,
    uncertainty: str = "none",
    disturbance: str = "none",
    lockstep: bool = True,
    state_timeout_s: float = 2.0,
    **loop_kw,
):
    """Run the companion against the bundled plant; return the RunResult.

    The state timeout defaults to 2 s (plant time in lockstep, wall time in real time);
    the failsafe tests set it explicitly.
    """
    traj = trajectory or make_trajectory(default_trajectory_name(vehicle), vehicle)
    opts = PlantOptions(
        vehicle=vehicle,
        lockstep=lockstep,
        uncertainty=uncertainty,
        disturbance=disturbance,
        initial_position=DEFAULT_START,
    )
    cfg = LoopConfig(
        vehicle=vehicle,
        mode=mode,
        duration_s=duration,
        lockstep=lockstep,
        failsafe=FailsafeConfig(state_timeout_s=state_timeout_s),
        **loop_kw,
    )
    with PlantProcess(opts) as plant:
        return CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run()


def run_loop_with_action(
    loop, link, at_step: int | None = None, action: Callable[[], None] | None = None
):
    """Run ``loop`` (a :class:`~companion.runtime.loop.Loop`) and close ``link`` after it.

    With ``action``, call it from a thread once the loop has made ``at_step``
    steps (or after 30 s). Returns the RunResult.
    """
    th = None
    if action is not None:

        def body():
            t_end = time.monotonic() + 30.0
            while loop.steps < at_step and time.monotonic() < t_end:
                time.sleep(0.002)
            action()

        th = threading.Thread(target=body, daemon=True)
        th.start()
    try:
        return loop.run()
    finally:
        if th is not None:
            th.join(10)
        link.close()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for a Zenoh endpoint)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
