"""The companion's own nominal tri-rotor model and its feedback-linearisation law.

Parameters are exactly those of ``docs/CONTRACTS.md`` (the plant uses the same
numbers, but the companion never imports the plant). Frames: earth **NWU**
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
(METHOD.md section 5, chain-rule form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

SQ3_2 = math.sqrt(3.0) / 2.0
#: Body-force allocation (METHOD.md section 5).
H_F = np.array(
    [
        [0.0, -SQ3_2, SQ3_2, 0.0, 0.0, 0.0],
        [1.0, -0.5, -0.5, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
    ]
)
#: Body-torque allocation (METHOD.md section 5), multiplied by ``l kf``.
H_T = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, SQ3_2, -SQ3_2],
        [0.0, 0.0, 0.0, -1.0, 0.5, 0.5],
        [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
    ]
)

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
MOTOR_SPEED_LIMIT = 1e4 / RPM_PER_RAD_S  # 10^4 RPM in rad/s = 1047.1976


class FeedbackLinearisationError(ValueError):
    """The law cannot be applied at this state (Euler singularity, non-finite state)."""


@dataclass(frozen=True)
class TriRotorParams:
    """Nominal tri-rotor parameters (docs/CONTRACTS.md), SI units.

    Attributes:
        mass: total mass M, kg.
        inertia: diagonal of I, kg m^2 (body FLU).
        arm: arm length l, m.
        kf: thrust per squared motor speed, N/(rad/s)^2.
        kt: drag torque per squared motor speed, N m/(rad/s)^2.
        g: gravity, m/s^2.
        c_m, k_m: motor model ``w' = c_m w + k_m w_sp``, 1/s.
        c_s, k_s: servo model ``a' = c_s a + k_s a_sp``, 1/s.
        motor_max: motor-speed setpoint limit, rad/s (10^4 RPM).
        servo_max: servo-angle setpoint limit, rad.
    """

    mass: float = 1.5
    inertia: tuple[float, float, float] = (0.02, 0.02, 0.035)
    arm: float = 0.25
    kf: float = 1.8e-5
    kt: float = 2.88e-7
    g: float = 9.81
    c_m: float = -20.0
    k_m: float = 20.0
    c_s: float = -50.0
    k_s: float = 50.0
    motor_max: float = MOTOR_SPEED_LIMIT
    servo_max: float = math.pi / 2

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
        return np.array([0.0] * 3 + [-self.servo_max] * 3)

    @property
    def upper(self) -> np.ndarray:
        """Upper setpoint limits (rad/s x3, rad x3)."""
        return np.array([self.motor_max] * 3 + [self.servo_max] * 3)

    def hover_actuators(self) -> np.ndarray:
        """Hover trim ``(w1..3 rad/s, a1..3 rad)``: drag yaw torque cancelled, thrust = M g."""
        a = math.atan(self.kt / (self.arm * self.kf))
        w = math.sqrt(self.mass * self.g / (3.0 * self.kf * math.cos(a)))
        return np.array([w, w, w, a, a, a])


NOMINAL = TriRotorParams()
ACTUATOR_NAMES = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
OUTPUT_NAMES = ["roll", "pitch", "yaw", "x", "y", "z"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for 3-vectors (a fast special case of ``np.cross``)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(a: np.ndarray) -> np.ndarray:
    """Skew matrix ``S(a)`` with ``S(a) b = a x b``."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rotation(eta: np.ndarray) -> np.ndarray:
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


def euler_rate_matrix(eta: np.ndarray) -> np.ndarray:
    """``Psi(eta)``: body rates (FLU) -> ZYX Euler-angle rates. Singular at cos(theta) = 0."""
    phi, theta = eta[0], eta[1]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def _psi_partials(phi: float, theta: float):
    """First and second partial derivatives of ``Psi`` w.r.t. (phi, theta)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    tt = st / ct
    sec2 = 1.0 / ct**2
    z = 0.0
    d_f = np.array([[z, cf * tt, -sf * tt], [z, -sf, -cf], [z, cf / ct, -sf / ct]])
    d_t = np.array([[z, sf * sec2, cf * sec2], [z, z, z], [z, sf * tt / ct, cf * tt / ct]])
    d_ff = np.array([[z, -sf * tt, -cf * tt], [z, -cf, sf], [z, -sf / ct, -cf / ct]])
    d_ft = np.array([[z, cf * sec2, -sf * sec2], [z, z, z], [z, cf * tt / ct, -sf * tt / ct]])
    k2 = 2.0 * sec2 * tt
    k3 = (1.0 + st**2) / ct**3
    d_tt = np.array([[z, sf * k2, cf * k2], [z, z, z], [z, sf * k3, cf * k3]])
    return d_f, d_t, d_ff, d_ft, d_tt


def gravity_body(eta: np.ndarray, g: float) -> np.ndarray:
    """Gravity in body FLU, m/s^2: ``g (sin theta, -sin phi cos theta, -cos phi cos theta)``."""
    phi, theta = eta[0], eta[1]
    return g * np.array([math.sin(theta), -math.sin(phi) * math.cos(theta), -math.cos(phi) * math.cos(theta)])


def rho(xa: np.ndarray) -> np.ndarray:
    """``rho = (w_i^2 sin a_i, w_i^2 cos a_i)``, (rad/s)^2."""
    w2 = xa[:3] ** 2
    return np.concatenate([w2 * np.sin(xa[3:]), w2 * np.cos(xa[3:])])


def rho_jacobian(xa: np.ndarray) -> np.ndarray:
    """``J(x_a) = d rho / d x_a`` (6x6, the paper's ``N``)."""
    w, a = xa[:3], xa[3:]
    s, c = np.sin(a), np.cos(a)
    J = np.zeros((6, 6))
    i = np.arange(3)
    J[i, i] = 2 * w * s
    J[i, i + 3] = w**2 * c
    J[i + 3, i] = 2 * w * c
    J[i + 3, i + 3] = -(w**2) * s
    return J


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
    """``y = (phi, theta, psi, x, y, z)`` (rad, m; paper frame)."""
    return np.concatenate([x[6:9], x[9:12]])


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
def _constant_matrices(p: TriRotorParams):
    """``(I, I^-1, G_t, G_f, A_a, B_a)`` of ``p`` (computed once per parameter set)."""
    return p.I, np.diag(1.0 / np.asarray(p.inertia)), p.G_t, p.G_f, p.A_a, p.B_a


def output_derivative_terms(x: np.ndarray, p: TriRotorParams = NOMINAL, motor_floor: float = 0.0):
    """``beta`` (6x6) and ``drift`` (6) with ``y''' = beta u_a + drift`` at state ``x``.

    Motor speeds below ``motor_floor`` are raised to it in ``J(x_a)`` (not in
    ``rho``). Returns ``(beta, drift, floored)``.
    """
    v, w, eta, xa = x[0:3], x[3:6], x[6:9], x[12:18]
    I, I_inv, Gt, Gf, A_a, B_a = _constant_matrices(p)
    xa_j = xa.copy()
    floored = bool(np.any(xa_j[:3] < motor_floor))
    xa_j[:3] = np.maximum(xa_j[:3], motor_floor)
    J = rho_jacobian(xa_j)
    r = rho(xa)
    rho_d0 = J @ (A_a @ xa)  # rho' with u_a = 0
    JB = J @ B_a  # d rho' / d u_a

    Iw = I @ w
    wd = I_inv @ (-cross(w, Iw) + Gt @ r)
    vd = gravity_body(eta, p.g) - cross(w, v) + Gf @ r

    # Euler angles.
    phi, theta = eta[0], eta[1]
    Psi = euler_rate_matrix(eta)
    d_f, d_t, d_ff, d_ft, d_tt = _psi_partials(phi, theta)
    etad = Psi @ w
    fd, td = etad[0], etad[1]
    Psi_d = d_f * fd + d_t * td
    etadd = Psi_d @ w + Psi @ wd
    fdd, tdd = etadd[0], etadd[1]
    Psi_dd = d_ff * fd**2 + 2.0 * d_ft * fd * td + d_tt * td**2 + d_f * fdd + d_t * tdd
    # w'' = -I^-1 (S(w') I w + S(w) I w') + I^-1 Gt rho'
    wdd0 = I_inv @ (-(cross(wd, Iw) + cross(w, I @ wd)) + Gt @ rho_d0)
    eta3_0 = Psi_dd @ w + 2.0 * Psi_d @ wd + Psi @ wdd0
    beta_eta = Psi @ I_inv @ Gt @ JB

    # Position.
    R = rotation(eta)
    Sw, Swd = skew(w), skew(wd)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    hg_d = p.g * np.array([ct * td, -cf * ct * fd + sf * st * td, sf * ct * fd + cf * st * td])
    vdd0 = hg_d - cross(wd, v) - cross(w, vd) + Gf @ rho_d0
    R_d = R @ Sw
    R_dd = R @ (Sw @ Sw + Swd)
    lam3_0 = R_dd @ v + 2.0 * R_d @ vd + R @ vdd0
    beta_lam = R @ Gf @ JB

    beta = np.vstack([beta_eta, beta_lam])
    drift = np.concatenate([eta3_0, lam3_0])
    return beta, drift, floored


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
    x = np.asarray(x, dtype=float)
    nu = np.asarray(nu, dtype=float)
    if x.shape != (18,) or nu.shape != (6,):
        raise ValueError(f"feedback_linearise needs x (18,) and nu (6,), got {x.shape} and {nu.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(nu))):
        raise FeedbackLinearisationError("non-finite state or virtual input")
    if abs(x[6]) > cfg.max_tilt or abs(x[7]) > cfg.max_tilt:
        raise FeedbackLinearisationError(
            f"tilt (roll {x[6]:.3f}, pitch {x[7]:.3f} rad) beyond the law's bound {cfg.max_tilt} rad"
        )
    beta, drift, floored = output_derivative_terms(x, p, cfg.motor_floor)
    sv = np.linalg.svd(beta, compute_uv=False)
    if not (sv[-1] > 0 and sv[0] / sv[-1] <= cfg.max_cond):
        raise FeedbackLinearisationError(f"beta ill-conditioned (singular values {sv[0]:.3g} .. {sv[-1]:.3g})")
    u_a = np.linalg.solve(beta, nu - drift)
    if not np.all(np.isfinite(u_a)):
        raise FeedbackLinearisationError("non-finite actuator setpoints")
    return FLResult(u_a=u_a, beta=beta, drift=drift, floored=floored)


def actuator_estimate_step(xa: np.ndarray, u_a: np.ndarray, dt: float, p: TriRotorParams = NOMINAL) -> np.ndarray:
    """Advance the actuator model exactly over ``dt`` s with ``u_a`` held (zero-order hold).

    Used when the vehicle does not report its actuator states: the companion
    estimates them from its own (clamped) commands.
    """
    c = np.array([p.c_m] * 3 + [p.c_s] * 3)
    k = np.array([p.k_m] * 3 + [p.k_s] * 3)
    e = np.exp(c * dt)
    return e * xa + (1.0 - e) * (-k / c) * u_a
