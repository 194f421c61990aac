"""Pure dynamics of the SITL plant: equilibria, gravity, geometry, kinematics, Eq. 32, energy."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sitl_plant.dynamics import quadrotor, trirotor
from sitl_plant.uncertainty import UncertaintySpec

P = trirotor.nominal_params()
Q = quadrotor.nominal_params()
DT = 1e-3


def _flow(kernel, x: list[float], u: list[float], steps: int) -> list[float]:  # type: ignore[no-untyped-def]
    """``steps`` RK4 steps of DT holding ``u`` through the plant's model (no filter states)."""
    kernel.load(x, [])
    kernel.u_cmd[:] = u
    accepted, outcome, _, _ = kernel.advance(steps, DT, False)
    assert (accepted, outcome) == (steps, 0)
    return kernel.store()[0]  # type: ignore[no-any-return]


def _rot(eta):
    """Body FLU -> earth NWU rotation Rz(psi) Ry(theta) Rx(phi), independently from scipy."""
    phi, theta, psi = eta
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()


# ---- tri-rotor ------------------------------------------------------------------------


def test_hover_trim_matches_contract_numbers_and_is_feasible() -> None:
    trim = trirotor.hover_trim(P)
    assert trim.alpha == pytest.approx(0.06391, abs=1e-5)  # docs/CONTRACTS.md
    assert trim.omega == pytest.approx(522.6, abs=0.06)  # the contract rounds 522.55
    assert trim.omega == pytest.approx(
        math.sqrt(1.5 * 9.81 / (3 * 1.8e-5 * math.cos(0.0639128))), rel=1e-6
    )
    assert trim.omega < 0.55 * 1e4 * 2 * math.pi / 60  # about half of 10^4 RPM
    assert abs(trim.alpha) < 0.05 * math.pi / 2


def test_hover_trim_is_an_equilibrium() -> None:
    x = np.array(trirotor.initial_state(P, (0.3, -0.2, 2.0), (0.0, 0.0, 0.7)))
    xdot = trirotor.rhs(x, np.array(trirotor.hover_trim(P).setpoints), P)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9)


def test_free_fall_gravity_is_down_in_earth_frame_for_any_attitude() -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        eta = rng.uniform(-1.2, 1.2, 3)
        x = np.zeros(18)
        x[6:9] = eta
        xdot = trirotor.rhs(x, np.zeros(6), P)  # motors stopped, at rest
        np.testing.assert_allclose(_rot(eta) @ xdot[0:3], [0.0, 0.0, -9.81], atol=1e-12)


def test_forces_and_torques_match_rotor_geometry() -> None:
    """Independent check of H_f, H_t, l, kf, kt: sum of r_i x F_i plus rotor drag torques."""
    rng = np.random.default_rng(2)
    w = rng.uniform(300, 900, 3)
    a = rng.uniform(-0.5, 0.5, 3)
    x = np.zeros(18)
    x[12:15], x[15:18] = w, a
    xdot = trirotor.rhs(x, np.concatenate([w, a]), P)
    force, torque = np.zeros(3), np.zeros(3)
    for i in range(3):
        ang = 2 * math.pi * i / 3  # motor 1 at +x, then 120, 240 deg
        r = P.arm * np.array([math.cos(ang), math.sin(ang), 0.0])
        tangent = np.array(
            [-math.sin(ang), math.cos(ang), 0.0]
        )  # servo tilts the rotor axis tangentially
        axis = math.sin(a[i]) * tangent + math.cos(a[i]) * np.array([0.0, 0.0, 1.0])
        f = P.kf * w[i] ** 2 * axis
        force += f
        torque += np.cross(r, f) - P.kt * w[i] ** 2 * axis
    gravity_body = np.array([0.0, 0.0, -9.81])  # level attitude
    np.testing.assert_allclose(xdot[0:3], gravity_body + force / P.mass, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(xdot[3:6], torque / np.array(P.inertia), rtol=1e-12, atol=1e-12)


def test_position_rate_is_body_velocity_rotated_to_earth() -> None:
    eta = np.array([0.3, -0.4, 1.1])
    v = np.array([1.0, -2.0, 0.5])
    x = np.zeros(18)
    x[0:3], x[6:9] = v, eta
    np.testing.assert_allclose(trirotor.rhs(x, np.zeros(6), P)[9:12], _rot(eta) @ v, atol=1e-12)
    np.testing.assert_allclose(trirotor.outputs(x.tolist())[9:12], _rot(eta) @ v, atol=1e-12)


def test_euler_rates_reproduce_rotation_kinematics() -> None:
    """R(eta + h Psi(eta) w) ~ R(eta) expm(h S(w)): the Euler map is the right one for ZYX."""
    eta = np.array([0.2, 0.5, -0.8])
    wb = np.array([0.7, -0.3, 1.2])
    x = np.zeros(18)
    x[3:6], x[6:9] = wb, eta
    eta_dot = trirotor.rhs(x, np.zeros(6), P)[6:9]
    h = 1e-6
    r_dot_num = (_rot(eta + h * eta_dot) - _rot(eta - h * eta_dot)) / (2 * h)
    skew = np.array([[0, -wb[2], wb[1]], [wb[2], 0, -wb[0]], [-wb[1], wb[0], 0]])
    np.testing.assert_allclose(r_dot_num, _rot(eta) @ skew, atol=1e-7)


def test_gyroscopic_term_conserves_kinetic_energy() -> None:
    x = [0.0] * 18
    x[3:6] = [1.0, -2.0, 0.5]
    xdot = trirotor.rhs(x, [0.0] * 6, P)
    inertia = np.array(P.inertia)
    # d/dt (w' I w / 2) = w . tau = 0 with the motors stopped
    assert float(np.dot(inertia * np.array(x[3:6]), xdot[3:6])) == pytest.approx(0.0, abs=1e-12)


def test_actuators_are_first_order_with_unit_dc_gain() -> None:
    x = [0.0] * 18
    x[11] = 100.0  # high above the ground plane
    u = [600.0, 500.0, 400.0, 0.3, -0.2, 0.1]
    x = _flow(trirotor.make_kernel(P, compiled=False), x, u, 100)  # 0.1 s at 1 kHz
    t = 0.1
    np.testing.assert_allclose(x[12:15], np.array(u[:3]) * (1 - math.exp(-20 * t)), rtol=1e-6)
    np.testing.assert_allclose(x[15:18], np.array(u[3:]) * (1 - math.exp(-50 * t)), rtol=1e-6)


@pytest.mark.parametrize(
    "spec",
    [
        UncertaintySpec.paper("trirotor"),
        UncertaintySpec((2.0, 1.0, 3.0, 1.5), (1.0, 3.0, 3.0, 1.0)),
    ],
)  # 3rd order
def test_thrust_uncertainty_keeps_hover_trim_and_the_true_actuator_states(
    spec: UncertaintySpec,
) -> None:
    """With Delta^2 on rho inside the model: trim with the filter at rest is an equilibrium,
    the actuator rows are the nominal ones, and the rigid body feels the filter's direct
    gain ``Delta^2(inf)`` times the instantaneous rho deviation."""
    order = len(spec.den) - 1
    form = spec.companion_form()

    def f(x: list[float], u: object) -> list[float]:
        return trirotor.rhs(x, u, P, rho_filter=form if len(x) > 18 else None).tolist()  # type: ignore[no-any-return]

    trim = trirotor.hover_trim(P).setpoints
    x0 = trirotor.initial_state(P, (0.3, -0.2, 2.0), (0.0, 0.0, 0.7))
    np.testing.assert_allclose(f(x0 + [0.0] * (6 * order), trim), 0.0, atol=1e-9)
    rng = np.random.default_rng(4)
    x = x0[:12] + list(rng.uniform(400, 700, 3)) + list(rng.uniform(-0.3, 0.3, 3))
    u = list(rng.uniform(400, 700, 3)) + list(rng.uniform(-0.3, 0.3, 3))
    nominal = f(x, u)
    uncertain = f(x + [0.0] * (6 * order), u)
    assert len(uncertain) == 18 + 6 * order
    assert uncertain[12:18] == nominal[12:18]
    # filter at rest: body acceleration deviation from hover = Delta^2(inf) (= num[0]/den[0]) times the nominal one
    hover = f(x0, trim)
    gain = spec.num[0] / spec.den[0] if len(spec.num) == len(spec.den) else 0.0
    np.testing.assert_allclose(
        np.array(uncertain[0:6]) - hover[0:6],
        gain * (np.array(nominal[0:6]) - hover[0:6]),
        rtol=1e-9,
        atol=1e-9,
    )


def test_trirotor_limits_and_bad_inputs() -> None:
    assert P.input_max[0] == pytest.approx(1047.1976, abs=1e-4)
    assert P.input_max[3] == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="mass"):
        dataclasses.replace(P, mass=-1.0)
    with pytest.raises(ValueError, match="z"):
        trirotor.initial_state(P, (0.0, 0.0, -0.1))
    with pytest.raises(ValueError, match="shape"):
        trirotor.rhs(np.zeros(17), np.zeros(6), P)


# ---- trainer --------------------------------------------------------------------------


def _eq32() -> np.ndarray:
    """Eq. 32's numerator matrix (the 1/s^2 gain), from the published Quanser parameters."""
    l, kf, kt, jx, jy, jz = 0.197, 0.1188, 0.0036, 0.0552, 0.0552, 0.110
    return np.array(
        [
            [0, -l * kf / jx, 0, l * kf / jx],
            [-l * kf / jy, 0, l * kf / jy, 0],
            [-kt / jz, kt / jz, -kt / jz, kt / jz],
        ]
    )


def test_trainer_linearisation_at_origin_is_eq32() -> None:
    h = 1e-6
    x0, u0 = np.zeros(6), np.zeros(4)
    a = np.column_stack(
        [
            (quadrotor.rhs(x0 + h * e, u0, Q) - quadrotor.rhs(x0 - h * e, u0, Q)) / (2 * h)
            for e in np.eye(6)
        ]
    )
    b = np.column_stack(
        [
            (quadrotor.rhs(x0, u0 + h * e, Q) - quadrotor.rhs(x0, u0 - h * e, Q)) / (2 * h)
            for e in np.eye(4)
        ]
    )
    a_ref = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 6))]])
    np.testing.assert_allclose(a, a_ref, atol=1e-9)
    np.testing.assert_allclose(b[0:3], 0.0, atol=1e-9)
    np.testing.assert_allclose(b[3:6], _eq32(), rtol=1e-7, atol=1e-9)
    # angles = C (sI - A)^-1 B = B_lower / s^2: check the transfer at s = 2j
    s = 2j
    g = np.hstack([np.eye(3), np.zeros((3, 3))]) @ np.linalg.solve(s * np.eye(6) - a, b)
    np.testing.assert_allclose(g, _eq32() / s**2, rtol=1e-6, atol=1e-9)


def test_trainer_torque_free_motion_conserves_energy_and_momentum() -> None:
    x = [0.1, -0.2, 0.3, 0.8, -0.5, 1.1]
    j = np.array(Q.inertia)

    def energy(s):
        return 0.5 * float(np.sum(j * np.array(s[3:6]) ** 2))

    def momentum_earth(s):
        return _rot(s[0:3]) @ (j * np.array(s[3:6]))

    e0, h0 = energy(x), momentum_earth(x)
    x = _flow(quadrotor.make_kernel(Q, (0.0,) * 4), x, [0.0] * 4, 2000)  # 2 s at 1 kHz, no input
    assert energy(x) == pytest.approx(e0, rel=1e-9)
    np.testing.assert_allclose(momentum_earth(x), h0, rtol=1e-8, atol=1e-10)


def test_trainer_pure_yaw_is_exact_double_integrator() -> None:
    v = 3.0
    u = [-v, v, -v, v]  # yaw torque 4 kt v, no roll/pitch torque
    x = _flow(quadrotor.make_kernel(Q, (0.0,) * 4), quadrotor.initial_state(), u, 500)
    assert x[2] == pytest.approx(0.5 * 4 * 0.0036 * v / 0.110 * 0.5**2, rel=1e-9)
    assert x[0] == 0.0 and x[1] == 0.0


def test_trainer_is_symmetric_under_rotor_relabelling() -> None:
    """Swapping rotors 2 and 4 mirrors roll; swapping 1 and 3 mirrors pitch."""
    x = np.zeros(6)
    u = np.array([1.0, 2.0, 5.0, 7.0])
    d = quadrotor.rhs(x, u, Q)
    d24 = quadrotor.rhs(x, u[[0, 3, 2, 1]], Q)
    d13 = quadrotor.rhs(x, u[[2, 1, 0, 3]], Q)
    assert d24[3] == pytest.approx(-d[3]) and d24[4] == pytest.approx(d[4])
    assert d13[4] == pytest.approx(-d[4]) and d13[3] == pytest.approx(d[3])


def test_trainer_limits() -> None:
    assert Q.input_max == (24.0,) * 4 and Q.input_min == (-24.0,) * 4
    with pytest.raises(ValueError, match="inertia"):
        dataclasses.replace(Q, inertia=(0.1, 0.0, 0.1))
