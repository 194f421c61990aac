"""The companion's own nominal tri-rotor model and its feedback-linearisation law.

Parameters come from a vehicle file (:mod:`vehicle_defs`, the one source the
plant reads too; the companion never imports the plant). Frames: earth **NWU**
(z up), body **FLU**; Euler angles ZYX, ``R_b^e = Rz(psi) Ry(theta) Rx(phi)``.

State (18, SI units)::

    v   (3)  body velocity, m/s, body FLU
    w   (3)  body rates, rad/s, body FLU
    eta (3)  (phi, theta, psi), rad
    lam (3)  position, m, earth NWU
    xa  (6)  actuator states (w_m1..3 rad/s, alpha_1..3 rad)

Inputs ``u_a`` (6) are the actuator *setpoints* (motor speed rad/s, servo angle
rad) fed to the first-order actuator models ``xa' = A_a xa + B_a u_a``.

Outputs ``y = (phi, theta, psi, x, y, z)``: each has relative degree 3 and
:func:`feedback_linearise` returns the ``u_a`` for which ``y''' = nu``
(docs/method.md section 5, chain-rule form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import ModuleType

import numpy as np

from companion.vehicles.law_error import ControlLawError
from vehicle_defs import bundled
from vehicle_defs.params import TrirotorFields

SQ3_2 = math.sqrt(3.0) / 2.0
#: Body-force allocation (docs/method.md section 5).
H_F = np.array(
    [
        [0.0, -SQ3_2, SQ3_2, 0.0, 0.0, 0.0],
        [1.0, -0.5, -0.5, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
    ]
)
#: Body-torque allocation (docs/method.md section 5), multiplied by ``l kf``.
H_T = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, SQ3_2, -SQ3_2],
        [0.0, 0.0, 0.0, -1.0, 0.5, 0.5],
        [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
    ]
)


class FeedbackLinearisationError(ControlLawError):
    """The law cannot be applied at this state (Euler singularity, non-finite state)."""


@dataclass(frozen=True)
class TriRotorParams(TrirotorFields):
    """Tri-rotor parameters (fields: :class:`vehicle_defs.params.TrirotorFields`) with the
    model's matrices; from a vehicle file with :meth:`from_vehicle`."""

    @property
    def I(self) -> np.ndarray:  # noqa: E743 - the physics symbol
        """Inertia matrix, kg m^2."""
        return np.diag(self.inertia)

    @property
    def G_t(self) -> np.ndarray:
        """Torque map ``l kf H_t - kt H_f`` (3x6), N m per (rad/s)^2."""
        return self.arm * self.kf * H_T - self.kt * H_F

    @property
    def G_f(self) -> np.ndarray:
        """Specific-force map ``(kf / M) H_f`` (3x6), m/s^2 per (rad/s)^2."""
        return (self.kf / self.mass) * H_F

    @property
    def A_a(self) -> np.ndarray:
        """Actuator state matrix ``diag(c_m I3, c_s I3)``, 1/s."""
        return np.diag([self.c_m] * 3 + [self.c_s] * 3)

    @property
    def B_a(self) -> np.ndarray:
        """Actuator input matrix ``diag(k_m I3, k_s I3)``, 1/s."""
        return np.diag([self.k_m] * 3 + [self.k_s] * 3)

    @property
    def lower(self) -> np.ndarray:
        """Lower setpoint limits (rad/s x3, rad x3)."""
        return np.array([0.0] * 3 + [-self.servo_angle_max] * 3)

    @property
    def upper(self) -> np.ndarray:
        """Upper setpoint limits (rad/s x3, rad x3)."""
        return np.array([self.motor_speed_max] * 3 + [self.servo_angle_max] * 3)

    def hover_actuators(self) -> np.ndarray:
        """Hover trim ``(w1..3 rad/s, a1..3 rad)``: drag yaw torque cancelled, thrust = M g."""
        a = math.atan(self.kt / (self.arm * self.kf))
        w = math.sqrt(self.mass * self.g / (3.0 * self.kf * math.cos(a)))
        return np.array([w, w, w, a, a, a])


#: The paper's tri-rotor (the bundled ``trirotor`` vehicle file).
NOMINAL = TriRotorParams.from_vehicle(bundled("trirotor"))
ACTUATOR_NAMES = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
OUTPUT_NAMES = ["roll", "pitch", "yaw", "x", "y", "z"]


def rotation(eta: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """Body-to-earth rotation ``Rz(psi) Ry(theta) Rx(phi)`` (FLU -> NWU)."""
    phi, theta, psi = eta
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def _rotation_rows(
    sf: float, cf: float, st: float, ct: float, sp: float, cp: float
) -> tuple[tuple[float, float, float], ...]:
    """:func:`rotation` as row tuples of floats, from the angles' sines and cosines."""
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def earth_to_body(eta: np.ndarray, v: np.ndarray) -> list[float]:
    """``R(eta)^T v``: an earth-frame (NWU) vector in body FLU, on floats.

    The readable form of the body velocity the law's compiled
    :func:`companion.vehicles.trirotor_kernel.state_vector` computes.
    """
    phi, theta, psi = eta.tolist()
    r0, r1, r2 = _rotation_rows(
        math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta), math.sin(psi), math.cos(psi)
    )
    vx, vy, vz = v.tolist()
    return [r0[i] * vx + r1[i] * vy + r2[i] * vz for i in range(3)]


def euler_rate_matrix(eta: np.ndarray) -> np.ndarray:
    """``Psi(eta)``: body rates (FLU) -> ZYX Euler-angle rates. Singular at cos(theta) = 0."""
    phi, theta = eta[0], eta[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def gravity_body(eta: np.ndarray, g: float) -> np.ndarray:
    """Gravity in body FLU, m/s^2: ``g (sin theta, -sin phi cos theta, -cos phi cos theta)``."""
    phi, theta = eta[0], eta[1]
    return g * np.array(
        [math.sin(theta), -math.sin(phi) * math.cos(theta), -math.cos(phi) * math.cos(theta)]
    )


def rho(xa: np.ndarray) -> np.ndarray:
    """``rho = (w_i^2 sin a_i, w_i^2 cos a_i)``, (rad/s)^2."""
    w2 = xa[:3] ** 2
    return np.concatenate([w2 * np.sin(xa[3:]), w2 * np.cos(xa[3:])])


def dynamics(x: np.ndarray, u_a: np.ndarray, p: TriRotorParams = NOMINAL) -> np.ndarray:
    """``x' = f(x, u_a)`` of the nominal 18-state model (no actuator saturation)."""
    v, w, eta, xa = x[0:3], x[3:6], x[6:9], x[12:18]
    r = rho(xa)
    I = p.I
    vd = gravity_body(eta, p.g) - np.cross(w, v) + p.G_f @ r
    wd = np.linalg.solve(I, -np.cross(w, I @ w) + p.G_t @ r)
    etad = euler_rate_matrix(eta) @ w
    lamd = rotation(eta) @ v
    xad = p.A_a @ xa + p.B_a @ u_a
    return np.concatenate([vd, wd, etad, lamd, xad])


def outputs(x: np.ndarray) -> np.ndarray:
    """``y = (phi, theta, psi, x, y, z)`` (rad, m; paper frame): entries 6..11 of ``x``, copied."""
    return np.array(x[6:12], dtype=float)


@dataclass(frozen=True)
class FLConfig:
    """Guards of the feedback-linearisation law.

    Attributes:
        motor_floor: motor speed (rad/s) below which the measured speed is
            replaced by this floor when forming ``J(x_a)``: ``J`` is singular at
            zero speed (its 2x2 block per motor has determinant ``-2 w^3``). Below
            the floor the law is approximate, never singular.
        max_tilt: largest |roll| or |pitch| (rad) at which the law is applied;
            beyond it (towards the Euler singularity at |pitch| = pi/2) the law
            refuses with :class:`FeedbackLinearisationError` and the loop's
            failsafe takes over.
        max_cond: largest condition number of ``beta`` accepted.
    """

    motor_floor: float = 100.0
    max_tilt: float = 1.2
    max_cond: float = 1e8


@dataclass
class FLResult:
    """One evaluation of the law: ``y''' = beta u_a + drift``."""

    u_a: np.ndarray
    beta: np.ndarray
    drift: np.ndarray
    floored: bool


@lru_cache(maxsize=8)
def _float_constants(p: TriRotorParams):
    """Parameters of ``p`` as plain floats and row tuples (computed once per parameter set)."""
    return (
        tuple(float(i) for i in p.inertia),
        tuple(tuple(r) for r in p.G_t.tolist()),
        tuple(tuple(r) for r in p.G_f.tolist()),
        float(p.c_m),
        float(p.c_s),
        float(p.k_m),
        float(p.k_s),
        float(p.g),
    )


def _cross(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float]:
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _rows_times(rows, vec) -> tuple[float, float, float]:
    """``G @ vec`` for a 3x6 ``G`` given as row tuples."""
    v0, v1, v2, v3, v4, v5 = vec
    (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5), (c0, c1, c2, c3, c4, c5) = rows
    return (
        a0 * v0 + a1 * v1 + a2 * v2 + a3 * v3 + a4 * v4 + a5 * v5,
        b0 * v0 + b1 * v1 + b2 * v2 + b3 * v3 + b4 * v4 + b5 * v5,
        c0 * v0 + c1 * v1 + c2 * v2 + c3 * v3 + c4 * v4 + c5 * v5,
    )


def output_derivative_terms(x: np.ndarray, p: TriRotorParams = NOMINAL, motor_floor: float = 0.0):
    """``beta`` (6x6) and ``drift`` (6) with ``y''' = beta u_a + drift`` at state ``x``.

    Motor speeds below ``motor_floor`` are raised to it in ``J(x_a)`` (not in
    ``rho``). Returns ``(beta, drift, floored)``.

    The chain rule of docs/method.md section 5 written on plain floats: the
    readable reference of the compiled kernel :func:`feedback_linearise` runs
    (:mod:`companion.vehicles.trirotor_kernel`, the same algebra). Notation: ``Psi`` and its partial derivatives act on a body-rate
    vector ``a`` only through ``P = sin(phi) a_y + cos(phi) a_z`` and
    ``Q = cos(phi) a_y - sin(phi) a_z``; the position part uses
    ``R_dd v + 2 R_d v' + R v'' = R (w x (w x v) + w' x v + 2 w x v' + v'')``
    with ``R_d = R S(w)``, ``R_dd = R (S(w)^2 + S(w'))``.
    """
    return _derivative_terms(np.asarray(x, dtype=float).tolist(), p, motor_floor)


def _derivative_terms(xl: list[float], p: TriRotorParams, motor_floor: float):
    """:func:`output_derivative_terms` of the state as a list of 18 floats."""
    (vx, vy, vz, wx, wy, wz, phi, theta, psi, _px, _py, _pz, m1, m2, m3, a1, a2, a3) = xl
    (ix, iy, iz), Gt, Gf, c_m, c_s, k_m, k_s, g = _float_constants(p)
    sin, cos = math.sin, math.cos

    # Thrust vector rho, its Jacobian J (floored speeds), rho' at u_a = 0 and d rho'/d u_a = J B_a.
    speeds, tilts = (m1, m2, m3), (a1, a2, a3)
    floored = min(speeds) < motor_floor
    rh, rc, dh0, dc0 = [], [], [], []
    jb_hw, jb_ha, jb_cw, jb_ca = [], [], [], []
    for m, a in zip(speeds, tilts):
        s, c = sin(a), cos(a)
        q = m * m
        rh.append(q * s)
        rc.append(q * c)
        mj = m if m >= motor_floor else motor_floor
        jhw, jha, jcw, jca = 2.0 * mj * s, mj * mj * c, 2.0 * mj * c, -mj * mj * s
        dm, da = c_m * m, c_s * a
        dh0.append(jhw * dm + jha * da)
        dc0.append(jcw * dm + jca * da)
        jb_hw.append(jhw * k_m)
        jb_ha.append(jha * k_s)
        jb_cw.append(jcw * k_m)
        jb_ca.append(jca * k_s)
    r = rh + rc
    rho_d0 = dh0 + dc0

    (hw1, hw2, hw3), (ha1, ha2, ha3) = jb_hw, jb_ha
    (cw1, cw2, cw3), (ca1, ca2, ca3) = jb_cw, jb_ca

    def times_jb(rows):
        """``G @ J B_a`` (3x6) for ``G`` as row tuples; columns in the order of ``u_a``
        (``J B_a`` is block diagonal per motor: two products per entry, written out)."""
        return [
            [
                g1 * hw1 + g4 * cw1,
                g2 * hw2 + g5 * cw2,
                g3 * hw3 + g6 * cw3,
                g1 * ha1 + g4 * ca1,
                g2 * ha2 + g5 * ca2,
                g3 * ha3 + g6 * ca3,
            ]
            for g1, g2, g3, g4, g5, g6 in rows
        ]

    # Rigid body: w', v'.
    Iwx, Iwy, Iwz = ix * wx, iy * wy, iz * wz
    tx, ty, tz = _rows_times(Gt, r)
    cx, cy, cz = _cross(wx, wy, wz, Iwx, Iwy, Iwz)
    wdx, wdy, wdz = (tx - cx) / ix, (ty - cy) / iy, (tz - cz) / iz
    sf, cf = sin(phi), cos(phi)
    st, ct = sin(theta), cos(theta)
    fx, fy, fz = _rows_times(Gf, r)
    cx, cy, cz = _cross(wx, wy, wz, vx, vy, vz)
    vdx, vdy, vdz = g * st - cx + fx, -g * sf * ct - cy + fy, -g * cf * ct - cz + fz

    # Euler angles: Psi and its partials applied to a vector a via P, Q (see docstring).
    tt = st / ct
    sec2 = 1.0 / (ct * ct)
    k2 = 2.0 * sec2 * tt
    k3 = (1.0 + st * st) / (ct * ct * ct)

    def pq(ay: float, az: float) -> tuple[float, float]:
        return sf * ay + cf * az, cf * ay - sf * az

    def psi_of(ax: float, ay: float, az: float) -> tuple[float, float, float]:
        P, Q = pq(ay, az)
        return ax + tt * P, Q, P / ct

    def psi_dot_of(ay: float, az: float, fd: float, td: float) -> tuple[float, float, float]:
        """``(d_f fd + d_t td) a``."""
        P, Q = pq(ay, az)
        return fd * tt * Q + td * sec2 * P, -fd * P, fd * Q / ct + td * tt / ct * P

    Pw, Qw = pq(wy, wz)
    fd, td = wx + tt * Pw, Qw
    pd1 = psi_dot_of(wy, wz, fd, td)
    pw2 = psi_of(wdx, wdy, wdz)
    fdd, tdd = pd1[0] + pw2[0], pd1[1] + pw2[1]
    # Psi_dd w = fd^2 d_ff w + 2 fd td d_ft w + td^2 d_tt w + fdd d_f w + tdd d_t w
    psi_dd_w = (
        -fd * fd * tt * Pw
        + 2.0 * fd * td * sec2 * Qw
        + td * td * k2 * Pw
        + fdd * tt * Qw
        + tdd * sec2 * Pw,
        -fd * fd * Qw - fdd * Pw,
        -fd * fd * Pw / ct
        + 2.0 * fd * td * tt / ct * Qw
        + td * td * k3 * Pw
        + fdd * Qw / ct
        + tdd * tt / ct * Pw,
    )
    pd_wd = psi_dot_of(wdy, wdz, fd, td)
    # w'' at u_a = 0: I^-1 (-(w' x I w + w x I w') + Gt rho'_0)
    ax_, ay_, az_ = _cross(wdx, wdy, wdz, Iwx, Iwy, Iwz)
    bx_, by_, bz_ = _cross(wx, wy, wz, ix * wdx, iy * wdy, iz * wdz)
    gx, gy, gz = _rows_times(Gt, rho_d0)
    wdd = ((gx - ax_ - bx_) / ix, (gy - ay_ - by_) / iy, (gz - az_ - bz_) / iz)
    pw3 = psi_of(*wdd)
    eta3 = [psi_dd_w[k] + 2.0 * pd_wd[k] + pw3[k] for k in range(3)]
    gt_jb = times_jb(Gt)
    # beta's angle rows: Psi I^-1 (Gt J B_a), column by column (psi_of written out)
    inv_x, inv_y, inv_z = 1.0 / ix, 1.0 / iy, 1.0 / iz
    beta_phi, beta_theta, beta_psi = [], [], []
    for c0, c1, c2 in zip(*gt_jb):
        ay, az = inv_y * c1, inv_z * c2
        P, Q = sf * ay + cf * az, cf * ay - sf * az
        beta_phi.append(inv_x * c0 + tt * P)
        beta_theta.append(Q)
        beta_psi.append(P / ct)

    # Position: lambda''' = R (w x (w x v) + w x v' + g H_g' + Gf rho'_0) at u_a = 0.
    hgx, hgy, hgz = (
        g * ct * td,
        g * (-cf * ct * fd + sf * st * td),
        g * (sf * ct * fd + cf * st * td),
    )
    wv = _cross(wx, wy, wz, vx, vy, vz)
    wwv = _cross(wx, wy, wz, *wv)
    wvd = _cross(wx, wy, wz, vdx, vdy, vdz)
    ex, ey, ez = _rows_times(Gf, rho_d0)
    b0, b1, b2 = (
        wwv[0] + wvd[0] + hgx + ex,
        wwv[1] + wvd[1] + hgy + ey,
        wwv[2] + wvd[2] + hgz + ez,
    )
    # R @ body and R @ (Gf J B_a) on floats: one array built at the end, not three matmuls
    R = _rotation_rows(sf, cf, st, ct, sin(psi), cos(psi))
    gf0, gf1, gf2 = times_jb(Gf)
    lam3 = [ra * b0 + rb * b1 + rc * b2 for ra, rb, rc in R]
    beta_lam = [
        [ra * p0 + rb * p1 + rc * p2 for p0, p1, p2 in zip(gf0, gf1, gf2)] for ra, rb, rc in R
    ]
    beta = np.array([beta_phi, beta_theta, beta_psi, *beta_lam])
    drift = np.array(eta3 + lam3)
    return beta, drift, floored


def _kernel() -> ModuleType:
    """The compiled law (:mod:`companion.vehicles.trirotor_kernel`), imported on first use:
    importing this module (the design library, the CLI) does not import numba."""
    global _KERNEL
    if _KERNEL is None:
        from companion.vehicles import trirotor_kernel

        _KERNEL = trirotor_kernel
    return _KERNEL


_KERNEL: ModuleType | None = None


@lru_cache(maxsize=8)
def _kernel_constants(p: TriRotorParams) -> np.ndarray:
    """The kernel's constants vector of ``p`` (computed once per parameter set)."""
    return _kernel().model_constants(p)


def refusal_message(status: int, x: np.ndarray, sv: np.ndarray, cfg: FLConfig) -> str:
    """The :class:`FeedbackLinearisationError` message of a kernel status (not OK)."""
    tk = _kernel()
    if status == tk.NON_FINITE:
        return "non-finite state or virtual input"
    if status == tk.TILT:
        return f"tilt (roll {x[6]:.3f}, pitch {x[7]:.3f} rad) beyond the law's bound {cfg.max_tilt} rad"
    if status == tk.ILL_CONDITIONED:
        return f"beta ill-conditioned (singular values {sv[0]:.3g} .. {sv[-1]:.3g})"
    return "non-finite actuator setpoints"


def feedback_linearise(
    x: np.ndarray, nu: np.ndarray, p: TriRotorParams = NOMINAL, cfg: FLConfig = FLConfig()
) -> FLResult:
    """Actuator setpoints ``u_a`` (rad/s x3, rad x3) that make ``y''' = nu``.

    ``x`` is the 18-state (paper frames), ``nu`` the six virtual inputs
    (rad/s^3 for the angles, m/s^3 for the positions). Unsaturated: the caller
    clamps to the actuator limits.

    Raises:
        FeedbackLinearisationError: non-finite state or input, |roll| or |pitch|
            beyond ``cfg.max_tilt``, or an ill-conditioned ``beta``.
    """
    x = np.ascontiguousarray(x, dtype=float)
    nu = np.ascontiguousarray(nu, dtype=float)
    if x.shape != (18,) or nu.shape != (6,):
        raise ValueError(
            f"feedback_linearise needs x (18,) and nu (6,), got {x.shape} and {nu.shape}"
        )
    tk = _kernel()
    beta, drift = np.empty((6, 6)), np.empty(6)
    sv, u_a = np.empty(6), np.empty(6)
    status, floored = tk.feedback_linearise(
        x,
        nu,
        _kernel_constants(p),
        cfg.motor_floor,
        cfg.max_tilt,
        cfg.max_cond,
        beta,
        drift,
        sv,
        u_a,
    )
    if status != tk.OK:
        raise FeedbackLinearisationError(refusal_message(status, x, sv, cfg))
    return FLResult(u_a=u_a, beta=beta, drift=drift, floored=floored)


def actuator_estimate_step(
    xa: np.ndarray, u_a: np.ndarray, dt: float, p: TriRotorParams = NOMINAL
) -> np.ndarray:
    """Advance the actuator model exactly over ``dt`` s with ``u_a`` held (zero-order hold).

    Used when the vehicle does not report its actuator states: the companion
    estimates them from its own (clamped) commands.
    """
    e, gain = _actuator_discrete(p, dt)
    return e * xa + gain * u_a


def actuator_discretisation(p: TriRotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e, gain)`` of :func:`actuator_estimate_step`: ``xa' = e xa + gain u_a`` per actuator."""
    e, gain = _actuator_discrete(p, dt)
    return e.copy(), gain.copy()


@lru_cache(maxsize=8)
def _actuator_discrete(p: TriRotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``exp(c dt)`` and ``(1 - exp(c dt)) (-k / c)`` per actuator, once per model and step."""
    c = np.array([p.c_m] * 3 + [p.c_s] * 3)
    k = np.array([p.k_m] * 3 + [p.k_s] * 3)
    e = np.exp(c * dt)
    return e, (1.0 - e) * (-k / c)
