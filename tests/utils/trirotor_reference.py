"""An independent tri-rotor model for checking the companion's feedback-linearisation law.

Written from the model's definition (docs/method.md section 5), not from the
product code: rotation matrices built from elementary rotations, per-motor
thrust vectors and arm moments instead of the allocation matrices, Euler rates
from the inverse of the rate map. Frames: earth NWU, body FLU, ZYX Euler angles.
The constants are the bundled tri-rotor's, written out here.

:func:`third_derivative` gives ``y'''(0)`` of the outputs ``(phi, theta, psi,
x, y, z)`` with ``u_a`` held, by central finite differences of DOP853 runs
forwards and backwards in time (Richardson-extrapolated: error O(h^4)).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

M, L, KF, KT, G = 1.5, 0.25, 1.8e-5, 2.88e-7, 9.81
INERTIA = np.diag([0.02, 0.02, 0.035])
CM, KM, CS, KS = -20.0, 20.0, -50.0, 50.0


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation(eta) -> np.ndarray:
    """Body FLU -> earth NWU: ``Rz(psi) Ry(theta) Rx(phi)``."""
    phi, th, psi = eta
    return rz(psi) @ ry(th) @ rx(phi)


def rhs(_t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x' = f(x, u)`` of the nominal 18-state model (state layout of the law)."""
    v, w, eta, xa = x[0:3], x[3:6], x[6:9], x[12:18]
    phi, th, _psi = eta
    R = rotation(eta)
    wm, al = xa[:3], xa[3:]
    force = np.zeros(3)
    torque = np.zeros(3)
    for i, ang in enumerate((0.0, 2 * math.pi / 3, 4 * math.pi / 3)):
        radial = np.array([math.cos(ang), math.sin(ang), 0.0])
        tangential = np.array([-math.sin(ang), math.cos(ang), 0.0])
        # tilt about the arm: thrust = kf w^2 (sin a * tangential + cos a * z)
        thrust = (
            KF
            * wm[i] ** 2
            * (math.sin(al[i]) * tangential + math.cos(al[i]) * np.array([0, 0, 1.0]))
        )
        force += thrust
        torque += np.cross(L * radial, thrust)
        # drag torque opposes the rotor spin, along the thrust axis
        torque -= KT / KF * thrust
    grav_body = R.T @ np.array([0, 0, -G])
    vd = grav_body - np.cross(w, v) + force / M
    wd = np.linalg.solve(INERTIA, torque - np.cross(w, INERTIA @ w))
    # Euler rates: solve w = E(eta) eta_dot, E built from the ZYX composition
    E = np.column_stack([[1, 0, 0], rx(phi).T @ [0, 1, 0], rx(phi).T @ ry(th).T @ [0, 0, 1]])
    etad = np.linalg.solve(E, w)
    lamd = R @ v
    xad = np.concatenate([CM * wm + KM * u[:3], CS * al + KS * u[3:]])
    return np.concatenate([vd, wd, etad, lamd, xad])


def hover() -> tuple[float, float]:
    """Hover trim ``(w, a)``: drag yaw torque cancelled by the tilt, thrust = M g."""
    a = math.atan(KT / (L * KF))
    return math.sqrt(M * G / (3 * KF * math.cos(a))), a


def _stencil(x0: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
    """Central 4-point stencil of y''' at t = 0 with u held, from DOP853 runs both ways."""
    ts = np.array([2 * h, h])

    def run(sign: float) -> np.ndarray:
        sol = solve_ivp(
            rhs,
            (0, sign * 2 * h),
            x0,
            args=(u,),
            method="DOP853",
            t_eval=sign * ts[::-1],
            rtol=1e-13,
            atol=1e-13,
        )
        return sol.y.T  # rows at sign*h, sign*2h

    fwd, bwd = run(1.0), run(-1.0)

    def y(x: np.ndarray) -> np.ndarray:
        return x[6:12]

    return (y(fwd[1]) - 2 * y(fwd[0]) + 2 * y(bwd[0]) - y(bwd[1])) / (2 * h**3)


def third_derivative(x0: np.ndarray, u: np.ndarray, h: float = 2e-3) -> np.ndarray:
    """``y'''(0)`` (rad/s^3, m/s^3) at state ``x0`` with setpoints ``u`` held."""
    return (4 * _stencil(x0, u, h / 2) - _stencil(x0, u, h)) / 3


def actuator_step(xa: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """The first-order actuators ``xa' = c xa + k u`` over ``dt`` s with ``u`` held, closed form."""
    c = np.array([CM] * 3 + [CS] * 3)
    k = np.array([KM] * 3 + [KS] * 3)
    return np.exp(c * dt) * xa + (np.exp(c * dt) - 1.0) / c * k * u
