"""The companion's nominal tri-rotor parameters and its feedback-linearisation law.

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
(docs/method.md section 5, chain-rule form). The law's algebra is written once,
in :mod:`companion.vehicles.trirotor_kernel`: plain Python there (what the
design path runs, without numba), compiled from the same code for the loop
(:func:`compiled_law`). This module holds the parameters, the guards' settings
and the calls into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import numpy as np

from companion.vehicles import trirotor_kernel as law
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
    def G_t(self) -> np.ndarray:
        """Torque map ``l kf H_t - kt H_f`` (3x6), N m per (rad/s)^2."""
        return self.arm * self.kf * H_T - self.kt * H_F

    @property
    def G_f(self) -> np.ndarray:
        """Specific-force map ``(kf / M) H_f`` (3x6), m/s^2 per (rad/s)^2."""
        return (self.kf / self.mass) * H_F

    @property
    def lower(self) -> np.ndarray:
        """Lower setpoint limits (rad/s x3, rad x3)."""
        return np.array([0.0] * 3 + [-self.servo_angle_max] * 3)

    @property
    def upper(self) -> np.ndarray:
        """Upper setpoint limits (rad/s x3, rad x3)."""
        return np.array([self.motor_speed_max] * 3 + [self.servo_angle_max] * 3)

    def hover_actuators(self) -> np.ndarray:
        """Hover trim ``(w1..3 rad/s, a1..3 rad)``: drag yaw torque cancelled, thrust = M g
        (:meth:`vehicle_defs.params.TrirotorFields.hover_trim`)."""
        w, a = self.hover_trim()
        return np.array([w, w, w, a, a, a])


#: The paper's tri-rotor (the bundled ``trirotor`` vehicle file).
NOMINAL = TriRotorParams.from_vehicle(bundled("trirotor"))
ACTUATOR_NAMES = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
OUTPUT_NAMES = ["roll", "pitch", "yaw", "x", "y", "z"]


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


def output_derivative_terms(
    x: np.ndarray, p: TriRotorParams = NOMINAL, motor_floor: float = 0.0
) -> tuple[np.ndarray, np.ndarray, bool]:
    """``beta`` (6x6) and ``drift`` (6) with ``y''' = beta u_a + drift`` at state ``x``.

    ``x`` is the 18-state (layout and frames in the module docstring). Motor
    speeds below ``motor_floor`` (rad/s) are raised to it in ``J(x_a)`` (not in
    ``rho``). Returns ``(beta, drift, floored)``: the chain rule of
    docs/method.md section 5, the law's own
    :func:`companion.vehicles.trirotor_kernel.derivative_terms` run as plain
    Python (no numba: the design path uses it).

    Raises:
        ValueError: ``x`` is not 18 long.
    """
    x = np.ascontiguousarray(x, dtype=float)
    if x.shape != (18,):
        raise ValueError(f"output_derivative_terms needs x (18,), got {x.shape}")
    beta, drift = np.empty((6, 6)), np.empty(6)
    floored = law.derivative_terms(x, _kernel_constants(p), float(motor_floor), beta, drift)
    return beta, drift, bool(floored)


def compiled_law() -> SimpleNamespace:
    """:mod:`companion.vehicles.trirotor_kernel` with its kernels compiled (imports numba;
    compiled, or loaded from numba's cache, once per process)."""
    from companion.vehicles.compiled import compiled

    return compiled(law)


@lru_cache(maxsize=8)
def _kernel_constants(p: TriRotorParams) -> np.ndarray:
    """The kernel's constants vector of ``p`` (computed once per parameter set)."""
    return law.model_constants(p)


def refusal_message(status: int, x: np.ndarray, sv: np.ndarray, cfg: FLConfig) -> str:
    """The :class:`FeedbackLinearisationError` message of a kernel status (not OK)."""
    if status == law.NON_FINITE:
        return "non-finite state or virtual input"
    if status == law.TILT:
        return f"tilt (roll {x[6]:.3f}, pitch {x[7]:.3f} rad) beyond the law's bound {cfg.max_tilt} rad"
    if status == law.ILL_CONDITIONED:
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
    tk = compiled_law()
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


def actuator_discretisation(p: TriRotorParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e, gain)``: the actuator model over ``dt`` s with ``u_a`` held (zero-order hold).

    ``xa[k+1] = e xa[k] + gain u_a[k]`` per actuator, exact for ``xa' = c xa + k u_a``:
    ``e = exp(c dt)``, ``gain = (1 - e) (-k / c)``. The law advances its estimate of
    the actuator states so (:func:`companion.vehicles.trirotor_kernel.actuate`) when
    the vehicle does not report them.
    """
    c = np.array([p.c_m] * 3 + [p.c_s] * 3)
    k = np.array([p.k_m] * 3 + [p.k_s] * 3)
    e = np.exp(c * dt)
    return e, (1.0 - e) * (-k / c)
