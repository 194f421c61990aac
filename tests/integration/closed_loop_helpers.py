"""Shared helper of the closed-loop integration tests: one lockstep run against ``ffb-sitl``.

The plant runs as a child process (``ffb-sitl``, never imported) on a free
127.0.0.1 port and is always stopped.
"""

from __future__ import annotations

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.runtime.session import Session
from companion.trajectories import DEFAULT_START, default_trajectory_name, make_trajectory


def run_closed_loop(vehicle: str, mode: str = "ffb", duration: float = 10.0, *, trajectory=None,
                    uncertainty: str = "none", disturbance: str = "none", lockstep: bool = True,
                    state_timeout_s: float = 2.0, **loop_kw):
    """Run the companion against the bundled plant; return the RunResult.

    The state timeout defaults to 2 s in these lockstep runs so a busy CI
    machine cannot trigger the failsafe by descheduling the plant (the failsafe
    tests set it explicitly).
    """
    traj = trajectory or make_trajectory(default_trajectory_name(vehicle), vehicle)
    opts = PlantOptions(vehicle=vehicle, lockstep=lockstep, uncertainty=uncertainty, disturbance=disturbance,
                        initial_position=DEFAULT_START)
    cfg = LoopConfig(vehicle=vehicle, mode=mode, duration_s=duration, lockstep=lockstep,
                     failsafe=FailsafeConfig(state_timeout_s=state_timeout_s), **loop_kw)
    with PlantProcess(opts) as plant:
        return Session(cfg, LinkConfig(connection=plant.connection), traj).run()
