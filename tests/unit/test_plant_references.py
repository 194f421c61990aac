"""The plant's models against integrations of docs/method.md's equations written here.

The equations below are written from docs/method.md (section 5 for the tri-rotor,
section 4's Eq. 32 paragraph for the trainer) and docs/CONTRACTS.md (the model
error on the tri-rotor's thrust vector), with their own rotation matrices (scipy),
their own Euler-rate map (solved from the body-rate relation), their own hover trim
and their own realisation of Delta^2 (scipy.signal.tf2ss); nothing of the product's
model is imported to compute them. They are integrated by scipy's DOP853 at tight
tolerances and compared with the plant (1 kHz RK4) over flights with varying
commands, the uncertainty and the disturbance.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import DisturbanceSpec, UncertaintySpec
from sitl_plant.vehicles import vehicle_spec

S3 = math.sqrt(3.0) / 2.0
H_F = np.array([[0, -S3, S3, 0, 0, 0], [1, -0.5, -0.5, 0, 0, 0], [0, 0, 0, 1, 1, 1]])
H_T = np.array([[0, 0, 0, 0, S3, -S3], [0, 0, 0, -1, 0.5, 0.5], [1, 1, 1, 0, 0, 0]])
CHUNK = 50  # physics steps between changes of the command or of the disturbance


def _rotation(eta: np.ndarray) -> np.ndarray:
    """Body FLU -> earth NWU, R = Rz(psi) Ry(theta) Rx(phi)."""
    return Rotation.from_euler("ZYX", [eta[2], eta[1], eta[0]]).as_matrix()


def _euler_rates(eta: np.ndarray, w: np.ndarray) -> np.ndarray:
    """eta' from the body rates: w = E(eta) eta' for ZYX angles, solved for eta'."""
    ph, th = eta[0], eta[1]
    e = np.array(
        [
            [1.0, 0.0, -math.sin(th)],
            [0.0, math.cos(ph), math.sin(ph) * math.cos(th)],
            [0.0, -math.sin(ph), math.cos(ph) * math.cos(th)],
        ]
    )
    return np.linalg.solve(e, w)


def _trirotor_ode(p, u: np.ndarray, gain: np.ndarray, ss):  # type: ignore[no-untyped-def]
    """xdot of the tri-rotor (18 states, then Delta^2's states per component of rho)."""
    alpha = math.atan2(p.kt, p.arm * p.kf)  # hover trim: drag yaw torque cancelled
    omega2 = p.mass * p.g / (3.0 * p.kf * math.cos(alpha))  # and the weight carried
    rho_trim = np.array([omega2 * math.sin(alpha)] * 3 + [omega2 * math.cos(alpha)] * 3)
    a, b, c, d = ss
    n = a.shape[0]
    inertia = np.array(p.inertia)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        v, w, eta, xa = x[0:3], x[3:6], x[6:9], x[12:18]
        motors, servos = xa[0:3], xa[3:6]
        rho = np.concatenate([motors**2 * np.sin(servos), motors**2 * np.cos(servos)])
        z = x[18:].reshape(6, n)
        e = rho - rho_trim
        rho_u = rho_trim + z @ c.ravel() + d.item() * e
        dz = z @ a.T + np.outer(e, b.ravel())
        rho_a = rho_trim + gain * (rho_u - rho_trim)
        r = _rotation(eta)
        force = p.kf / p.mass * H_F @ rho_a
        torque = (p.arm * p.kf * H_T - p.kt * H_F) @ rho_a
        dv = r.T @ np.array([0.0, 0.0, -p.g]) - np.cross(w, v) + force
        dw = (torque - np.cross(w, inertia * w)) / inertia
        dxa = np.concatenate([p.c_m * motors + p.k_m * u[0:3], p.c_s * servos + p.k_s * u[3:6]])
        return np.concatenate([dv, dw, _euler_rates(eta, w), r @ v, dxa, dz.ravel()])

    return f


def _flight(plant: Plant, rng: np.random.Generator, chunks: int):  # type: ignore[no-untyped-def]
    """Fly ``chunks`` chunks of new commands about trim; yields (command, plant after)."""
    trim = np.array(plant.spec.u_trim)
    for _ in range(chunks):
        if plant.spec.name == "trirotor":
            u = (
                trim * (1.0 + rng.uniform(-0.04, 0.04, 6))
                + np.r_[0, 0, 0, rng.uniform(-0.1, 0.1, 3)]
            )
        else:
            u = rng.uniform(-2.0, 2.0, 4)
        plant.advance(u.tolist(), CHUNK)
        yield u


def _compare(plant: Plant, reference, x0: np.ndarray, commands, rel: float) -> float:  # type: ignore[no-untyped-def]
    """Integrate the reference chunk by chunk from ``x0``; returns the worst scaled error."""
    worst = 0.0
    x = x0
    dt = plant.dt
    for u in commands:
        f = reference(u, plant)
        sol = solve_ivp(f, (0.0, CHUNK * dt), x, method="DOP853", rtol=1e-11, atol=1e-11)
        assert sol.success
        x = sol.y[:, -1]
        n = plant.spec.n_states
        err = np.abs(np.array(plant.x) - x[:n]) / np.maximum(1.0, np.abs(x[:n]))
        worst = max(worst, float(err.max()))
    assert not plant.crashed
    assert worst < rel, worst
    return worst


def test_trirotor_follows_the_equations_of_method_md_with_uncertainty_and_disturbance() -> None:
    """1 s of varying commands about hover (attitude, position and actuators all move) with
    the paper's Delta^2 on rho and the relative disturbance redrawn every 0.25 s: the plant's
    18 states stay within 1e-7 (relative, or absolute below 1) of the reference."""
    spec = UncertaintySpec.paper("trirotor")
    cfg = PlantConfig(
        uncertainty=spec,
        disturbance=DisturbanceSpec((0.1,) * 6, hold_s=0.25, relative=True),
        seed=4,
        initial_position=(0.5, -0.3, 5.0),
        initial_attitude=(0.1, -0.05, 0.3),
    )
    plant = Plant(cfg)
    p = plant.spec.params
    ss = signal.tf2ss(spec.num, spec.den)
    x0 = np.concatenate([plant.x, np.zeros(6 * ss[0].shape[0])])  # the filter at rest
    commands = list(_flight(plant, np.random.default_rng(8), 1))  # the first chunk
    gains = [np.array(plant.rho_gain)]
    for u in _flight(plant, np.random.default_rng(9), 19):
        commands.append(u)
        gains.append(np.array(plant.rho_gain))  # each chunk lies inside one disturbance segment
    replay = Plant(cfg)
    it = iter(gains)
    worst = _compare(
        replay,
        lambda u, pl: (pl.advance(u.tolist(), CHUNK), _trirotor_ode(p, u, next(it), ss))[1],
        x0,
        commands,
        1e-7,
    )
    assert len(np.unique(np.array(gains)[:, 0])) == 4  # four disturbance segments flown
    assert worst > 0.0  # the reference is not the plant's own arithmetic
    np.testing.assert_array_equal(replay.x, plant.x)  # the replay flew the same flight


def test_trirotor_third_order_uncertainty_follows_its_transfer_function() -> None:
    """A third-order Delta^2 (no preset) runs in the same model: 0.5 s against the reference."""
    paper = UncertaintySpec.paper("trirotor")
    third = UncertaintySpec(
        tuple(np.polymul(paper.num, [1.0, 2.0])), tuple(np.polymul(paper.den, [1.0, 1.5]))
    )
    cfg = PlantConfig(uncertainty=third, initial_position=(0.0, 0.0, 5.0))
    plant = Plant(cfg)
    p = plant.spec.params
    ss = signal.tf2ss(third.num, third.den)
    x0 = np.concatenate([plant.x, np.zeros(6 * 3)])
    rng = np.random.default_rng(5)
    commands = list(_flight(Plant(cfg), rng, 10))
    _compare(
        plant,
        lambda u, pl: (pl.advance(u.tolist(), CHUNK), _trirotor_ode(p, u, np.ones(6), ss))[1],
        x0,
        commands,
        1e-7,
    )


def _trainer_ode(q, u: np.ndarray):  # type: ignore[no-untyped-def]
    """xdot of the hinged trainer: torque of docs/method.md, Euler's equations, ZYX angles."""
    j = np.array(q.inertia)
    lkf = q.arm * q.kf
    tau = np.array([lkf * (u[3] - u[1]), lkf * (u[2] - u[0]), q.kt * (u[1] + u[3] - u[0] - u[2])])

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        eta, w = x[0:3], x[3:6]
        return np.concatenate([_euler_rates(eta, w), (tau - np.cross(w, j * w)) / j])

    return f


def test_trainer_follows_euler_s_equations_with_the_additive_disturbance() -> None:
    """1 s of voltage commands changed every 50 ms plus the +-1 V disturbance (redrawn every
    0.1 s, read back from the applied voltages): within 1e-8 of the reference."""
    cfg = PlantConfig(
        vehicle="quadrotor",
        disturbance=DisturbanceSpec((1.0,) * 4, hold_s=0.1),
        seed=3,
        initial_attitude=(0.2, -0.1, 0.5),
    )
    plant = Plant(cfg)
    q = plant.spec.params
    x0 = np.array(plant.x)
    applied = []
    commands = []
    for u in _flight(plant, np.random.default_rng(6), 20):
        commands.append(u)
        applied.append(np.array(plant.u_applied))
    assert np.max(np.abs(np.array(applied) - np.array(commands))) > 0.3  # disturbed
    it = iter(applied)
    _compare(
        Plant(cfg),
        lambda u, pl: (pl.advance(u.tolist(), CHUNK), _trainer_ode(q, next(it)))[1],
        x0,
        commands,
        1e-8,
    )


def test_hover_of_any_vehicle_file_is_an_equilibrium_of_the_flown_model() -> None:
    """The bundled tri-rotor at its closed-form trim (written in _trirotor_ode's terms):
    3 s of trim setpoints, no model error, the body does not move (1e-9 m, 1e-9 rad)."""
    plant = Plant(PlantConfig(initial_position=(1.0, 2.0, 3.0), initial_attitude=(0.0, 0.0, 0.7)))
    p = plant.spec.params
    alpha = math.atan2(p.kt, p.arm * p.kf)
    omega = math.sqrt(p.mass * p.g / (3.0 * p.kf * math.cos(alpha)))
    plant.advance([omega] * 3 + [alpha] * 3, 3000)
    np.testing.assert_allclose(plant.x[:12], [0.0] * 6 + [0.0, 0.0, 0.7, 1.0, 2.0, 3.0], atol=1e-9)


def test_free_fall_from_rest_is_the_closed_form_parabola() -> None:
    """Motors stopped from the start (speed 0, setpoint 0), tilted body at rest: the earth
    velocity is exactly -g t down and the drop g t^2 / 2 (RK4 is exact on a quadratic)."""
    spec = vehicle_spec("trirotor")
    plant = Plant(PlantConfig(initial_position=(0.0, 0.0, 20.0), initial_attitude=(0.3, -0.2, 1.0)))
    plant.x[12:18] = [0.0] * 6
    plant.advance([0.0] * 6, 1500)  # 1.5 s
    t, g = plant.time_s, spec.params.g
    y = plant.observe()
    np.testing.assert_allclose(y[9:12], [0.0, 0.0, -g * t], atol=1e-12)
    np.testing.assert_allclose(y[6:9], [0.0, 0.0, 20.0 - 0.5 * g * t * t], atol=1e-10)
    np.testing.assert_allclose(y[0:6], [0.3, -0.2, 1.0, 0.0, 0.0, 0.0], atol=1e-15)


def test_the_model_runs_with_numba_disabled_to_the_same_bits() -> None:
    """NUMBA_DISABLE_JIT=1: the plant runs the source as plain Python; 0.2 s of a disturbed,
    uncertain flight ends in the same state as the compiled plant's."""
    code = (
        "from sitl_plant.plant import Plant, PlantConfig;"
        "from sitl_plant.uncertainty import DisturbanceSpec, UncertaintySpec;"
        "p = Plant(PlantConfig(uncertainty=UncertaintySpec.paper('trirotor'),"
        " disturbance=DisturbanceSpec((0.1,) * 6, hold_s=0.05, relative=True), seed=2));"
        "u = [v * 1.02 for v in p.spec.u_trim];"
        "p.advance(u, 200); print(repr(p.x + p.x_filter))"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        check=True,
        timeout=120,
        capture_output=True,
        text=True,
    ).stdout
    p = Plant(
        PlantConfig(
            uncertainty=UncertaintySpec.paper("trirotor"),
            disturbance=DisturbanceSpec((0.1,) * 6, hold_s=0.05, relative=True),
            seed=2,
        )
    )
    p.advance([v * 1.02 for v in p.spec.u_trim], 200)
    assert out.strip() == repr(p.x + p.x_filter)
