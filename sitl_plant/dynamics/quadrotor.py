"""The hinged quadrotor trainer (Quanser 3 DOF Hover): parameters and initial state.

A rigid body on a pivot at its centre of mass (no gravity torque, three rotational
degrees of freedom), driven by four rotor voltages; the equations are written
once, in :mod:`sitl_plant.dynamics.quadrotor_kernel`: the plant flies them compiled
by numba, and :func:`rhs` (analysis) and ``Plant(config, compiled=False)`` run the
same functions interpreted. Frames: earth NWU (z up), body FLU, Euler angles ZYX.
State (SI units)::

    x = (phi, theta, psi (rad), p, q, r (body rates, rad/s))

Input: the four rotor voltages applied (V, after saturation to +-24 V). At the
origin ``Psi = I`` and ``w x J w`` is second order, so the linearisation from
voltages to (roll, pitch, yaw) is ``J^-1 T / s^2``: Eq. 32 of the paper.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.dynamics.compiled import as_arrays
from vehicle_defs import bundled
from vehicle_defs.params import QuadrotorFields

if TYPE_CHECKING:
    from sitl_plant.dynamics.quadrotor_kernel import QuadrotorKernel
    from sitl_plant.uncertainty import DisturbanceSpec, InputFilter

N_STATES = 6
N_INPUTS = 4
ETA, RATES = slice(0, 3), slice(3, 6)


@dataclass(frozen=True)
class QuadrotorParams(QuadrotorFields):
    """Hinged trainer parameters (fields: :class:`vehicle_defs.params.QuadrotorFields`), checked,
    with the voltage limits; :func:`nominal_params` for the bundled Quanser 3 DOF Hover."""

    def __post_init__(self) -> None:
        for name in ("arm", "kf", "kt", "voltage_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"QuadrotorParams.{name} must be finite and > 0, got {value!r}")
        if len(self.inertia) != 3 or not all(math.isfinite(i) and i > 0 for i in self.inertia):
            raise ValueError(
                f"QuadrotorParams.inertia must be three finite moments > 0, got {self.inertia!r}"
            )

    @property
    def input_min(self) -> tuple[float, ...]:
        """Lower voltage limits (V)."""
        return (-self.voltage_max,) * N_INPUTS

    @property
    def input_max(self) -> tuple[float, ...]:
        """Upper voltage limits (V)."""
        return (self.voltage_max,) * N_INPUTS


def nominal_params() -> QuadrotorParams:
    """The paper's trainer (the bundled ``quadrotor`` vehicle file)."""
    return QuadrotorParams.from_vehicle(bundled("quadrotor"))


def make_kernel(
    p: QuadrotorParams,
    u_trim: Sequence[float],
    input_filter: InputFilter | None = None,
    disturbance: DisturbanceSpec | None = None,
    compiled: bool = True,
) -> QuadrotorKernel:
    """The model of :mod:`sitl_plant.dynamics.quadrotor_kernel` for ``p`` with the plant's
    input pipeline (:class:`~sitl_plant.dynamics.quadrotor_kernel.QuadrotorKernel`):
    ``Delta^2`` ``input_filter`` (any order) on the voltages relative to ``u_trim`` (V),
    ``disturbance`` added (or relative), the voltage clamp; numba's compiled functions
    or, with ``compiled=False``, the same interpreted.

    Imports numba on the first call (not when this module is imported).
    """
    from sitl_plant.dynamics import quadrotor_kernel as qk

    mode = (
        qk.NO_DISTURBANCE
        if disturbance is None
        else qk.RELATIVE
        if disturbance.relative
        else qk.ADDITIVE
    )
    par = qk.pack_params(
        (p.arm * p.kf, p.kt, *p.inertia),
        None if input_filter is None else input_filter.matrices,
    )
    return qk.QuadrotorKernel(par, u_trim, p.input_min, p.input_max, mode, compiled)


def rhs(x: object, u: object, params: QuadrotorParams | None = None) -> np.ndarray:
    """``xdot = f(x, u)`` on numpy arrays (analysis and tests), through the model's one
    source interpreted; ``params`` defaults to :func:`nominal_params`.

    Raises:
        ValueError: ``x`` or ``u`` of the wrong shape.
    """
    p = nominal_params() if params is None else params
    xa, ua = as_arrays(x, u, N_STATES, N_INPUTS, "trainer")
    kernel = make_kernel(p, (0.0,) * N_INPUTS, compiled=False)
    return np.array(kernel.derivative(xa, (), ua))


def initial_state(attitude: Sequence[float] = (0.0, 0.0, 0.0)) -> list[float]:
    """At rest at ``attitude`` (phi, theta, psi, rad); default level."""
    att = [float(c) for c in attitude]
    if len(att) != 3 or not all(map(math.isfinite, att)):
        raise ValueError(f"initial attitude needs 3 finite numbers, got {attitude!r}")
    if abs(att[1]) >= 0.5 * math.pi - 1e-3:
        raise ValueError(f"initial pitch must be inside +-pi/2 (Euler singularity), got {att[1]}")
    return att + [0.0, 0.0, 0.0]
