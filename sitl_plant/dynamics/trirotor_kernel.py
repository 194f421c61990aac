"""The tri-rotor's equations, written once: what the plant flies and what a reader reads.

Plain Python functions on float64 arrays that numba compiles (``@numba.njit``):
the plant advances every physics step of a control period in one compiled call
(:func:`advance`), and the very same functions run interpreted through
:func:`sitl_plant.dynamics.compiled.interpreted` (``Plant(config, compiled=False)``,
:func:`sitl_plant.dynamics.trirotor.rhs`) or with ``NUMBA_DISABLE_JIT=1``. There is
no second copy: the tests check the model against independent references (closed
forms, the paper's linearisation, an integration of docs/method.md's equations).

Frames: earth NWU (x north, y west, z up), body FLU; Euler angles ZYX,
``R_b^e = Rz(psi) Ry(theta) Rx(phi)``. State (SI units)::

    x = (v (3, body, m/s), w (3, body rates, rad/s), eta = (phi, theta, psi) (rad),
         lambda = (x, y, z) (earth NWU, m),
         x_a = (w_m1, w_m2, w_m3 (motor speeds, rad/s), a_1, a_2, a_3 (servo tilts, rad)),
         [z: Delta^2's n states per component of rho, in the order of rho])

Input ``u`` = the six actuator setpoints applied (after saturation):
``(w_sp1..3 rad/s, a_sp1..3 rad)``. Equations (docs/method.md section 5,
docs/CONTRACTS.md: the paper's model with an explicit arm length)::

    v'      = g_b(eta) - w x v + (kf / M) H_f rho_a
    w'      = I^-1 (tau - w x I w),   tau = (l kf H_t - kt H_f) rho_a
    eta'    = Psi(eta) w
    lambda' = R_b^e(eta) v
    w_mi'   = c_m w_mi + k_m w_spi,   a_i' = c_s a_i + k_s a_spi
    rho     = (w_m1^2 sin a1, w_m2^2 sin a2, w_m3^2 sin a3,
               w_m1^2 cos a1, w_m2^2 cos a2, w_m3^2 cos a3)

with ``g_b = R^T (0, 0, -g) = g (sin th, -sin ph cos th, -cos ph cos th)`` (the paper
prints ``-sin th cos th`` in the middle entry, taken as a typo: docs/method.md), and
the model error on the thrust vector (docs/CONTRACTS.md): the paper's
multiplicative uncertainty ``rho_u = rho_trim + Delta^2(s) (rho - rho_trim)``, each
component filtered separately in the companion form of
:class:`sitl_plant.uncertainty.CompanionForm`, and the relative disturbance
``rho_a = rho_trim + (1 + d) (rho_u - rho_trim)``. The actuator states stay the
true ones.

Parameters travel as one float64 array ``par`` (:func:`pack_params`)::

    par = (g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s,     # SI units
           rho_trim (6, (rad/s)^2),
           gain (6, the disturbance's 1 + d), disturbed (1 or 0),
           n (the order of Delta^2, -1 without), d, a_1 .. a_n, c_1 .. c_n)

Compiled without ``fastmath`` (no reassociation, no fused multiply-add): the compiled
and the interpreted form compute the same bits. The kernels are cached on disk
(``cache=True``); numba's cache sees a change of this file only, so everything a
kernel calls is in it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike

#: sqrt(3)/2, the rotor arms' lateral direction cosine.
_S32 = math.sqrt(3.0) / 2.0
#: |cos(theta)| below this counts as the Euler singularity.
COS_THETA_MIN = 1e-6
#: Outcomes (the values of :mod:`sitl_plant.dynamics.compiled`, written out: numba's cache
#: of this module would not see a change there).
OK, DIVERGED, GROUND = 0, 1, 2
#: Rigid-body and actuator states (with ``Delta^2`` of order n: 6 n more).
N_BODY = 18
#: Indices into ``par``.
TRIM, GAIN, DISTURBED, ORDER, D, A = 11, 17, 23, 24, 25, 26


def pack_params(
    constants: Sequence[float],
    rho_trim: Sequence[float],
    delta2: tuple[Sequence[float], Sequence[float], float] | None,
    disturbed: bool,
) -> np.ndarray:
    """``par`` of the kernels (no disturbance drawn yet: gain 1).

    Args:
        constants: ``(g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s)`` (SI units).
        rho_trim: ``rho`` at hover trim, (rad/s)^2 (six entries).
        delta2: ``(a, c, d)`` of ``Delta^2``'s companion form (any order), or None (nominal).
        disturbed: whether the relative disturbance gain acts on rho.
    """
    if len(constants) != 11 or len(rho_trim) != 6:
        raise ValueError(
            f"pack_params needs 11 constants and 6 trim thrusts, got {len(constants)}, {len(rho_trim)}"
        )
    if delta2 is None:
        filt: list[float] = [-1.0, 0.0]
    else:
        a, c, d = delta2
        if len(a) != len(c):
            raise ValueError(f"Delta^2 needs as many c as a coefficients, got {len(a)}, {len(c)}")
        filt = [float(len(a)), d, *a, *c]
    return np.array(
        [*constants, *rho_trim, *([1.0] * 6), 1.0 if disturbed else 0.0, *filt], dtype=np.float64
    )


def n_states(par: np.ndarray) -> int:
    """Length of the state vector of ``par``'s model: 18, plus ``6 n`` with ``Delta^2``."""
    return N_BODY + 6 * max(0, int(par[ORDER]))


@numba.njit(cache=True)
def model_error(
    r: float, k: int, n: int, disturbed: bool, x: np.ndarray, par: np.ndarray, out: np.ndarray
) -> float:
    """Component ``k`` of rho (``r``, (rad/s)^2) through ``Delta^2`` of order ``n`` (none if
    negative) and, when ``disturbed``, the disturbance gain; writes the derivatives of its
    filter states into ``out``."""
    r0 = par[TRIM + k]
    if n >= 0:  # rho_trim + Delta^2 (rho - rho_trim): y = c.z + d e, z1' = e - a.z, z_j' = z_(j-1)
        e = r - r0
        i0 = N_BODY + n * k
        y = r0
        for j in range(n):
            y = y + par[A + n + j] * x[i0 + j]
        r = y + par[D] * e
        if n > 0:
            dz = e
            for j in range(n):
                dz = dz - par[A + j] * x[i0 + j]
            out[i0] = dz
            for j in range(1, n):
                out[i0 + j] = x[i0 + j - 1]
    if disturbed:  # the deviation from trim scaled by 1 + d
        r = r0 + par[GAIN + k] * (r - r0)
    return r


@numba.njit(cache=True)
def rotation_body_to_earth(
    sph: float, cph: float, sth: float, cth: float, sps: float, cps: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """``R_b^e = Rz(psi) Ry(theta) Rx(phi)`` (rows), body FLU to earth NWU, from the sines and
    cosines of phi, theta, psi (the same matrix maps body FRD to earth NED for NED angles)."""
    return (
        (cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph),
        (sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph),
        (-sth, cth * sph, cth * cph),
    )


@numba.njit(cache=True)
def gravity_body(
    g: float, sph: float, cph: float, sth: float, cth: float
) -> tuple[float, float, float]:
    """``g_b = R^T (0, 0, -g) = g (sin th, -sin ph cos th, -cos ph cos th)``: gravity (m/s^2)
    in body FLU, from the sines and cosines of phi and theta."""
    return (g * sth, -g * sph * cth, -g * cph * cth)


@numba.njit(cache=True)
def earth_velocity(
    sph: float, cph: float, sth: float, cth: float, sps: float, cps: float, x: np.ndarray
) -> tuple[float, float, float]:
    """``lambda' = R_b^e v`` (earth NWU, m/s) of the body velocity ``x[0:3]``, from the
    sines and cosines of phi, theta, psi."""
    vx, vy, vz = x[0], x[1], x[2]
    r0, r1, r2 = rotation_body_to_earth(sph, cph, sth, cth, sps, cps)
    return (
        r0[0] * vx + r0[1] * vy + r0[2] * vz,
        r1[0] * vx + r1[1] * vy + r1[2] * vz,
        r2[0] * vx + r2[1] * vy + r2[2] * vz,
    )


@numba.njit(cache=True)
def rhs_into(x: np.ndarray, u: np.ndarray, par: np.ndarray, out: np.ndarray) -> None:
    """``out = f(x, u)`` (see the module docstring; ``x`` and ``out`` of :func:`n_states`)."""
    g, kf_m, lkf, kt = par[0], par[1], par[2], par[3]
    ix, iy, iz = par[4], par[5], par[6]
    c_m, k_m, c_s, k_s = par[7], par[8], par[9], par[10]
    wx, wy, wz = x[3], x[4], x[5]
    vx, vy, vz = x[0], x[1], x[2]
    ph, th, ps = x[6], x[7], x[8]
    m1, m2, m3, a1, a2, a3 = x[12], x[13], x[14], x[15], x[16], x[17]
    # rho: the thrust vector of the actuator states, then the model error
    q1, q2, q3 = m1 * m1, m2 * m2, m3 * m3
    n, dist = int(par[ORDER]), par[DISTURBED] != 0.0
    h1 = model_error(q1 * math.sin(a1), 0, n, dist, x, par, out)
    h2 = model_error(q2 * math.sin(a2), 1, n, dist, x, par, out)
    h3 = model_error(q3 * math.sin(a3), 2, n, dist, x, par, out)
    c1 = model_error(q1 * math.cos(a1), 3, n, dist, x, par, out)
    c2 = model_error(q2 * math.cos(a2), 4, n, dist, x, par, out)
    c3 = model_error(q3 * math.cos(a3), 5, n, dist, x, par, out)
    # H_f rho and H_t rho
    fx = _S32 * (h3 - h2)
    fy = h1 - 0.5 * (h2 + h3)
    fz = c1 + c2 + c3
    tx = lkf * (_S32 * (c2 - c3)) - kt * fx
    ty = lkf * (0.5 * (c2 + c3) - c1) - kt * fy
    tz = lkf * (h1 + h2 + h3) - kt * fz
    sph, cph = math.sin(ph), math.cos(ph)
    sth, cth = math.sin(th), math.cos(th)
    sps, cps = math.sin(ps), math.cos(ps)
    # v' = g_b - w x v + (kf/M) F
    gx, gy, gz = gravity_body(g, sph, cph, sth, cth)
    out[0] = gx - (wy * vz - wz * vy) + kf_m * fx
    out[1] = gy - (wz * vx - wx * vz) + kf_m * fy
    out[2] = gz - (wx * vy - wy * vx) + kf_m * fz
    # w' = I^-1 (tau - w x I w)
    out[3] = (tx - (iz - iy) * wy * wz) / ix
    out[4] = (ty - (ix - iz) * wz * wx) / iy
    out[5] = (tz - (iy - ix) * wx * wy) / iz
    # eta' = Psi(eta) w (ZYX)
    t = wy * sph + wz * cph
    out[6] = wx + t * sth / cth
    out[7] = wy * cph - wz * sph
    out[8] = t / cth
    # lambda' = R_b^e v
    out[9], out[10], out[11] = earth_velocity(sph, cph, sth, cth, sps, cps, x)
    # actuators: first order towards the setpoints
    out[12] = c_m * m1 + k_m * u[0]
    out[13] = c_m * m2 + k_m * u[1]
    out[14] = c_m * m3 + k_m * u[2]
    out[15] = c_s * a1 + k_s * u[3]
    out[16] = c_s * a2 + k_s * u[4]
    out[17] = c_s * a3 + k_s * u[5]


@numba.njit(cache=True)
def rk4_into(
    x: np.ndarray, u: np.ndarray, h: float, par: np.ndarray, work: np.ndarray, out: np.ndarray
) -> None:
    """``out`` = one classical Runge-Kutta step of ``h`` s from ``x`` holding ``u``;
    ``work`` is scratch of shape (5, len(x))."""
    n = len(x)
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    h2 = 0.5 * h
    rhs_into(x, u, par, k1)
    for i in range(n):
        xt[i] = x[i] + h2 * k1[i]
    rhs_into(xt, u, par, k2)
    for i in range(n):
        xt[i] = x[i] + h2 * k2[i]
    rhs_into(xt, u, par, k3)
    for i in range(n):
        xt[i] = x[i] + h * k3[i]
    rhs_into(xt, u, par, k4)
    h6 = h / 6.0
    for i in range(n):
        out[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


@numba.njit(cache=True)
def advance(
    x: np.ndarray,
    u_cmd: np.ndarray,
    n: int,
    h: float,
    par: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    u_applied: np.ndarray,
    work: np.ndarray,
    x_new: np.ndarray,
    y: np.ndarray,
) -> tuple[int, int, bool]:
    """Up to ``n`` RK4 steps of ``h`` s holding command ``u_cmd`` (physical units), in place.

    The command clamped to ``[u_min, u_max]`` (into ``u_applied``; NaN passes
    through), then per step one RK4 step and the checks: a non-finite state or
    ``|cos(theta)| < COS_THETA_MIN`` is ``DIVERGED``, ``z < 0`` (earth NWU) is
    ``GROUND``. On either the loop stops with ``x`` the state before that step and
    ``x_new`` the rejected one (the caller freezes the vehicle or sets it on the
    ground). ``y`` gets the published outputs of the final ``x`` (:func:`outputs_into`).
    Returns ``(steps accepted, outcome, saturated)``.
    """
    m = len(x)
    saturated = False
    for i in range(len(u_cmd)):
        v, lo, hi = u_cmd[i], u_min[i], u_max[i]
        a = lo if v < lo else hi if v > hi else v
        saturated = saturated or v < lo or v > hi
        u_applied[i] = a
    accepted, outcome = n, OK
    for k in range(n):
        rk4_into(x, u_applied, h, par, work, x_new)
        s = 0.0  # a NaN or an infinity makes the sum non-finite
        for i in range(N_BODY):
            s += x_new[i]
        finite = math.isfinite(s)
        if m > N_BODY:
            s = 0.0
            for i in range(N_BODY, m):
                s += x_new[i]
            finite = finite and math.isfinite(s)
        if not finite or abs(math.cos(x_new[7])) < COS_THETA_MIN:
            accepted, outcome = k, DIVERGED
            break
        if x_new[11] < 0.0:
            accepted, outcome = k, GROUND
            break
        for i in range(m):  # a loop, not x[:] = x_new (whose shape check costs seconds to compile)
            x[i] = x_new[i]
    outputs_into(x, y)
    return accepted, outcome, saturated


@numba.njit(cache=True)
def outputs_into(x: np.ndarray, y: np.ndarray) -> None:
    """The published 12-vector of state ``x`` (paper frames): attitude (rad), body rates
    (rad/s), position (earth NWU, m), velocity (earth NWU, m/s)."""
    ph, th, ps = x[6], x[7], x[8]
    y[0], y[1], y[2] = ph, th, ps
    y[3], y[4], y[5] = x[3], x[4], x[5]
    y[6], y[7], y[8] = x[9], x[10], x[11]
    y[9], y[10], y[11] = earth_velocity(
        math.sin(ph), math.cos(ph), math.sin(th), math.cos(th), math.sin(ps), math.cos(ps), x
    )


class TrirotorKernel:
    """The tri-rotor of one plant (:class:`sitl_plant.dynamics.compiled.PlantKernel`):
    parameters, states and scratch arrays, run compiled or interpreted.

    Args:
        par: :func:`pack_params`.
        u_min, u_max: the setpoint limits (rad/s x3, rad x3).
        compiled: numba's compiled functions, or the same source interpreted.
    """

    def __init__(
        self, par: np.ndarray, u_min: Sequence[float], u_max: Sequence[float], compiled: bool
    ) -> None:
        from sitl_plant.dynamics.compiled import kernel_functions

        f = kernel_functions(sys.modules[__name__], compiled)
        self._advance, self._rhs = f["advance"], f["rhs_into"]
        self.par = par
        self.n_states = n_states(par)
        self.u_min = np.array(u_min, dtype=np.float64)
        self.u_max = np.array(u_max, dtype=np.float64)
        self.u_cmd = np.zeros(6)
        self.u_applied = np.zeros(6)
        self.x = np.zeros(self.n_states)
        self.x_new = np.zeros(self.n_states)
        self._work = np.zeros((5, self.n_states))
        #: the published 12-vector of the loaded state after the last :meth:`advance`
        self.y = np.zeros(12)

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the 18 model states and the ``Delta^2`` states (6 n, or none)."""
        self.x[:N_BODY] = x
        self.x[N_BODY:] = x_filter

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The relative disturbance ``d`` on each component of rho: gain ``1 + d``."""
        self.par[GAIN : GAIN + 6] = [1.0 + d for d in offsets]

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """:func:`advance` on the loaded state with the command ``u_cmd``; frozen: clamp only."""
        accepted, outcome, sat = self._advance(
            self.x,
            self.u_cmd,
            0 if frozen else n,
            h,
            self.par,
            self.u_min,
            self.u_max,
            self.u_applied,
            self._work,
            self.x_new,
            self.y,
        )
        return accepted, outcome, bool(sat), bool(sat)  # interpreted: numpy's bools

    def published(self) -> list[float] | None:
        """The published 12-vector of the loaded state after the last :meth:`advance`
        (:func:`outputs_into`, computed in the same call)."""
        return self.y.tolist()  # type: ignore[no-any-return]

    def store(self) -> tuple[list[float], list[float]]:
        """The 18 model states and the ``Delta^2`` states after the accepted steps."""
        xs = self.x.tolist()
        return xs[:N_BODY], xs[N_BODY:]

    def rejected(self) -> list[float]:
        """The 18 model states of the rejected step."""
        return self.x_new[:N_BODY].tolist()  # type: ignore[no-any-return]

    def derivative(self, x: ArrayLike, x_filter: ArrayLike, u: ArrayLike) -> list[float]:
        """``xdot`` at the 18 model states ``x`` and the filter states ``x_filter`` with
        input ``u``: the 18 model states' derivatives, then the filter states'."""
        xa = np.concatenate([np.asarray(x, np.float64), np.asarray(x_filter, np.float64)])
        out = np.zeros(len(xa))
        self._rhs(xa, np.array(u, dtype=np.float64), self.par, out)
        return out.tolist()  # type: ignore[no-any-return]

    def warm_up(self) -> None:
        """Compile the kernels for these argument types (or load them from the disk cache)."""
        self.advance(0, 1e-3, True)
        self.derivative(self.x[:N_BODY], self.x[N_BODY:], self.u_cmd)
