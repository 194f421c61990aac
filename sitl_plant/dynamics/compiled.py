"""What :class:`sitl_plant.plant.Plant` needs of a vehicle model's kernels (no numba here).

A model module (:mod:`sitl_plant.dynamics.trirotor_kernel`,
:mod:`sitl_plant.dynamics.quadrotor_kernel`) is written once, as plain Python
functions that numba compiles. :func:`kernel_functions` hands out either the
compiled functions or the same functions interpreted (:func:`interpreted`), so
``Plant(config, compiled=False)`` runs the very source that flies, without a
second copy. A model's :class:`PlantKernel` runs several physics steps of one
held command in one call: the per-step input pipeline (the trainer's
``Delta^2`` and disturbance, the saturation clamp), the RK4 step and the checks
(finite, Euler singularity, ground plane). The plant keeps the bookkeeping:
time, disturbance draws, crash messages, the frozen state.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

#: Outcomes of :meth:`PlantKernel.advance`: all steps accepted, a step diverged
#: (non-finite state or ``|cos(theta)|`` below the singularity threshold), a step
#: went below the ground plane.
OK, DIVERGED, GROUND = 0, 1, 2

_INTERPRETED: dict[str, dict[str, Callable[..., Any]]] = {}


def interpreted(module: types.ModuleType) -> dict[str, Callable[..., Any]]:
    """The numba kernels of ``module`` as plain Python functions, by name.

    Each kernel's ``py_func`` (its Python source, as written) is rebound to a copy
    of the module's globals in which every other kernel is interpreted too, so a
    kernel calling another runs interpreted all the way down (``py_func`` alone
    would call the compiled callee). Under ``NUMBA_DISABLE_JIT=1`` the kernels are
    plain functions already and are returned as they are.
    """
    cached = _INTERPRETED.get(module.__name__)
    if cached is not None:
        return cached
    scope = dict(vars(module))
    functions: dict[str, Callable[..., Any]] = {}
    for name, value in vars(module).items():
        py_func = getattr(value, "py_func", None)
        if isinstance(py_func, types.FunctionType):
            functions[name] = scope[name] = types.FunctionType(
                py_func.__code__, scope, name, py_func.__defaults__, py_func.__closure__
            )
        elif isinstance(value, types.FunctionType) and value.__module__ == module.__name__:
            functions[name] = value
    _INTERPRETED[module.__name__] = functions
    return functions


def kernel_functions(module: types.ModuleType, compiled: bool) -> dict[str, Callable[..., Any]]:
    """The functions of model ``module`` by name: numba's compiled ones (compiled on first
    call or loaded from the disk cache) or :func:`interpreted` ones."""
    if not compiled:
        return interpreted(module)
    return {name: value for name, value in vars(module).items() if hasattr(value, "py_func")} or (
        interpreted(module)  # NUMBA_DISABLE_JIT=1: plain functions
    )


def as_arrays(
    x: object, u: object, n_states: int, n_inputs: int, name: str
) -> tuple[np.ndarray, np.ndarray]:
    """``x`` and ``u`` as float64 arrays of shapes ``(n_states,)``, ``(n_inputs,)``.

    Raises:
        ValueError: another shape, naming the model.
    """
    xa = np.array(x, dtype=np.float64)
    ua = np.array(u, dtype=np.float64)
    if xa.shape != (n_states,) or ua.shape != (n_inputs,):
        raise ValueError(
            f"{name} needs x of shape ({n_states},) and u of shape ({n_inputs},), "
            f"got {xa.shape}, {ua.shape}"
        )
    return xa, ua


class PlantKernel(Protocol):
    """One plant's model: its parameters, states and scratch arrays."""

    #: the held command (physical units), written by the caller before :meth:`advance`
    u_cmd: np.ndarray
    #: the last step's applied input (after disturbance and saturation, physical units)
    u_applied: np.ndarray
    #: the model states (and in-model filter states after them) loaded or advanced
    x: np.ndarray

    @property
    def y(self) -> np.ndarray | None:
        """The published 12-vector (paper frames) of :attr:`x` after the last
        :meth:`advance`, if the model computes it there (:meth:`published`), else None."""

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the plant's state (model states and in-model filter states)."""

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The disturbance's offsets (or relative factors ``d``) for the coming steps."""

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """``n`` steps of ``h`` s; ``frozen``: the vehicle has crashed, only the inputs move.

        Integration stops at the first rejected step (the inputs still advance for all
        ``n``). Returns (steps accepted, outcome, any step saturated, last step saturated).
        """

    def published(self) -> list[float] | None:
        """The published 12-vector (paper frames) of the loaded state after the last
        :meth:`advance`, if the model computes it there, else None."""

    def store(self) -> tuple[list[float], list[float]]:
        """The state after the accepted steps: (model states, in-model filter states)."""

    def rejected(self) -> list[float]:
        """The model states of the rejected step (after an outcome other than OK)."""

    def derivative(self, x: ArrayLike, x_filter: ArrayLike, u: ArrayLike) -> list[float]:
        """``xdot = f(x, u)`` (SI units per second, the disturbance as set): the model
        states' derivatives, then those of the in-model filter states ``x_filter``."""

    def warm_up(self) -> None:
        """Compile the kernels for this model's argument types (or load them from numba's
        disk cache), so that the first :meth:`advance` does not."""
