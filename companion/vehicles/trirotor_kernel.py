"""The tri-rotor feedback-linearisation law, written once in the numba subset of Python.

What flies and what a reader reads: the functions marked
:func:`~companion.vehicles.compiled.kernel` are plain Python here (importing
this module does not import numba; the design path calls them so), and the
control loop runs them compiled, from the same code, through
:func:`companion.vehicles.compiled.compiled` (``compiled(trirotor_kernel)``).
The chain rule of docs/method.md section 5 (frames and state layout as in
:mod:`companion.vehicles.trirotor`), on float64 numpy arrays, with the law's
guards, the conditioning check and the 6x6 solve (Gaussian elimination with
partial pivoting) in the same call: one call per control step. The
check is exact: ``sigma_max / sigma_min <= max_cond``, decided by the cheap
upper bound ``||beta||_F ||beta^-1||_F`` (from the LU factors) when that is
already within the limit, and otherwise by the singular values (one-sided
Jacobi rotations).

Model constants are packed in one vector (:func:`model_constants`)::

    k[0:3]    inertia diagonal (ix, iy, iz), kg m^2
    k[3:21]   G_t (3x6, row-major), N m per (rad/s)^2
    k[21:39]  G_f (3x6, row-major), m/s^2 per (rad/s)^2
    k[39:44]  c_m, c_s (1/s), k_m, k_s (1/s), g (m/s^2)
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from companion.vehicles.compiled import kernel


class ModelParams(Protocol):
    """The parameters :func:`model_constants` packs
    (:class:`companion.vehicles.trirotor.TriRotorParams` has them)."""

    @property
    def inertia(self) -> tuple[float, float, float]:
        """Principal moments (Ixx, Iyy, Izz), body FLU, kg m^2."""
        ...

    @property
    def G_t(self) -> np.ndarray:
        """Torque map (3x6), N m per (rad/s)^2."""
        ...

    @property
    def G_f(self) -> np.ndarray:
        """Specific-force map (3x6), m/s^2 per (rad/s)^2."""
        ...

    @property
    def c_m(self) -> float: ...

    @property
    def c_s(self) -> float: ...

    @property
    def k_m(self) -> float: ...

    @property
    def k_s(self) -> float: ...

    @property
    def g(self) -> float: ...


#: Offsets in the constants vector.
K_INERTIA, K_GT, K_GF, K_CM, K_CS, K_KM, K_KS, K_G = 0, 3, 21, 39, 40, 41, 42, 43
N_CONSTANTS = 44

#: Status codes of :func:`feedback_linearise` (0 = the setpoints are valid).
OK, NON_FINITE, TILT, ILL_CONDITIONED, BAD_SETPOINTS = 0, 1, 2, 3, 4

#: Sweeps of the Jacobi SVD: a 6x6 converges to machine precision in about 6.
_MAX_SWEEPS = 30


def model_constants(p: ModelParams) -> np.ndarray:
    """The constants vector of ``p`` (layout in the module docstring)."""
    k = np.empty(N_CONSTANTS)
    k[K_INERTIA : K_INERTIA + 3] = p.inertia
    k[K_GT : K_GT + 18] = p.G_t.ravel()
    k[K_GF : K_GF + 18] = p.G_f.ravel()
    k[K_CM], k[K_CS], k[K_KM], k[K_KS], k[K_G] = p.c_m, p.c_s, p.k_m, p.k_s, p.g
    return k


@kernel
def _rotation(sf, cf, st, ct, sp, cp):
    """The rows of ``R = Rz(psi) Ry(theta) Rx(phi)`` (body FLU -> earth NWU) from the sines
    and cosines of phi, theta, psi: three 3-tuples."""
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


@kernel
def _g_times(k, off, v):
    """``G @ v`` (a 3-tuple) for the 3x6 ``G`` stored row-major at ``k[off:off + 18]``."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for j in range(6):
        s0 += k[off + j] * v[j]
        s1 += k[off + 6 + j] * v[j]
        s2 += k[off + 12 + j] * v[j]
    return s0, s1, s2


@kernel
def derivative_terms(x, k, motor_floor, beta, drift):
    """``beta`` (6x6) and ``drift`` (6), written in place, with ``y''' = beta u_a + drift``.

    ``x`` is the 18-state, ``k`` the constants vector. Motor speeds below
    ``motor_floor`` (rad/s) are raised to it in ``J(x_a)`` (not in ``rho``).
    Returns True if a speed was floored.

    Notation: ``Psi`` (body rates -> ZYX Euler-angle rates) and its partial
    derivatives act on a body-rate vector ``a`` only through
    ``P = sin(phi) a_y + cos(phi) a_z`` and ``Q = cos(phi) a_y - sin(phi) a_z``;
    the position part uses
    ``R_dd v + 2 R_d v' + R v'' = R (w x (w x v) + w' x v + 2 w x v' + v'')``
    with ``R_d = R S(w)``, ``R_dd = R (S(w)^2 + S(w'))`` and
    ``R = Rz(psi) Ry(theta) Rx(phi)`` (body FLU -> earth NWU).
    """
    vx, vy, vz = x[0], x[1], x[2]
    wx, wy, wz = x[3], x[4], x[5]
    phi, theta, psi = x[6], x[7], x[8]
    ix, iy, iz = k[K_INERTIA], k[K_INERTIA + 1], k[K_INERTIA + 2]
    c_m, c_s, k_m, k_s, g = k[K_CM], k[K_CS], k[K_KM], k[K_KS], k[K_G]

    # Thrust vector rho, rho' at u_a = 0 and d rho'/d u_a = J B_a (J with floored speeds):
    # rho = (w^2 sin a, w^2 cos a); per motor i the columns i (speed) and 3 + i (servo).
    r = np.empty(6)
    rho_d0 = np.empty(6)
    jb_hw, jb_ha, jb_cw, jb_ca = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    floored = False
    for i in range(3):
        m, a = x[12 + i], x[15 + i]
        if m < motor_floor:
            floored = True
        s, c = math.sin(a), math.cos(a)
        q = m * m
        r[i] = q * s
        r[3 + i] = q * c
        mj = m if m >= motor_floor else motor_floor
        jhw, jha, jcw, jca = 2.0 * mj * s, mj * mj * c, 2.0 * mj * c, -mj * mj * s
        dm, da = c_m * m, c_s * a
        rho_d0[i] = jhw * dm + jha * da
        rho_d0[3 + i] = jcw * dm + jca * da
        jb_hw[i] = jhw * k_m
        jb_ha[i] = jha * k_s
        jb_cw[i] = jcw * k_m
        jb_ca[i] = jca * k_s

    # G @ J B_a (3x6) for G = G_t and G_f: J B_a is block diagonal per motor.
    gt_jb = np.empty((3, 6))
    gf_jb = np.empty((3, 6))
    for row in range(3):
        for i in range(3):
            t1, t4 = k[K_GT + 6 * row + i], k[K_GT + 6 * row + 3 + i]
            gt_jb[row, i] = t1 * jb_hw[i] + t4 * jb_cw[i]
            gt_jb[row, 3 + i] = t1 * jb_ha[i] + t4 * jb_ca[i]
            f1, f4 = k[K_GF + 6 * row + i], k[K_GF + 6 * row + 3 + i]
            gf_jb[row, i] = f1 * jb_hw[i] + f4 * jb_cw[i]
            gf_jb[row, 3 + i] = f1 * jb_ha[i] + f4 * jb_ca[i]

    # Rigid body: w', v'.
    Iwx, Iwy, Iwz = ix * wx, iy * wy, iz * wz
    t = _g_times(k, K_GT, r)
    cx, cy, cz = wy * Iwz - wz * Iwy, wz * Iwx - wx * Iwz, wx * Iwy - wy * Iwx
    wdx, wdy, wdz = (t[0] - cx) / ix, (t[1] - cy) / iy, (t[2] - cz) / iz
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    f = _g_times(k, K_GF, r)
    wvx, wvy, wvz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    vdx = g * st - wvx + f[0]
    vdy = -g * sf * ct - wvy + f[1]
    vdz = -g * cf * ct - wvz + f[2]

    # Euler angles: Psi and its partials act on a vector a through
    # P = sin(phi) a_y + cos(phi) a_z and Q = cos(phi) a_y - sin(phi) a_z.
    tt = st / ct
    sec2 = 1.0 / (ct * ct)
    k2 = 2.0 * sec2 * tt
    k3 = (1.0 + st * st) / (ct * ct * ct)
    Pw, Qw = sf * wy + cf * wz, cf * wy - sf * wz
    fd, td = wx + tt * Pw, Qw
    # (d_f fd + d_t td) w
    pd1_0, pd1_1 = fd * tt * Qw + td * sec2 * Pw, -fd * Pw
    # Psi w'
    Pd, Qd = sf * wdy + cf * wdz, cf * wdy - sf * wdz
    fdd, tdd = pd1_0 + (wdx + tt * Pd), pd1_1 + Qd
    # Psi_dd w = fd^2 d_ff w + 2 fd td d_ft w + td^2 d_tt w + fdd d_f w + tdd d_t w
    pdd0 = (
        -fd * fd * tt * Pw
        + 2.0 * fd * td * sec2 * Qw
        + td * td * k2 * Pw
        + fdd * tt * Qw
        + tdd * sec2 * Pw
    )
    pdd1 = -fd * fd * Qw - fdd * Pw
    pdd2 = (
        -fd * fd * Pw / ct
        + 2.0 * fd * td * tt / ct * Qw
        + td * td * k3 * Pw
        + fdd * Qw / ct
        + tdd * tt / ct * Pw
    )
    # (d_f fd + d_t td) w'
    pw0 = fd * tt * Qd + td * sec2 * Pd
    pw1 = -fd * Pd
    pw2 = fd * Qd / ct + td * tt / ct * Pd
    # w'' at u_a = 0: I^-1 (-(w' x I w + w x I w') + G_t rho'_0)
    ax_, ay_, az_ = wdy * Iwz - wdz * Iwy, wdz * Iwx - wdx * Iwz, wdx * Iwy - wdy * Iwx
    Jx, Jy, Jz = ix * wdx, iy * wdy, iz * wdz
    bx_, by_, bz_ = wy * Jz - wz * Jy, wz * Jx - wx * Jz, wx * Jy - wy * Jx
    gr = _g_times(k, K_GT, rho_d0)
    wddx, wddy, wddz = (gr[0] - ax_ - bx_) / ix, (gr[1] - ay_ - by_) / iy, (gr[2] - az_ - bz_) / iz
    P3, Q3 = sf * wddy + cf * wddz, cf * wddy - sf * wddz
    drift[0] = pdd0 + 2.0 * pw0 + (wddx + tt * P3)
    drift[1] = pdd1 + 2.0 * pw1 + Q3
    drift[2] = pdd2 + 2.0 * pw2 + P3 / ct
    # beta's angle rows: Psi I^-1 (G_t J B_a), column by column
    inv_x, inv_y, inv_z = 1.0 / ix, 1.0 / iy, 1.0 / iz
    for j in range(6):
        ay, az = inv_y * gt_jb[1, j], inv_z * gt_jb[2, j]
        P, Q = sf * ay + cf * az, cf * ay - sf * az
        beta[0, j] = inv_x * gt_jb[0, j] + tt * P
        beta[1, j] = Q
        beta[2, j] = P / ct

    # Position: lambda''' = R (w x (w x v) + w x v' + g H_g' + G_f rho'_0) at u_a = 0.
    hgx = g * ct * td
    hgy = g * (-cf * ct * fd + sf * st * td)
    hgz = g * (sf * ct * fd + cf * st * td)
    wwvx, wwvy, wwvz = wy * wvz - wz * wvy, wz * wvx - wx * wvz, wx * wvy - wy * wvx
    wvdx, wvdy, wvdz = wy * vdz - wz * vdy, wz * vdx - wx * vdz, wx * vdy - wy * vdx
    e = _g_times(k, K_GF, rho_d0)
    b0 = wwvx + wvdx + hgx + e[0]
    b1 = wwvy + wvdy + hgy + e[1]
    b2 = wwvz + wvdz + hgz + e[2]
    rows = _rotation(sf, cf, st, ct, math.sin(psi), math.cos(psi))
    for i in range(3):
        ra, rb, rc = rows[i]
        drift[3 + i] = ra * b0 + rb * b1 + rc * b2
        for j in range(6):
            beta[3 + i, j] = ra * gf_jb[0, j] + rb * gf_jb[1, j] + rc * gf_jb[2, j]
    return floored


@kernel
def singular_values(a, sv):
    """Singular values of the square ``a`` into ``sv``, largest first (``a`` is not changed).

    One-sided Jacobi (Hestenes): plane rotations orthogonalise the columns of a
    copy of ``a``; the column norms are then the singular values, each to high
    relative accuracy (Demmel and Veselic 1992), the smallest included.
    """
    n = a.shape[0]
    u = a.copy()
    eps = 2.220446049250313e-16
    for _sweep in range(_MAX_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for i in range(n):
                    alpha += u[i, p] * u[i, p]
                    beta += u[i, q] * u[i, q]
                    gamma += u[i, p] * u[i, q]
                if gamma == 0.0 or abs(gamma) <= eps * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(n):
                    up, uq = u[i, p], u[i, q]
                    u[i, p] = c * up - s * uq
                    u[i, q] = s * up + c * uq
        if not rotated:
            break
    for j in range(n):
        s2 = 0.0
        for i in range(n):
            s2 += u[i, j] * u[i, j]
        sv[j] = math.sqrt(s2)
    for j in range(1, n):  # insertion sort, descending
        v = sv[j]
        i = j - 1
        while i >= 0 and sv[i] < v:
            sv[i + 1] = sv[i]
            i -= 1
        sv[i + 1] = v


@kernel
def lu_factor(a, lu, piv):
    """LU factors of the square ``a`` with partial pivoting, into ``lu`` and ``piv``.

    ``lu`` holds ``L`` (unit diagonal, below) and ``U``; row ``i`` was swapped with
    row ``piv[i]`` at step ``i`` (LAPACK's dgetf2). Returns False if a pivot is
    exactly zero (``a`` singular); ``a`` is not changed.
    """
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            lu[i, j] = a[i, j]
    for col in range(n):
        p = col
        big = abs(lu[col, col])
        for i in range(col + 1, n):
            if abs(lu[i, col]) > big:
                big, p = abs(lu[i, col]), i
        piv[col] = p
        if big == 0.0:
            return False
        if p != col:
            for j in range(n):
                lu[col, j], lu[p, j] = lu[p, j], lu[col, j]
        for i in range(col + 1, n):
            f = lu[i, col] / lu[col, col]
            lu[i, col] = f
            if f != 0.0:
                for j in range(col + 1, n):
                    lu[i, j] -= f * lu[col, j]
    return True


@kernel
def lu_solve(lu, piv, b, out):
    """``out = a^-1 b`` from :func:`lu_factor`'s factors of ``a`` (``b`` is not changed)."""
    n = lu.shape[0]
    for i in range(n):
        out[i] = b[i]
    for i in range(n):
        p = piv[i]
        if p != i:
            out[i], out[p] = out[p], out[i]
    for i in range(n):
        s = out[i]
        for j in range(i):
            s -= lu[i, j] * out[j]
        out[i] = s
    for i in range(n - 1, -1, -1):
        s = out[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * out[j]
        out[i] = s / lu[i, i]


@kernel
def solve(a, b, out):
    """``out = a^-1 b`` for a square ``a`` (Gaussian elimination, partial pivoting).

    Returns False if a pivot is exactly zero (``a`` singular); ``a`` and ``b``
    are not changed.
    """
    n = a.shape[0]
    lu = np.empty((n, n))
    piv = np.empty(n, dtype=np.int64)
    if not lu_factor(a, lu, piv):
        return False
    lu_solve(lu, piv, b, out)
    return True


@kernel
def condition_bound(a, lu, piv):
    """``||a||_F ||a^-1||_F`` from :func:`lu_factor`'s factors of ``a``.

    An upper bound of the 2-norm condition number ``sigma_max / sigma_min``, at
    most ``n`` times it (both Frobenius norms are within ``sqrt(n)`` of the 2-norms).
    """
    n = a.shape[0]
    fa = 0.0
    for i in range(n):
        for j in range(n):
            fa += a[i, j] * a[i, j]
    e = np.zeros(n)
    col = np.empty(n)
    fi = 0.0
    for j in range(n):
        e[j] = 1.0
        lu_solve(lu, piv, e, col)
        e[j] = 0.0
        for i in range(n):
            fi += col[i] * col[i]
    return math.sqrt(fa) * math.sqrt(fi)


@kernel
def feedback_linearise(x, nu, k, motor_floor, max_tilt, max_cond, beta, drift, sv, u_a):
    """The law at state ``x`` for virtual input ``nu``: ``u_a`` with ``beta u_a + drift = nu``.

    Writes ``beta``, ``drift`` and ``u_a`` in place (only as far as the law got),
    and the singular values ``sv`` of ``beta`` when its condition number had to be
    computed (always when the law refuses ``beta`` as ill-conditioned). Returns ``(status, floored)``;
    ``status`` is :data:`OK` or the guard that refused: :data:`NON_FINITE` (state or
    ``nu``), :data:`TILT` (|roll| or |pitch| above ``max_tilt`` rad),
    :data:`ILL_CONDITIONED` (``sigma_max / sigma_min > max_cond``), or
    :data:`BAD_SETPOINTS` (a non-finite or singular solve).
    """
    for i in range(18):
        if not math.isfinite(x[i]):
            return NON_FINITE, False
    for i in range(6):
        if not math.isfinite(nu[i]):
            return NON_FINITE, False
    if abs(x[6]) > max_tilt or abs(x[7]) > max_tilt:
        return TILT, False
    floored = derivative_terms(x, k, motor_floor, beta, drift)
    # conditioning: the cheap bound ||beta||_F ||beta^-1||_F >= sigma_max / sigma_min
    # accepts the usual well-conditioned beta; otherwise the singular values decide
    lu = np.empty((6, 6))
    piv = np.empty(6, dtype=np.int64)
    factored = lu_factor(beta, lu, piv)
    if not (factored and condition_bound(beta, lu, piv) <= max_cond):
        singular_values(beta, sv)
        if not (sv[5] > 0.0 and sv[0] / sv[5] <= max_cond):
            return ILL_CONDITIONED, floored
        if not factored:
            return BAD_SETPOINTS, floored
    rhs = np.empty(6)
    for i in range(6):
        rhs[i] = nu[i] - drift[i]
    lu_solve(lu, piv, rhs, u_a)
    for i in range(6):
        if not math.isfinite(u_a[i]):
            return BAD_SETPOINTS, floored
    return OK, floored


@kernel
def state_vector(attitude, rates, position, velocity_earth, xa, yaw, x):
    """The 18-state ``x`` (written in place) of the nominal model from a state frame.

    Body velocity ``R(eta)^T v`` (FLU) from the earth-frame (NWU) velocity; the
    attitude's yaw is replaced by ``yaw`` (rad, the caller's unwrapped value) in
    the state and in ``R``. ``xa``: the actuator states (measured or estimated).
    """
    phi, theta = attitude[0], attitude[1]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _rotation(
        sf, cf, st, ct, math.sin(yaw), math.cos(yaw)
    )
    vx, vy, vz = velocity_earth[0], velocity_earth[1], velocity_earth[2]
    # the columns of R = the rows of R^T
    x[0] = r00 * vx + r10 * vy + r20 * vz
    x[1] = r01 * vx + r11 * vy + r21 * vz
    x[2] = r02 * vx + r12 * vy + r22 * vz
    for i in range(3):
        x[3 + i] = rates[i]
        x[9 + i] = position[i]
    x[6], x[7], x[8] = phi, theta, yaw
    for i in range(6):
        x[12 + i] = xa[i]


@kernel
def actuate(
    x, nu, k, motor_floor, max_tilt, max_cond, lower, upper, act_e, act_gain, ws, out, saturated
):
    """The law's step after the controller: setpoints, clamping, what the clamp achieves.

    :func:`feedback_linearise` at ``(x, nu)``, then the setpoints clamped to
    ``[lower, upper]``, the achieved virtual input ``beta cmd + drift`` (``nu``
    itself when nothing is clamped) and the actuator estimate advanced over one
    step with ``cmd`` held (``xa' = act_e xa + act_gain cmd``, per actuator).
    ``ws`` is a (9, 6) work array (rows 0-5 ``beta``, 6 ``drift``, 7 the singular
    values, 8 ``u_a``); the results go to ``out`` (3, 6): rows ``cmd``,
    ``nu_achieved``, ``xa_next``, and to the boolean ``saturated`` (6).

    Returns ``(status, floored)``; when ``status`` is not :data:`OK` the results
    are unset.
    """
    beta, drift, sv, u_a = ws[0:6], ws[6], ws[7], ws[8]
    cmd, nu_achieved, xa_next = out[0], out[1], out[2]
    status, floored = feedback_linearise(
        x, nu, k, motor_floor, max_tilt, max_cond, beta, drift, sv, u_a
    )
    if status != OK:
        return status, floored
    any_sat = False
    for i in range(6):
        c = min(max(u_a[i], lower[i]), upper[i])
        cmd[i] = c
        saturated[i] = c != u_a[i]
        any_sat = any_sat or saturated[i]
    for i in range(6):
        if any_sat:
            s = 0.0
            for j in range(6):
                s += beta[i, j] * cmd[j]
            nu_achieved[i] = s + drift[i]
        else:
            nu_achieved[i] = nu[i]
        xa_next[i] = act_e[i] * x[12 + i] + act_gain[i] * cmd[i]
    return status, floored
