"""The plant around the dynamics: uncertainty filters, disturbances, noise, saturation, crash."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from sitl_plant.dynamics.trirotor import hover_trim, initial_state, nominal_params, rhs
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import (
    NOISE_BLOCK,
    DisturbanceSpec,
    SensorNoise,
    SensorNoiseSpec,
    UncertaintySpec,
    parse_uncertainty,
    rng_streams,
)
from sitl_plant.vehicles import failsafe_setpoints, vehicle_spec


def test_delta_from_a_b_has_expected_dc_gain_and_poles() -> None:
    a, b = 0.4, 0.7
    spec = UncertaintySpec.from_ab(a, b)
    assert spec.dc_gain == pytest.approx(((a + b) / b) ** 2)
    np.testing.assert_allclose(np.roots(spec.den), [-b, -b], atol=1e-6)
    np.testing.assert_allclose(np.roots(spec.num), [-(a + b), -(a + b)], atol=1e-6)


def test_paper_presets() -> None:
    tri = UncertaintySpec.paper("trirotor")
    assert tri.num == (1.0, 3.504, 3.07) and tri.den == (1.0, 1.1919, 0.9206)
    assert tri.dc_gain == pytest.approx(3.07 / 0.9206)
    quad = UncertaintySpec.paper("quadrotor")
    assert quad.dc_gain == pytest.approx((1.721 / 0.9058) ** 2)
    np.testing.assert_allclose(np.roots(quad.den), [-0.9058, -0.9058], atol=1e-6)
    assert parse_uncertainty("0.4,0.7", "trirotor") == UncertaintySpec.from_ab(0.4, 0.7)
    assert parse_uncertainty("none", "quadrotor") is None
    assert parse_uncertainty("1,3.504,3.07/1,1.1919,0.9206", "quadrotor") == tri


@pytest.mark.parametrize("text", ["abc", "1,2,3", "0.5,-0.5", "1,2/1,-1", "1,2,3/1,1", "nan,1"])
def test_bad_uncertainty_is_a_clear_value_error(text: str) -> None:
    with pytest.raises(ValueError, match="uncertainty|Delta"):
        parse_uncertainty(text, "trirotor")


@pytest.mark.parametrize(
    "spec", [UncertaintySpec.paper("trirotor"), UncertaintySpec.from_ab(0.5, 2.0)]
)
def test_discrete_filter_matches_continuous_step_response(spec: UncertaintySpec) -> None:
    """The trainer's Delta^2 on a voltage step (a pure yaw torque: no singularity) against
    scipy's continuous step response: the zero-order hold is exact at the steps."""
    dt = 1e-3
    plant = Plant(PlantConfig(vehicle="quadrotor", uncertainty=spec))
    u = [1.0, -2.0, 1.0, -2.0]
    out = []
    for _ in range(3000):
        plant.step(u)
        out.append(plant.u_applied)
    t = np.arange(3000) * dt
    _, y_ref = signal.step((list(spec.num), list(spec.den)), T=t)
    out_a = np.array(out)
    np.testing.assert_allclose(out_a[:, 0], y_ref, atol=1e-6)  # ZOH is exact for a step
    np.testing.assert_allclose(out_a[:, 1], -2 * y_ref, atol=2e-6)
    np.testing.assert_array_equal(out_a[:, 2:], out_a[:, :2])  # channels filtered alike
    assert out_a[0, 0] == pytest.approx(1.0)  # biproper: instantaneous gain 1
    plant.advance(u, 20000)  # 20 more seconds: settled at Delta^2(0)
    assert plant.u_applied[0] == pytest.approx(spec.dc_gain, rel=1e-4)
    assert plant.u_applied[1] == pytest.approx(-2 * spec.dc_gain, rel=1e-4)


@pytest.mark.parametrize(
    "spec",
    [
        UncertaintySpec.paper("trirotor"),
        UncertaintySpec.from_ab(0.3, 0.8),
        UncertaintySpec((3.0, 1.0), (2.0, 6.0, 4.0, 1.0)),
    ],
)  # strictly proper, den not monic
def test_companion_form_realises_the_transfer_function(spec: UncertaintySpec) -> None:
    form = spec.companion_form()
    n = form.order
    a = np.zeros((n, n))
    a[0, :] = -np.array(form.a)
    a[1:, :-1] = np.eye(n - 1)
    b = np.eye(n)[:, 0]
    for w in (0.0, 0.1, 1.0, 7.0, 100.0):
        s = 1j * w
        h = np.array(form.c) @ np.linalg.solve(s * np.eye(n) - a, b) + form.d
        assert h == pytest.approx(np.polyval(spec.num, s) / np.polyval(spec.den, s), rel=1e-12)


def test_trainer_uncertainty_acts_on_the_trim_relative_voltages() -> None:
    plant = Plant(PlantConfig(vehicle="quadrotor", uncertainty=UncertaintySpec.paper("quadrotor")))
    for _ in range(50):
        plant.step([0.0] * 4)
        assert plant.u_applied == [0.0] * 4
    dv = 0.5
    plant.advance([dv, 0.0, -dv, 0.0], 20000)  # 20 s: settled
    u = plant.u_applied
    assert u[0] == pytest.approx(dv * (1.721 / 0.9058) ** 2, rel=1e-3)
    assert u[2] == pytest.approx(-dv * (1.721 / 0.9058) ** 2, rel=1e-3)


def test_trirotor_uncertainty_keeps_setpoints_and_hover() -> None:
    cfg = PlantConfig(
        vehicle="trirotor",
        uncertainty=UncertaintySpec.paper("trirotor"),
        initial_position=(1.0, 2.0, 3.0),
    )
    plant = Plant(cfg)
    u = [s + 10.0 for s in plant.spec.u_trim[:3]] + [s + 0.1 for s in plant.spec.u_trim[3:]]
    plant.step(u)
    assert plant.u_applied == u  # the setpoints pass unfiltered: Delta^2 acts on rho
    plant = Plant(cfg)
    for _ in range(2000):
        plant.step(plant.spec.u_trim)
    np.testing.assert_allclose(plant.observe(), [0.0] * 6 + [1.0, 2.0, 3.0] + [0.0] * 3, atol=1e-9)


def _climb_and_yaw(
    uncertainty: UncertaintySpec | None, dw: float, da: float, seconds: float, rate: int
):
    """Hover trim, then all motor setpoints + dw (rad/s) and all servo setpoints + da (rad):
    symmetric, so the body only climbs and yaws. Returns times (s), the vertical and yaw
    accelerations by central differences of the published rates (m/s^2, rad/s^2), the plant."""
    plant = Plant(PlantConfig(vehicle="trirotor", physics_rate_hz=rate, uncertainty=uncertainty))
    u = [s + dw for s in plant.spec.u_trim[:3]] + [s + da for s in plant.spec.u_trim[3:]]
    ys = [plant.observe()]
    for _ in range(round(seconds * rate)):
        plant.step(u)
        ys.append(plant.observe())
    ys = np.array(ys)
    h = 1.0 / rate
    acc_z = (ys[2:, 11] - ys[:-2, 11]) / (2 * h)
    acc_yaw = (ys[2:, 5] - ys[:-2, 5]) / (2 * h)
    return np.arange(1, len(ys) - 1) * h, acc_z, acc_yaw, plant


@pytest.mark.slow
def test_trirotor_uncertainty_acts_on_the_thrust_vector() -> None:
    """Delta^2 on rho = (w^2 sin a, w^2 cos a): for a constant small setpoint step the
    steady-state force and torque deviations are Delta^2(0) = 3.07/0.9206 times the
    nominal ones, the transient is Delta^2 applied to the nominal deviation, and the
    actuator states are the nominal ones (first order, unit DC gain)."""
    spec = UncertaintySpec.paper("trirotor")
    dw, da, seconds, rate = 2.0, 0.01, 20.0, 500
    t, az0, ayaw0, nominal = _climb_and_yaw(None, dw, da, seconds, rate)
    _, az, ayaw, uncertain = _climb_and_yaw(spec, dw, da, seconds, rate)
    # independent reference (docs/method.md section 5, docs/CONTRACTS.md parameters)
    kf, mass, arm, kt, izz = 1.8e-5, 1.5, 0.25, 2.88e-7, 0.035
    w0, a0 = nominal.spec.u_trim[0], nominal.spec.u_trim[3]

    def deviations(w: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertical and yaw acceleration deviations from hover for three equal rotors."""
        dsin = w**2 * np.sin(a) - w0**2 * math.sin(a0)
        dcos = w**2 * np.cos(a) - w0**2 * math.cos(a0)
        return kf / mass * 3 * dcos, 3 * (arm * kf * dsin - kt * dcos) / izz

    w_t, a_t = w0 + dw * (1 - np.exp(-20 * t)), a0 + da * (1 - np.exp(-50 * t))
    dz_nom, dyaw_nom = deviations(w_t, a_t)
    dz_end, dyaw_end = deviations(np.array(w0 + dw), np.array(a0 + da))
    assert abs(dz_end) > 0.05 and abs(dyaw_end) > 0.1  # both channels are excited
    settled = t >= 0.2  # past the central-difference error of the fast actuator modes
    # nominal plant: the analytic rho (gravity cancels at hover trim, level attitude)
    np.testing.assert_allclose(az0[settled], dz_nom[settled], atol=1e-5 * abs(dz_end))
    np.testing.assert_allclose(ayaw0[settled], dyaw_nom[settled], atol=1e-5 * abs(dyaw_end))
    # steady state: Delta^2(0) times the nominal deviation
    dc = 3.07 / 0.9206
    assert az[-1] == pytest.approx(dc * dz_end, rel=1e-4)
    assert ayaw[-1] == pytest.approx(dc * dyaw_end, rel=1e-4)
    # the transient: Delta^2 applied to the nominal deviation (scipy's lsim as the reference)
    tf = signal.lti(list(spec.num), list(spec.den))
    for acc, nominal_dev, scale in ((az, dz_nom, dz_end), (ayaw, dyaw_nom, dyaw_end)):
        _, ref, _ = signal.lsim(tf, nominal_dev, t)
        np.testing.assert_allclose(acc[settled], ref[settled], atol=1e-4 * abs(dc * scale))
    # the actuator states (FFB_ACTUATOR_STATE) are the true, nominal ones
    assert uncertain.actuator_values() == pytest.approx(nominal.actuator_values(), rel=1e-13)
    assert uncertain.actuator_values() == pytest.approx([w0 + dw] * 3 + [a0 + da] * 3, rel=1e-12)


def test_trirotor_thrust_uncertainty_of_any_order() -> None:
    """The paper's Delta^2 times (s + 1)/(s + 1), a third-order realisation of the same
    filter, gives the same flight as the second-order one."""
    paper = UncertaintySpec.paper("trirotor")
    third = UncertaintySpec(
        tuple(np.polymul(paper.num, [1.0, 1.0])), tuple(np.polymul(paper.den, [1.0, 1.0]))
    )
    t, az2, ayaw2, p2 = _climb_and_yaw(paper, 2.0, 0.01, 3.0, 500)
    _, az3, ayaw3, p3 = _climb_and_yaw(third, 2.0, 0.01, 3.0, 500)
    assert len(p3.x_filter) == 18 and len(p2.x_filter) == 12
    np.testing.assert_allclose(az3, az2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ayaw3, ayaw2, rtol=1e-9, atol=1e-12)


def test_disturbance_bounded_piecewise_constant_and_seeded() -> None:
    spec = vehicle_spec("quadrotor")
    cfg = PlantConfig(
        vehicle="quadrotor", disturbance=DisturbanceSpec(spec.paper_disturbance, hold_s=0.5), seed=7
    )
    seq = []
    plant = Plant(cfg)
    for _ in range(3000):
        plant.step([0.0] * 4)
        seq.append(plant.u_applied)
    seq = np.array(seq)
    assert np.all(np.abs(seq) <= 1.0) and np.max(np.abs(seq)) > 0.3
    assert np.all(seq[0:500] == seq[0]) and np.any(seq[500] != seq[499])  # redrawn every 0.5 s
    assert len(np.unique(seq[:, 0])) == 6
    again = Plant(cfg)
    again.step([0.0] * 4)
    np.testing.assert_array_equal(again.u_applied, seq[0])
    other = Plant(PlantConfig(vehicle="quadrotor", disturbance=cfg.disturbance, seed=8))
    other.step([0.0] * 4)
    assert other.u_applied != list(seq[0])


def test_trirotor_paper_disturbance_scales_rho_about_trim_by_ten_percent() -> None:
    """The tri-rotor's disturbance is rho_trim + (1 + d)(rho - rho_trim), |d| <= 0.1, redrawn every hold_s;
    the setpoints and the published actuator states are untouched."""
    spec = vehicle_spec("trirotor")
    assert spec.paper_disturbance == (0.1,) * 6 and spec.paper_disturbance_relative
    dist = DisturbanceSpec(spec.paper_disturbance, hold_s=0.5, relative=True)
    plant = Plant(PlantConfig(vehicle="trirotor", disturbance=dist, seed=11))
    u_cmd = list(spec.u_trim)
    gains = []
    for _ in range(3000):  # 3 s at 1 kHz: six 0.5 s segments
        plant.step(u_cmd)
        assert plant.u_applied == u_cmd
        gains.append(list(plant.rho_gain))
    gains = np.array(gains)
    assert np.all(np.abs(gains - 1.0) <= 0.1 + 1e-12)
    assert np.max(np.abs(gains - 1.0)) > 0.05  # not trivially zero
    assert len(np.unique(gains[:, 0])) == 6  # piecewise constant, redrawn every 0.5 s


def test_trirotor_disturbance_reaches_the_rigid_body_as_in_method_eq_15() -> None:
    """Independent check from docs/method.md section 5: z-force row of H_f is (0, 0, 0, 1, 1, 1) and the
    yaw torque is l kf (h1 + h2 + h3) - kt (c1 + c2 + c3); with the motors 10 % above hover speed the
    disturbed rho deviation is scaled per component."""
    p = nominal_params()
    trim = hover_trim(p)
    g = [1.1, 0.95, 1.0, 0.9, 1.05, 1.08]
    x = initial_state(p, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    x[12:15] = [1.1 * trim.omega] * 3
    dx = rhs(x, list(trim.setpoints), p, rho_offsets=[gi - 1.0 for gi in g])
    q0, q = trim.omega**2, (1.1 * trim.omega) ** 2
    h0, c0 = q0 * math.sin(trim.alpha), q0 * math.cos(trim.alpha)
    h = [h0 + gi * (q * math.sin(trim.alpha) - h0) for gi in g[:3]]
    c = [c0 + gi * (q * math.cos(trim.alpha) - c0) for gi in g[3:]]
    assert dx[2] == pytest.approx(-p.g + p.kf / p.mass * sum(c), rel=1e-12)
    tz = p.arm * p.kf * sum(h) - p.kt * sum(c)
    assert dx[5] == pytest.approx(tz / p.inertia[2], rel=1e-12)
    with pytest.raises(ValueError, match="rho_offsets needs 6"):
        rhs(x, list(trim.setpoints), p, rho_offsets=[0.0] * 5)


def test_sensor_noise_only_on_published_state() -> None:
    plant = Plant(
        PlantConfig(vehicle="quadrotor", noise=SensorNoiseSpec(attitude_rad=0.01), seed=3)
    )
    ys = np.array([plant.observe() for _ in range(4000)])
    assert np.std(ys[:, 0]) == pytest.approx(0.01, rel=0.1)
    np.testing.assert_array_equal(ys[:, 3:], 0.0)
    assert plant.x == [0.0] * 6  # the true state is untouched


def test_sensor_noise_blocks_are_one_draw_per_frame_bit_for_bit() -> None:
    """Drawn in blocks, the noise is what one draw of 12 per frame gives, to the bit."""
    spec = SensorNoiseSpec(attitude_rad=0.01, rate_rad_s=0.02, position_m=0.003, velocity_m_s=0.0)
    noise = SensorNoise(spec, rng_streams(7, 2)[1])
    twin = rng_streams(7, 2)[1]
    sigma = np.repeat([0.01, 0.02, 0.003, 0.0], 3)
    y = [0.1 * k - 0.5 for k in range(12)]
    for frame in range(NOISE_BLOCK * 2 + 5):  # across block boundaries
        expected = (np.asarray(y, float) + twin.standard_normal(12) * sigma).tolist()
        assert noise.apply(y) == expected, frame
    with pytest.raises(ValueError, match="needs the published 12-vector, got 11"):
        noise.apply(y[:11])


def test_saturation_clamps_applied_input() -> None:
    plant = Plant(PlantConfig(vehicle="trirotor"))
    plant.step([5000.0, -10.0, 600.0, 3.0, -3.0, 0.1])
    assert plant.saturated
    assert plant.u_applied == [1e4 * 2 * math.pi / 60, 0.0, 600.0, math.pi / 2, -math.pi / 2, 0.1]
    plant.step(list(plant.spec.u_trim))
    assert not plant.saturated
    q = Plant(PlantConfig(vehicle="quadrotor"))
    q.step([30.0, -30.0, 1.0, 0.0])
    assert q.actuator_values() == [24.0, -24.0, 1.0, 0.0]


def test_motor_cut_crashes_on_the_ground_without_nan() -> None:
    plant = Plant(PlantConfig(vehicle="trirotor", initial_position=(0.0, 0.0, 1.0)))
    cut = failsafe_setpoints(plant.spec, 10.0, hold_s=1.0)
    assert cut == (0.0,) * 6
    for _ in range(3000):
        plant.step(cut)
        if plant.crashed:
            break
    assert plant.crashed and "ground" in plant.crash_reason
    # free fall from 1 m takes at least sqrt(2/g) = 0.45 s (longer: the motors spin down)
    assert plant.time_s > math.sqrt(2 / 9.81)
    assert plant.x[11] == 0.0 and all(map(math.isfinite, plant.x))
    frozen = list(plant.x)
    for _ in range(10):
        plant.step(plant.spec.u_trim)
    assert plant.x == frozen


def test_failsafe_holds_trim_then_cuts() -> None:
    spec = vehicle_spec("trirotor")
    assert failsafe_setpoints(spec, 0.5, hold_s=1.0) == spec.u_trim
    assert failsafe_setpoints(spec, 1.5, hold_s=1.0) == (0.0,) * 6
    assert failsafe_setpoints(vehicle_spec("quadrotor"), 0.0, hold_s=1.0) == (0.0,) * 4


def test_non_finite_input_never_reaches_the_state() -> None:
    plant = Plant(PlantConfig(vehicle="trirotor"))
    before = list(plant.x)
    plant.step([math.nan] * 6)
    assert plant.crashed and "diverged" in plant.crash_reason
    assert all(map(math.isfinite, plant.x)) and plant.x[9:12] == before[9:12]


def test_hover_in_trim_stays_put() -> None:
    plant = Plant(PlantConfig(vehicle="trirotor", initial_position=(1.0, 2.0, 3.0)))
    for _ in range(2000):
        plant.step(plant.spec.u_trim)
    np.testing.assert_allclose(plant.observe()[6:9], [1.0, 2.0, 3.0], atol=1e-9)


def test_bad_plant_config() -> None:
    with pytest.raises(ValueError, match="vehicle"):
        PlantConfig(vehicle="hexacopter")
    with pytest.raises(ValueError, match="physics_rate_hz"):
        PlantConfig(physics_rate_hz=0)
    with pytest.raises(ValueError, match="pivot"):
        Plant(PlantConfig(vehicle="quadrotor", initial_position=(0.0, 0.0, 1.0)))
