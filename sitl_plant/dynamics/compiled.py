"""What :class:`sitl_plant.plant.Plant` needs of a compiled vehicle model (no numba here).

A compiled model (:mod:`sitl_plant.dynamics.trirotor_kernel`,
:mod:`sitl_plant.dynamics.quadrotor_kernel`) runs several physics steps of one
held command in one numba call: the per-step input pipeline of the plant (the
trainer's ``Delta^2`` and disturbance, the saturation clamp), the RK4 step and
the checks (finite, Euler singularity, ground plane). The plant keeps the
bookkeeping: time, disturbance draws, crash messages, the frozen state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

#: Outcomes of :meth:`PlantKernel.advance`: all steps accepted, a step diverged
#: (non-finite state or ``|cos(theta)|`` below the singularity threshold), a step
#: went below the ground plane.
OK, DIVERGED, GROUND = 0, 1, 2


class PlantKernel(Protocol):
    """One plant's compiled model: its parameters, states and scratch arrays."""

    #: the held command (physical units), written by the caller before :meth:`advance`
    u_cmd: np.ndarray
    #: the last step's applied input (after disturbance and saturation, physical units)
    u_applied: np.ndarray

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the plant's state (model states and in-model filter states)."""

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The disturbance's offsets (or relative factors ``d``) for the coming steps."""

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """``n`` steps of ``h`` s; ``frozen``: the vehicle has crashed, only the inputs move.

        Integration stops at the first rejected step (the inputs still advance for all
        ``n``). Returns (steps accepted, outcome, any step saturated, last step saturated).
        """

    def store(self) -> tuple[list[float], list[float]]:
        """The state after the accepted steps: (model states, in-model filter states)."""

    def rejected(self) -> list[float]:
        """The model states of the rejected step (after an outcome other than OK)."""

    def warm_up(self) -> None:
        """Compile the kernels for this model's argument types (or load them from numba's
        disk cache), so that the first :meth:`advance` does not."""
