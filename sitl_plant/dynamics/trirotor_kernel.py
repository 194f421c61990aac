"""The tri-rotor's physics compiled with numba: right-hand side, RK4 step, multi-step advance.

The same model as :mod:`sitl_plant.dynamics.trirotor` (the readable, composed
reference) and :mod:`sitl_plant.dynamics.trirotor_fused` (its flat Python
form), written as ``@numba.njit`` kernels on float64 numpy arrays, so that one
call advances every physics step of a control period without the interpreter.
Covered: the nominal model, the paper's second-order ``Delta^2`` on the thrust
vector ``rho`` and the relative disturbance gain on ``rho``, in any
combination; other filter orders use the Python form.

Bit-identical to the Python forms: the same expressions in the same order,
compiled without ``fastmath`` (no reassociation, no fused multiply-add), with
``sin`` and ``cos`` from the same C library, so every state equals the Python
plant's to the last bit (checked by tests/unit/test_trirotor_kernel.py on
random states, inputs, filters and gains).

Frames, units and state order: :mod:`sitl_plant.dynamics.trirotor` (18 states
``v, w, eta, lambda, motor speeds, servo tilts``, then with ``Delta^2`` two
filter states per component of ``rho``, units (rad/s)^2 s and (rad/s)^2 s^2).

Parameters travel as one float64 array ``par`` (:func:`pack_params`)::

    par = (g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s,   # SI units
           rho_trim (6, (rad/s)^2), a_1, a_2, c_1, c_2, d)        # Delta^2 (zeros if nominal)

Whether ``Delta^2`` is present follows from the state's length (18 or 30).
The kernels compile on their first call and are cached on disk (``cache=True``);
importing this module compiles nothing (:func:`warm_up` compiles or loads them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

#: sqrt(3)/2, the rotor arms' lateral direction cosine (as in the Python forms).
_S32 = math.sqrt(3.0) / 2.0
#: |cos(theta)| below this counts as the Euler singularity (as in :mod:`sitl_plant.plant`).
COS_THETA_MIN = 1e-6
#: Outcomes (the values of :mod:`sitl_plant.dynamics.compiled`, written out: numba's cache
#: of this module would not see a change there).
OK, DIVERGED, GROUND = 0, 1, 2
#: Length of ``par``.
N_PAR = 22
#: Rigid-body and actuator states; each component of rho adds two with ``Delta^2``.
N_BODY = 18
N_FILTERED = 30


def pack_params(
    constants: Sequence[float],
    rho_trim: Sequence[float],
    filter2: Sequence[float] | None,
) -> np.ndarray:
    """``par`` of the kernels.

    Args:
        constants: ``(g, kf / M, l kf, kt, ix, iy, iz, c_m, k_m, c_s, k_s)`` (SI units).
        rho_trim: ``rho`` at hover trim, (rad/s)^2 (six entries).
        filter2: ``(a_1, a_2, c_1, c_2, d)`` of the second-order ``Delta^2``
            (:class:`sitl_plant.uncertainty.CompanionForm`), or None (nominal).
    """
    if len(constants) != 11 or len(rho_trim) != 6:
        raise ValueError(
            f"pack_params needs 11 constants and 6 trim thrusts, got {len(constants)}, {len(rho_trim)}"
        )
    f = (0.0,) * 5 if filter2 is None else tuple(filter2)
    if len(f) != 5:
        raise ValueError(f"filter2 needs (a_1, a_2, c_1, c_2, d), got {filter2!r}")
    return np.array([*constants, *rho_trim, *f], dtype=np.float64)


@numba.njit(cache=True)
def rhs_into(
    x: np.ndarray,
    u: np.ndarray,
    par: np.ndarray,
    gain: np.ndarray,
    gained: bool,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """``out = f(x, u)``: ``x`` 18 states (nominal) or 30 (with ``Delta^2``), ``u`` the six
    applied setpoints (rad/s x3, rad x3), ``gain`` the disturbance's six factors on rho's
    deviation from trim (read only when ``gained``)."""
    g, kf_m, lkf, kt = par[0], par[1], par[2], par[3]
    ix, iy, iz = par[4], par[5], par[6]
    c_m, k_m, c_s, k_s = par[7], par[8], par[9], par[10]
    t1, t2, t3, t4, t5, t6 = par[11], par[12], par[13], par[14], par[15], par[16]
    vx, vy, vz, wx, wy, wz = x[0], x[1], x[2], x[3], x[4], x[5]
    ph, th, ps = x[6], x[7], x[8]
    m1, m2, m3, a1, a2, a3 = x[12], x[13], x[14], x[15], x[16], x[17]
    # rho: the thrust vector of the actuator states
    q1, q2, q3 = m1 * m1, m2 * m2, m3 * m3
    h1, h2, h3 = q1 * math.sin(a1), q2 * math.sin(a2), q3 * math.sin(a3)
    c1, c2, c3 = q1 * math.cos(a1), q2 * math.cos(a2), q3 * math.cos(a3)
    filtered = x.shape[0] > N_BODY
    if filtered:  # Delta^2 on each component: rho_trim + Delta^2 (rho - rho_trim)
        fa1, fa2, f1, f2, fd = par[17], par[18], par[19], par[20], par[21]
        e1, e2, e3, e4, e5, e6 = h1 - t1, h2 - t2, h3 - t3, c1 - t4, c2 - t5, c3 - t6
        h1 = t1 + f1 * x[18] + f2 * x[19] + fd * e1
        h2 = t2 + f1 * x[20] + f2 * x[21] + fd * e2
        h3 = t3 + f1 * x[22] + f2 * x[23] + fd * e3
        c1 = t4 + f1 * x[24] + f2 * x[25] + fd * e4
        c2 = t5 + f1 * x[26] + f2 * x[27] + fd * e5
        c3 = t6 + f1 * x[28] + f2 * x[29] + fd * e6
        out[18] = e1 - fa1 * x[18] - fa2 * x[19]
        out[19] = x[18]
        out[20] = e2 - fa1 * x[20] - fa2 * x[21]
        out[21] = x[20]
        out[22] = e3 - fa1 * x[22] - fa2 * x[23]
        out[23] = x[22]
        out[24] = e4 - fa1 * x[24] - fa2 * x[25]
        out[25] = x[24]
        out[26] = e5 - fa1 * x[26] - fa2 * x[27]
        out[27] = x[26]
        out[28] = e6 - fa1 * x[28] - fa2 * x[29]
        out[29] = x[28]
    if gained:  # the disturbance: the deviation from trim scaled
        h1 = t1 + gain[0] * (h1 - t1)
        h2 = t2 + gain[1] * (h2 - t2)
        h3 = t3 + gain[2] * (h3 - t3)
        c1 = t4 + gain[3] * (c1 - t4)
        c2 = t5 + gain[4] * (c2 - t5)
        c3 = t6 + gain[5] * (c3 - t6)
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
    out[0] = g * sth - (wy * vz - wz * vy) + kf_m * fx
    out[1] = -g * sph * cth - (wz * vx - wx * vz) + kf_m * fy
    out[2] = -g * cph * cth - (wx * vy - wy * vx) + kf_m * fz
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
    out[9] = (
        cps * cth * vx + (cps * sth * sph - sps * cph) * vy + (cps * sth * cph + sps * sph) * vz
    )
    out[10] = (
        sps * cth * vx + (sps * sth * sph + cps * cph) * vy + (sps * sth * cph - cps * sph) * vz
    )
    out[11] = -sth * vx + cth * sph * vy + cth * cph * vz
    # actuators: first order towards the setpoints
    out[12] = c_m * m1 + k_m * u[0]
    out[13] = c_m * m2 + k_m * u[1]
    out[14] = c_m * m3 + k_m * u[2]
    out[15] = c_s * a1 + k_s * u[3]
    out[16] = c_s * a2 + k_s * u[4]
    out[17] = c_s * a3 + k_s * u[5]


@numba.njit(cache=True)
def rk4_into(
    x: np.ndarray,
    u: np.ndarray,
    h: float,
    par: np.ndarray,
    gain: np.ndarray,
    gained: bool,
    work: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """``out`` = one RK4 step of ``h`` s from ``x`` holding ``u``, the same arithmetic as
    :func:`sitl_plant.dynamics.integrate.rk4_step`; ``work`` is scratch of shape (5, len(x))."""
    n = x.shape[0]
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    h2 = 0.5 * h
    rhs_into(x, u, par, gain, gained, k1)
    for i in range(n):
        xt[i] = x[i] + h2 * k1[i]
    rhs_into(xt, u, par, gain, gained, k2)
    for i in range(n):
        xt[i] = x[i] + h2 * k2[i]
    rhs_into(xt, u, par, gain, gained, k3)
    for i in range(n):
        xt[i] = x[i] + h * k3[i]
    rhs_into(xt, u, par, gain, gained, k4)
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
    gain: np.ndarray,
    gained: bool,
    u_min: np.ndarray,
    u_max: np.ndarray,
    u_applied: np.ndarray,
    work: np.ndarray,
    x_new: np.ndarray,
) -> tuple[int, int, bool]:  # pragma: no cover - compiled
    """Up to ``n`` RK4 steps of ``h`` s holding command ``u_cmd`` (physical units), in place.

    Per step, as :meth:`sitl_plant.plant.Plant.step`: the command clamped to
    ``[u_min, u_max]`` (into ``u_applied``; NaN passes through), one RK4 step,
    then the checks: a non-finite state or ``|cos(theta)| < COS_THETA_MIN`` is
    ``DIVERGED``, ``z < 0`` (earth NWU) is ``GROUND``. On either the loop stops
    with ``x`` the state before that step and ``x_new`` the rejected one (the
    caller freezes the vehicle). Returns ``(steps accepted, outcome, saturated)``.
    """
    m = x.shape[0]
    saturated = False
    for i in range(u_cmd.shape[0]):
        v, lo, hi = u_cmd[i], u_min[i], u_max[i]
        a = lo if v < lo else hi if v > hi else v
        saturated = saturated or v < lo or v > hi
        u_applied[i] = a
    for k in range(n):
        rk4_into(x, u_applied, h, par, gain, gained, work, x_new)
        s = 0.0  # a NaN or an infinity makes the sum non-finite (as vehicles.is_finite)
        for i in range(N_BODY):
            s += x_new[i]
        finite = math.isfinite(s)
        if m > N_BODY:
            s = 0.0
            for i in range(N_BODY, m):
                s += x_new[i]
            finite = finite and math.isfinite(s)
        if not finite or abs(math.cos(x_new[7])) < COS_THETA_MIN:
            return k, DIVERGED, saturated
        if x_new[11] < 0.0:
            return k, GROUND, saturated
        for i in range(m):  # a loop, not x[:] = x_new (whose shape check costs seconds to compile)
            x[i] = x_new[i]
    return n, OK, saturated


class TrirotorKernel:
    """The compiled tri-rotor of one plant (:class:`sitl_plant.dynamics.compiled.PlantKernel`):
    parameters, the disturbance gain on rho, states and scratch arrays."""

    def __init__(
        self,
        constants: Sequence[float],
        rho_trim: Sequence[float],
        filter2: Sequence[float] | None,
        disturbed: bool,
        u_min: Sequence[float],
        u_max: Sequence[float],
    ) -> None:
        self.par = pack_params(constants, rho_trim, filter2)
        self.n_states = N_BODY if filter2 is None else N_FILTERED
        #: the disturbance's factors on rho's deviation from trim (1 + d), read when disturbed
        self.gain = np.ones(6)
        self.disturbed = disturbed
        self.u_min = np.array(u_min, dtype=np.float64)
        self.u_max = np.array(u_max, dtype=np.float64)
        self.u_cmd = np.zeros(6)
        self.u_applied = np.zeros(6)
        self.x = np.zeros(self.n_states)
        self.x_new = np.zeros(self.n_states)
        self._work = np.zeros((5, self.n_states))

    def load(self, x: Sequence[float], x_filter: Sequence[float]) -> None:
        """Take the 18 model states and the ``Delta^2`` states (12, or none)."""
        self.x[:N_BODY] = x
        self.x[N_BODY:] = x_filter

    def set_disturbance(self, offsets: Sequence[float]) -> None:
        """The relative disturbance ``d`` on each component of rho: gain ``1 + d``."""
        self.gain[:] = [1.0 + d for d in offsets]

    def advance(self, n: int, h: float, frozen: bool) -> tuple[int, int, bool, bool]:
        """:func:`advance` on the loaded state with the command ``u_cmd``; frozen: clamp only."""
        accepted, outcome, sat = advance(
            self.x,
            self.u_cmd,
            0 if frozen else n,
            h,
            self.par,
            self.gain,
            self.disturbed,
            self.u_min,
            self.u_max,
            self.u_applied,
            self._work,
            self.x_new,
        )
        return accepted, outcome, sat, sat

    def store(self) -> tuple[list[float], list[float]]:
        """The 18 model states and the ``Delta^2`` states after the accepted steps."""
        xs = self.x.tolist()
        return xs[:N_BODY], xs[N_BODY:]

    def rejected(self) -> list[float]:
        """The 18 model states of the rejected step."""
        return self.x_new[:N_BODY].tolist()  # type: ignore[no-any-return]

    def warm_up(self) -> None:
        """Compile :func:`advance` for these argument types (or load it from the disk cache)."""
        self.advance(0, 1e-3, True)
