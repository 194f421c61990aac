"""The control step: deviation coordinates, anti-windup, saturation counting, normalisation."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from companion.design.discretise import discretise
from companion.runtime.controller import FfFbCore, QuadrotorLaw, TriRotorLaw, antiwindup_gain_matrix
from companion.runtime.link import StateFrame
from companion.vehicles import trirotor as tr
from companion.vehicles.profile import load_profile

DT = 1 / 250
QUAD = load_profile("quadrotor")
TRI = load_profile("trirotor")


def _pi_core(kappa: float, p: int = 3, m: int = 4) -> FfFbCore:
    """Stub controller: u = mix * (2 e + integral(e)), e = r - y, and a unit nominal model."""
    e_to_u = control.tf([2.0, 1.0], [1.0, 0.0])  # PI
    pi = control.ss(e_to_u)
    blocks = control.append(*([pi] * p))
    mix = np.zeros((m, p))
    mix[:p, :p] = np.eye(p)
    ctrl = control.ss(
        blocks.A,
        np.hstack([blocks.B, -blocks.B]),
        mix @ blocks.C,
        np.hstack([mix @ blocks.D, -mix @ blocks.D]),
    )
    nominal = control.ss(np.zeros((0, 0)), np.zeros((0, p)), np.zeros((p, 0)), np.eye(p))
    return FfFbCore(discretise(ctrl, DT), discretise(nominal, DT), kappa)


def _trainer_frame(att):
    return StateFrame(
        0, np.array(att, float), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), 0.0
    )


@pytest.mark.parametrize("kappa", [1.0, 0.0])
def test_antiwindup_keeps_the_integrator_near_the_limit(kappa):
    law = QuadrotorLaw(_pi_core(kappa), QUAD)
    law.reset(_trainer_frame([0, 0, 0]))
    r = np.array([100.0, 0.0, 0.0])  # needs far more than 24 V for ever
    for _ in range(2500):  # 10 s
        res = law.step(r, _trainer_frame([0, 0, 0]))
    assert res.saturated[0] and res.command[0] == 24.0
    u_unclamped = res.virtual[0]
    if kappa > 0:
        # the controller output is pulled back to what the actuator can do
        assert abs(u_unclamped - 24.0) < 0.5 * 24.0
    else:
        # without anti-windup the integral has wound up to ~ 100 * 10 s
        assert u_unclamped > 900.0


def test_antiwindup_unwinds_fast_after_saturation():
    """After a saturating phase the error changes sign: with anti-windup the command follows at once."""
    out = {}
    for kappa in (1.0, 0.0):
        law = QuadrotorLaw(_pi_core(kappa), QUAD)
        law.reset(_trainer_frame([0, 0, 0]))
        for _ in range(1000):
            law.step(np.array([100.0, 0, 0]), _trainer_frame([0, 0, 0]))
        steps = 0
        while (
            law.step(np.array([-1.0, 0, 0]), _trainer_frame([0, 0, 0])).command[0] > 0
            and steps < 5000
        ):
            steps += 1
        out[kappa] = steps
    assert out[1.0] < 10 < out[0.0]


def test_no_saturation_no_correction():
    core = _pi_core(1.0)
    ref = _pi_core(0.0)
    for c in (core, ref):
        c.reset(np.zeros(3))
    for k in range(100):
        r = np.array([0.01 * math.sin(k * DT), 0, 0])
        u1 = core.compute(r, np.zeros(3))
        core.commit(u1, u1)
        u2 = ref.compute(r, np.zeros(3))
        ref.commit(u2, u2)
    np.testing.assert_allclose(core.controller.x, ref.controller.x)


def test_deviation_coordinates_make_the_start_an_equilibrium():
    law = QuadrotorLaw(_pi_core(1.0), QUAD)
    start = _trainer_frame([0.05, -0.02, 1.0])
    law.reset(start)
    res = law.step(np.array([0.05, -0.02, 1.0]), start)
    np.testing.assert_allclose(res.command, 0.0, atol=1e-12)


def test_yaw_is_unwrapped_to_the_reference():
    law = QuadrotorLaw(_pi_core(1.0), QUAD)
    law.reset(_trainer_frame([0, 0, 0]))
    res = law.step(np.array([0, 0, math.pi - 0.01]), _trainer_frame([0, 0, -math.pi + 0.01]))
    assert res.output[2] == pytest.approx(math.pi + 0.01)


def test_unstable_antiwindup_gain_is_refused():
    core = _pi_core(0.0)
    with pytest.raises(ValueError, match="unstable"):
        antiwindup_gain_matrix(core.controller, 1e6)


def test_trirotor_normalisation_and_estimate_fallback():
    core = _pi_core(0.0, p=6, m=6)
    law = TriRotorLaw(core, DT, TRI)
    hover = tr.NOMINAL.hover_actuators()
    n = law.normalise(hover)
    np.testing.assert_allclose(n[:3], hover[:3] / (1e4 * 2 * math.pi / 60))
    np.testing.assert_allclose(n[3:], hover[3:] / (math.pi / 2))
    f = StateFrame(0, np.zeros(3), np.zeros(3), np.array([0, 0, 1.0]), np.zeros(3), None, 0.0)
    x = law.full_state(f)
    np.testing.assert_allclose(x[12:], hover)  # no actuator message: the estimate (starts at trim)
    assert law.used_estimate_steps == 1
    f.velocity = np.array([1.0, 0, 0])
    f.attitude = np.array([0, 0, math.pi / 2])  # heading west: earth north is body -y
    np.testing.assert_allclose(law.full_state(f)[:3], [0, -1.0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="actuator source"):
        TriRotorLaw(core, DT, TRI, actuator_source="guess")


def test_a_reset_trirotor_law_without_measured_actuators_answers_as_a_new_one():
    """An autopilot's frames carry no actuator states: after a restart (a rebooted autopilot,
    a restarted plant) the law's actuator estimate must not keep the commands of the
    flight before it, which the restarted vehicle never applied."""
    law = TriRotorLaw(_pi_core(0.0, p=6, m=6), DT, TRI)
    fresh = TriRotorLaw(_pi_core(0.0, p=6, m=6), DT, TRI)

    def frame(z: float, roll: float = 0.0) -> StateFrame:
        return StateFrame(
            0, np.array([roll, 0, 0]), np.zeros(3), np.array([0, 0, z]), np.zeros(3), None, 0.0
        )

    climb = np.array([0.1, -0.05, 0.0, 0.3, 0.2, 2.0])
    for _ in range(50):  # a flight that drives the estimate away from the trim
        law.step(climb, frame(1.0, roll=0.05))
    assert not np.allclose(law.xa_estimate, tr.NOMINAL.hover_actuators(), rtol=1e-3)

    ground = frame(0.0)
    law.reset(ground)
    fresh.reset(ground)
    hold = np.array([0, 0, 0, 0, 0, 0.0])
    for _ in range(3):
        a, b = law.step(hold, ground), fresh.step(hold, ground)
        np.testing.assert_array_equal(a.command, b.command)
        np.testing.assert_array_equal(a.nominal, b.nominal)
    np.testing.assert_array_equal(law.xa_estimate, fresh.xa_estimate)
