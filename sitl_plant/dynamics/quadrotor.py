"""The hinged quadrotor trainer (Quanser 3 DOF Hover): a rigid body on a pivot.

Frames: earth NWU (z up), body FLU, Euler angles ZYX as everywhere in the
project. The pivot is at the centre of mass, so gravity exerts no torque and
the body has exactly three rotational degrees of freedom. State (SI units)::

    x = (phi, theta, psi (rad), p, q, r (body rates, rad/s))

Input: the four rotor voltages actually applied (V, after saturation to
+-24 V). Rotor thrust and drag torque are proportional to voltage (the
Quanser model), fixed in the body, so the body torque is::

    tau = (l kf (V4 - V2),  l kf (V3 - V1),  kt (-V1 + V2 - V3 + V4))   (N m)

and the motion is Euler's equations ``J w' = tau - w x J w`` with Euler-angle
kinematics ``eta' = Psi(eta) w``. At the origin ``Psi = I`` and ``w x J w`` is
second order, so the linearisation from voltages to (roll, pitch, yaw) is
``J^-1 T / s^2``: exactly Eq. 32 of the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.dynamics.integrate import evaluate_numpy
from sitl_plant.dynamics.kinematics import euler_rates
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


def make_rhs(p: QuadrotorParams) -> Callable[[Sequence[float], Sequence[float]], list[float]]:
    """Return the fast right-hand side ``f(x, u) -> xdot`` on lists of floats."""
    lkf, kt = p.arm * p.kf, p.kt
    jx, jy, jz = p.inertia
    sin, cos = math.sin, math.cos

    def rhs(x: Sequence[float], u: Sequence[float]) -> list[float]:
        ph, th, _ps, wx, wy, wz = x
        v1, v2, v3, v4 = u
        tx = lkf * (v4 - v2)
        ty = lkf * (v3 - v1)
        tz = kt * (v2 + v4 - v1 - v3)
        sph, cph, sth, cth = sin(ph), cos(ph), sin(th), cos(th)
        dph, dth, dps = euler_rates(sph, cph, sth, cth, wx, wy, wz)
        return [
            dph,
            dth,
            dps,
            (tx - (jz - jy) * wy * wz) / jx,
            (ty - (jx - jz) * wz * wx) / jy,
            (tz - (jy - jx) * wx * wy) / jz,
        ]

    return rhs


def make_kernel(
    p: QuadrotorParams,
    u_trim: Sequence[float],
    input_filter: InputFilter | None,
    disturbance: DisturbanceSpec | None,
) -> QuadrotorKernel | None:
    """The compiled trainer (:class:`sitl_plant.dynamics.quadrotor_kernel.QuadrotorKernel`,
    bit-identical to :func:`make_rhs` with the plant's input pipeline): ``Delta^2``
    ``input_filter`` on the voltages (sharing its states), ``disturbance`` added (or
    relative), the voltage clamp; ``Delta^2`` acts on the voltages relative to ``u_trim``
    (V). None for filter orders it does not cover.

    Imports numba on the first call (not when this module is imported).
    """
    unrolled = input_filter.unrolled() if input_filter is not None else None
    if input_filter is not None and unrolled is None:
        return None
    from sitl_plant.dynamics import quadrotor_kernel as qk

    mode = (
        qk.NO_DISTURBANCE
        if disturbance is None
        else qk.RELATIVE
        if disturbance.relative
        else qk.ADDITIVE
    )
    return qk.QuadrotorKernel(
        (p.arm * p.kf, p.kt, *p.inertia),
        u_trim,
        p.input_min,
        p.input_max,
        unrolled[0] if unrolled is not None else None,
        unrolled[1] if unrolled is not None else None,
        mode,
    )


def rhs(x: np.ndarray, u: np.ndarray, params: QuadrotorParams | None = None) -> np.ndarray:
    """``xdot = f(x, u, params)`` on numpy arrays (analysis and tests; slow path);
    ``params`` defaults to :func:`nominal_params`."""
    p = nominal_params() if params is None else params
    return evaluate_numpy(make_rhs(p), x, u, N_STATES, N_INPUTS, "trainer")


def initial_state(attitude: Sequence[float] = (0.0, 0.0, 0.0)) -> list[float]:
    """At rest at ``attitude`` (phi, theta, psi, rad); default level."""
    att = [float(c) for c in attitude]
    if len(att) != 3 or not all(map(math.isfinite, att)):
        raise ValueError(f"initial attitude needs 3 finite numbers, got {attitude!r}")
    if abs(att[1]) >= 0.5 * math.pi - 1e-3:
        raise ValueError(f"initial pitch must be inside +-pi/2 (Euler singularity), got {att[1]}")
    return att + [0.0, 0.0, 0.0]
