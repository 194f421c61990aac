"""The tilt-rotor tri-rotor: 18-state nonlinear model (docs/method.md section 5).

Frames: earth NWU (x north, y west, z up), body FLU; Euler angles ZYX,
``R_b^e = Rz(psi) Ry(theta) Rx(phi)``. State order (SI units)::

    x = (v (3, body, m/s), w (3, body rates, rad/s), eta = (phi, theta, psi) (rad),
         lambda = (x, y, z) (earth NWU, m),
         x_a = (w_m1, w_m2, w_m3 (motor speeds, rad/s), a_1, a_2, a_3 (servo tilts, rad)))

Input ``u`` = the six actuator *setpoints* actually applied (after disturbance
and saturation): ``(w_sp1..3 rad/s, a_sp1..3 rad)``. The paper's multiplicative
uncertainty acts on the thrust vector ``rho``, not on ``u``
(``make_rhs(p, rho_filter)``, docs/CONTRACTS.md).

Equations (docs/CONTRACTS.md: the paper's model with an explicit arm length)::

    v'      = g_b(eta) - w x v + (kf / M) H_f rho
    w'      = I^-1 (tau - w x I w),   tau = (l kf H_t - kt H_f) rho
    eta'    = Psi(eta) w
    lambda' = R_b^e(eta) v
    w_mi'   = c_m w_mi + k_m w_spi,   a_i' = c_s a_i + k_s a_spi
    rho     = (w_m1^2 sin a1, w_m2^2 sin a2, w_m3^2 sin a3,
               w_m1^2 cos a1, w_m2^2 cos a2, w_m3^2 cos a3)

Gravity is the standard body-frame direction ``g_b = R^T (0, 0, -g) =
g (sin th, -sin ph cos th, -cos ph cos th)``. The paper prints
``(sin th, -sin th cos th, -cos ph cos th)`` (docs/method.md section 5); its middle
entry does not come from any rotation of the gravity vector (at ``ph != 0,
th = 0`` it would give no lateral component although the body is rolled), so
it is taken as a typo, and the companion's linearisation and feedback
linearisation use the same standard form.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.dynamics.integrate import evaluate_numpy
from sitl_plant.dynamics.kinematics import body_to_earth, euler_rates
from sitl_plant.dynamics.trirotor_fused import make_fused_rhs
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
_S32 = math.sqrt(3.0) / 2.0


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
    ``3 kf omega^2 cos(alpha) = M g`` carries the weight (docs/CONTRACTS.md)."""
    alpha = math.atan2(p.kt, p.arm * p.kf)
    omega = math.sqrt(p.mass * p.g / (3.0 * p.kf * math.cos(alpha)))
    return HoverTrim(alpha=alpha, omega=omega)


def thrust_trim(p: TrirotorParams) -> tuple[float, ...]:
    """``rho`` at hover trim: ``(w^2 sin a,) * 3 + (w^2 cos a,) * 3`` in (rad/s)^2."""
    trim = hover_trim(p)
    q = trim.omega * trim.omega
    return (q * math.sin(trim.alpha),) * 3 + (q * math.cos(trim.alpha),) * 3


def model_constants(p: TrirotorParams) -> tuple[float, ...]:
    """``(g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s)`` (SI units): the constants
    of the flat forms (:mod:`sitl_plant.dynamics.trirotor_fused`, the compiled kernel)."""
    return (p.g, p.kf / p.mass, p.arm * p.kf, p.kt, *p.inertia, p.c_m, p.k_m, p.c_s, p.k_s)


def filter2_coefficients(
    rho_filter: CompanionForm | None,
) -> tuple[float, float, float, float, float] | None:
    """``(a_1, a_2, c_1, c_2, d)`` of a second-order ``Delta^2``; None for the nominal model.

    Raises:
        ValueError: ``rho_filter`` is not of order 2.
    """
    if rho_filter is None:
        return None
    if rho_filter.order != 2:
        raise ValueError(
            f"the flat forms cover a second-order Delta^2, got order {rho_filter.order}"
        )
    (fa1, fa2), (fc1, fc2) = rho_filter.a, rho_filter.c
    return (fa1, fa2, fc1, fc2, rho_filter.d)


def make_kernel(
    p: TrirotorParams, rho_filter: CompanionForm | None, disturbed: bool
) -> TrirotorKernel | None:
    """The compiled model (:class:`sitl_plant.dynamics.trirotor_kernel.TrirotorKernel`,
    bit-identical to :func:`make_rhs`) with ``Delta^2`` ``rho_filter`` on rho and, when
    ``disturbed``, the relative disturbance gain; None for filter orders it does not cover.

    Imports numba on the first call (not when this module is imported).
    """
    if rho_filter is not None and rho_filter.order != 2:
        return None
    from sitl_plant.dynamics.trirotor_kernel import TrirotorKernel

    return TrirotorKernel(
        model_constants(p),
        thrust_trim(p),
        filter2_coefficients(rho_filter),
        disturbed,
        p.input_min,
        p.input_max,
    )


def make_rhs(
    p: TrirotorParams,
    rho_filter: CompanionForm | None = None,
    rho_gain: list[float] | None = None,
    fused: bool = True,
) -> Callable[[Sequence[float], Sequence[float]], list[float]]:
    """Return the fast right-hand side ``f(x, u) -> xdot`` on lists of floats.

    The parameters are bound once as closure constants (the hot path of the
    plant calls this four times per RK4 step).

    With ``rho_filter`` (the paper's multiplicative uncertainty ``Delta^2``,
    docs/CONTRACTS.md) the rigid body sees
    ``rho_applied = rho_trim + Delta^2(s) (rho - rho_trim)`` instead of ``rho``,
    each of the six components filtered separately, and the state is extended by
    the filter states: ``x = (the 18 states above, z)``, ``z`` = ``rho_filter.order``
    states per component in the order of ``rho`` (units (rad/s)^2 s^k). The
    actuator states stay the true motor speeds and tilts.

    With ``rho_gain`` (the paper's relative input disturbance, docs/CONTRACTS.md)
    the deviation of each component of ``rho`` from hover trim (after the
    uncertainty, if any) is multiplied by ``rho_gain[k]`` (dimensionless, 1 = no
    disturbance): ``rho_trim + rho_gain (rho - rho_trim)``, the input of the
    linearised design plant scaled by ``1 + d``. The list is read on every call,
    so the caller updates it in place (the plant redraws it every ``hold_s``
    seconds); the actuator states stay the true ones.

    With ``fused`` (default) the nominal model and the second-order ``Delta^2``
    come as one flat function
    (:func:`sitl_plant.dynamics.trirotor_fused.make_fused_rhs`, bit-identical,
    several times cheaper to call); ``fused=False`` gives the composed form below.
    """
    if rho_gain is not None and len(rho_gain) != N_RHO:
        raise ValueError(
            f"rho_gain needs {N_RHO} entries (one per component of rho), got {len(rho_gain)}"
        )
    if fused and (rho_filter is None or rho_filter.order == 2):
        filter2 = filter2_coefficients(rho_filter)
        return make_fused_rhs(model_constants(p), thrust_trim(p), filter2, rho_gain)
    g = p.g
    kf_m = p.kf / p.mass
    lkf = p.arm * p.kf
    kt = p.kt
    ix, iy, iz = p.inertia
    c_m, k_m, c_s, k_s = p.c_m, p.k_m, p.c_s, p.k_s
    sin, cos = math.sin, math.cos

    def thrust(x: Sequence[float]) -> tuple[float, float, float, float, float, float]:
        """``rho`` of the actuator states in ``x`` ((rad/s)^2)."""
        m1, m2, m3, a1, a2, a3 = x[12:18]
        q1, q2, q3 = m1 * m1, m2 * m2, m3 * m3
        return q1 * sin(a1), q2 * sin(a2), q3 * sin(a3), q1 * cos(a1), q2 * cos(a2), q3 * cos(a3)

    def body(
        x: Sequence[float],
        u: Sequence[float],
        h1: float,
        h2: float,
        h3: float,
        c1: float,
        c2: float,
        c3: float,
    ) -> list[float]:
        """``xdot`` (18 entries) with the rigid body driven by ``rho = (h1, h2, h3, c1, c2, c3)``."""
        (vx, vy, vz, wx, wy, wz, ph, th, ps, _px, _py, _pz, m1, m2, m3, a1, a2, a3) = x[:18]
        # H_f rho and H_t rho
        fx = _S32 * (h3 - h2)
        fy = h1 - 0.5 * (h2 + h3)
        fz = c1 + c2 + c3
        tx = lkf * (_S32 * (c2 - c3)) - kt * fx
        ty = lkf * (0.5 * (c2 + c3) - c1) - kt * fy
        tz = lkf * (h1 + h2 + h3) - kt * fz
        sph, cph = sin(ph), cos(ph)
        sth, cth = sin(th), cos(th)
        sps, cps = sin(ps), cos(ps)
        # v' = g_b - w x v + (kf/M) F
        dvx = g * sth - (wy * vz - wz * vy) + kf_m * fx
        dvy = -g * sph * cth - (wz * vx - wx * vz) + kf_m * fy
        dvz = -g * cph * cth - (wx * vy - wy * vx) + kf_m * fz
        # w' = I^-1 (tau - w x I w)
        dwx = (tx - (iz - iy) * wy * wz) / ix
        dwy = (ty - (ix - iz) * wz * wx) / iy
        dwz = (tz - (iy - ix) * wx * wy) / iz
        # eta' = Psi(eta) w (ZYX)
        dph, dth, dps = euler_rates(sph, cph, sth, cth, wx, wy, wz)
        dpx, dpy, dpz = body_to_earth(sph, cph, sth, cth, sps, cps, vx, vy, vz)
        return [
            dvx,
            dvy,
            dvz,
            dwx,
            dwy,
            dwz,
            dph,
            dth,
            dps,
            dpx,
            dpy,
            dpz,
            c_m * m1 + k_m * u[0],
            c_m * m2 + k_m * u[1],
            c_m * m3 + k_m * u[2],
            c_s * a1 + k_s * u[3],
            c_s * a2 + k_s * u[4],
            c_s * a3 + k_s * u[5],
        ]

    rho_trim = thrust_trim(p)
    drive = body  # the rigid body driven by the rho it is given
    if rho_gain is not None:
        gain = rho_gain
        t1, t2, t3, t4, t5, t6 = rho_trim

        def disturbed_body(
            x: Sequence[float],
            u: Sequence[float],
            h1: float,
            h2: float,
            h3: float,
            c1: float,
            c2: float,
            c3: float,
        ) -> list[float]:
            """:func:`body` with each component of rho's deviation from trim scaled by ``gain``."""
            g1, g2, g3, g4, g5, g6 = gain
            return body(
                x,
                u,
                t1 + g1 * (h1 - t1),
                t2 + g2 * (h2 - t2),
                t3 + g3 * (h3 - t3),
                t4 + g4 * (c1 - t4),
                t5 + g5 * (c2 - t5),
                t6 + g6 * (c3 - t6),
            )

        drive = disturbed_body

    if rho_filter is None:

        def rhs(x: Sequence[float], u: Sequence[float]) -> list[float]:
            return drive(x, u, *thrust(x))

        return rhs

    fa, fc, fd, n = rho_filter.a, rho_filter.c, rho_filter.d, rho_filter.order

    if n == 2:  # every Delta^2 = (1 + a/(s+b))^2: unrolled (hot path)
        (a1, a2), (f1, f2) = fa, fc

        def rhs_second_order(x: Sequence[float], u: Sequence[float]) -> list[float]:
            applied: list[float] = []
            dz: list[float] = []
            for r, r0, z1, z2 in zip(thrust(x), rho_trim, x[18::2], x[19::2]):
                e = r - r0
                applied.append(r0 + f1 * z1 + f2 * z2 + fd * e)
                dz += (e - a1 * z1 - a2 * z2, z1)
            out = drive(x, u, *applied)
            out += dz
            return out

        return rhs_second_order

    channels = tuple(zip(rho_trim, range(N_STATES, N_STATES + N_RHO * n, n)))

    def rhs_uncertain(x: Sequence[float], u: Sequence[float]) -> list[float]:
        applied: list[float] = []
        dz: list[float] = []
        for r, (r0, k) in zip(thrust(x), channels):
            z = x[k : k + n]
            e = r - r0
            y = fd * e
            z1dot = e
            for ai, ci, zi in zip(fa, fc, z):
                y += ci * zi
                z1dot -= ai * zi
            applied.append(r0 + y)
            dz.append(z1dot)
            dz.extend(z[:-1])
        out = drive(x, u, *applied)
        out.extend(dz)
        return out

    return rhs_uncertain


def rhs(x: np.ndarray, u: np.ndarray, params: TrirotorParams | None = None) -> np.ndarray:
    """``xdot = f(x, u, params)`` on numpy arrays (analysis and tests; slow path);
    ``params`` defaults to :func:`nominal_params`."""
    p = nominal_params() if params is None else params
    return evaluate_numpy(make_rhs(p), x, u, N_STATES, N_INPUTS, "tri-rotor")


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


def earth_velocity(x: Sequence[float]) -> tuple[float, float, float]:
    """Earth-frame (NWU) velocity ``R_b^e v`` (m/s) of a tri-rotor state."""
    ph, th, ps = x[6], x[7], x[8]
    return body_to_earth(
        math.sin(ph),
        math.cos(ph),
        math.sin(th),
        math.cos(th),
        math.sin(ps),
        math.cos(ps),
        x[0],
        x[1],
        x[2],
    )
