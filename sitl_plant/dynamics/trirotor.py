"""The tilt-rotor tri-rotor: parameters, hover trim and initial state of the 18-state model.

The equations are written once, in :mod:`sitl_plant.dynamics.trirotor_kernel`
(docs/method.md section 5): the plant flies them compiled by numba, and
:func:`rhs` (analysis) and ``Plant(config, compiled=False)`` run the same
functions interpreted. Frames: earth NWU (x north, y west, z up), body FLU;
Euler angles ZYX, ``R_b^e = Rz(psi) Ry(theta) Rx(phi)``. State order (SI units)::

    x = (v (3, body, m/s), w (3, body rates, rad/s), eta = (phi, theta, psi) (rad),
         lambda = (x, y, z) (earth NWU, m),
         x_a = (w_m1, w_m2, w_m3 (motor speeds, rad/s), a_1, a_2, a_3 (servo tilts, rad)))

Input ``u`` = the six actuator *setpoints* actually applied (after saturation):
``(w_sp1..3 rad/s, a_sp1..3 rad)``. The paper's multiplicative uncertainty and the
relative disturbance act on the thrust vector ``rho``, not on ``u``
(docs/CONTRACTS.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.dynamics.compiled import as_arrays
from vehicle_defs import bundled
from vehicle_defs.params import TrirotorFields

if TYPE_CHECKING:
    from sitl_plant.dynamics.trirotor_kernel import TrirotorKernel
    from sitl_plant.uncertainty import CompanionForm

N_STATES = 18
N_INPUTS = 6
#: Components of the thrust vector rho.
N_RHO = 6
#: Index slices into the state vector.
V, W, ETA, POS, MOTORS, SERVOS = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(12, 15),
    slice(15, 18),
)


@dataclass(frozen=True)
class TrirotorParams(TrirotorFields):
    """Tri-rotor parameters (fields: :class:`vehicle_defs.params.TrirotorFields`), checked,
    with the setpoint limits; from a vehicle file with :meth:`from_vehicle`,
    :func:`nominal_params` for the bundled paper vehicle."""

    def __post_init__(self) -> None:
        positive = {
            "mass": self.mass,
            "arm": self.arm,
            "kf": self.kf,
            "g": self.g,
            "motor_speed_max": self.motor_speed_max,
            "servo_angle_max": self.servo_angle_max,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrirotorParams.{name} must be finite and > 0, got {value!r}")
        if len(self.inertia) != 3 or not all(math.isfinite(i) and i > 0 for i in self.inertia):
            raise ValueError(
                f"TrirotorParams.inertia must be three finite moments > 0, got {self.inertia!r}"
            )
        if not (self.c_m < 0 and self.c_s < 0):
            raise ValueError(
                f"actuator poles c_m, c_s must be negative, got {self.c_m}, {self.c_s}"
            )
        if not (math.isfinite(self.kt) and self.kt >= 0):
            raise ValueError(f"TrirotorParams.kt must be finite and >= 0, got {self.kt!r}")

    @property
    def input_min(self) -> tuple[float, ...]:
        """Lower setpoint limits (rad/s x3, rad x3)."""
        return (0.0,) * 3 + (-self.servo_angle_max,) * 3

    @property
    def input_max(self) -> tuple[float, ...]:
        """Upper setpoint limits (rad/s x3, rad x3)."""
        return (self.motor_speed_max,) * 3 + (self.servo_angle_max,) * 3


def nominal_params() -> TrirotorParams:
    """The paper's tri-rotor (the bundled ``trirotor`` vehicle file)."""
    return TrirotorParams.from_vehicle(bundled("trirotor"))


@dataclass(frozen=True)
class HoverTrim:
    """Hover equilibrium at zero attitude: all servos at ``alpha``, all motors at ``omega``."""

    alpha: float  # rad
    omega: float  # rad/s

    @property
    def setpoints(self) -> tuple[float, ...]:
        """The six actuator setpoints holding this trim (unit-DC-gain actuators)."""
        return (self.omega,) * 3 + (self.alpha,) * 3


def hover_trim(p: TrirotorParams) -> HoverTrim:
    """Hover trim: ``tan(alpha) = kt / (l kf)`` cancels the drag yaw torque and
    ``3 kf omega^2 cos(alpha) = M g`` carries the weight (docs/CONTRACTS.md;
    :meth:`vehicle_defs.params.TrirotorFields.hover_trim`)."""
    omega, alpha = p.hover_trim()
    return HoverTrim(alpha=alpha, omega=omega)


def thrust_trim(p: TrirotorParams) -> tuple[float, ...]:
    """``rho`` at hover trim: ``(w^2 sin a,) * 3 + (w^2 cos a,) * 3`` in (rad/s)^2."""
    trim = hover_trim(p)
    q = trim.omega * trim.omega
    return (q * math.sin(trim.alpha),) * 3 + (q * math.cos(trim.alpha),) * 3


def model_constants(p: TrirotorParams) -> tuple[float, ...]:
    """``(g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s)`` (SI units): the constants
    of the model (:func:`sitl_plant.dynamics.trirotor_kernel.pack_params`)."""
    return (p.g, p.kf / p.mass, p.arm * p.kf, p.kt, *p.inertia, p.c_m, p.k_m, p.c_s, p.k_s)


def make_kernel(
    p: TrirotorParams,
    rho_filter: CompanionForm | None = None,
    disturbed: bool = False,
    compiled: bool = True,
) -> TrirotorKernel:
    """The model of :mod:`sitl_plant.dynamics.trirotor_kernel` for ``p``
    (:class:`~sitl_plant.dynamics.trirotor_kernel.TrirotorKernel`): with ``Delta^2``
    ``rho_filter`` (any order) on rho and, when ``disturbed``, the relative disturbance
    gain; numba's compiled functions or, with ``compiled=False``, the same interpreted.

    Imports numba on the first call (not when this module is imported).
    """
    from sitl_plant.dynamics import trirotor_kernel as tk

    delta2 = None if rho_filter is None else (rho_filter.a, rho_filter.c, rho_filter.d)
    par = tk.pack_params(model_constants(p), thrust_trim(p), delta2, disturbed)
    return tk.TrirotorKernel(par, p.input_min, p.input_max, compiled)


def rhs(
    x: object,
    u: object,
    params: TrirotorParams | None = None,
    rho_filter: CompanionForm | None = None,
    rho_offsets: Sequence[float] | None = None,
) -> np.ndarray:
    """``xdot = f(x, u)`` on numpy arrays (analysis and tests), through the model's one
    source interpreted: ``x`` the 18 states followed by ``Delta^2``'s (with
    ``rho_filter``), ``u`` the six setpoints; ``rho_offsets`` the relative disturbance
    ``d`` per component of rho. ``params`` defaults to :func:`nominal_params`.

    Raises:
        ValueError: ``x`` or ``u`` of the wrong shape, or ``rho_offsets`` not six values.
    """
    p = nominal_params() if params is None else params
    n = N_STATES + (0 if rho_filter is None else N_RHO * rho_filter.order)
    xa, ua = as_arrays(x, u, n, N_INPUTS, "tri-rotor")
    if rho_offsets is not None and len(rho_offsets) != N_RHO:
        raise ValueError(
            f"rho_offsets needs {N_RHO} entries (one per component of rho), got {len(rho_offsets)}"
        )
    kernel = make_kernel(p, rho_filter, rho_offsets is not None, compiled=False)
    if rho_offsets is not None:
        kernel.set_disturbance(rho_offsets)
    return np.array(kernel.derivative(xa[:N_STATES], xa[N_STATES:], ua))


def initial_state(
    p: TrirotorParams,
    position: Sequence[float] = (0.0, 0.0, 1.0),
    attitude: Sequence[float] = (0.0, 0.0, 0.0),
) -> list[float]:
    """Hover-trim state at ``position`` (earth NWU, m) and ``attitude`` (phi, theta,
    psi, rad): zero velocity and rates, actuators at their trim values."""
    pos = [float(c) for c in position]
    att = [float(c) for c in attitude]
    if len(pos) != 3 or len(att) != 3 or not all(map(math.isfinite, pos + att)):
        raise ValueError(
            f"initial position and attitude need 3 finite numbers each, got {position!r}, {attitude!r}"
        )
    if pos[2] < 0.0:
        raise ValueError(f"initial z (NWU, up) must be >= 0 (ground plane at z = 0), got {pos[2]}")
    if abs(att[1]) >= 0.5 * math.pi - 1e-3:
        raise ValueError(f"initial pitch must be inside +-pi/2 (Euler singularity), got {att[1]}")
    trim = hover_trim(p)
    return [0.0] * 6 + att + pos + [trim.omega] * 3 + [trim.alpha] * 3


def outputs(x: Sequence[float] | np.ndarray) -> list[float]:
    """The published 12-vector of the 18 model states ``x`` (paper frames): attitude (rad),
    body rates (rad/s), position and velocity (earth NWU, m, m/s), by
    :func:`sitl_plant.dynamics.trirotor_kernel.outputs_into` (compiled)."""
    from sitl_plant.dynamics import trirotor_kernel as tk

    y = np.zeros(12)
    tk.outputs_into(np.array(x[:N_STATES], dtype=np.float64), y)
    return y.tolist()  # type: ignore[no-any-return]
