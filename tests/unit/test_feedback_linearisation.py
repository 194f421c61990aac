"""The tri-rotor feedback-linearisation law makes every output's third derivative equal nu.

The check is independent of the code under test: the nominal model is written
again in tests/utils/trirotor_reference.py from docs/method.md (rotation matrices built from elementary
rotations, Euler rates from the inverse of the rate map), integrated with a
high-accuracy RK method forwards and backwards from the state, and ``y'''(0)``
is taken by a central finite difference of the simulated outputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from companion.vehicles import trirotor as tr
from tests.utils import trirotor_reference as ref

_third_derivative = ref.third_derivative


def test_reference_model_agrees_with_the_contract_allocation():
    """Sanity of the independent model: at hover trim it is in equilibrium."""
    w, a = ref.hover()
    x = np.zeros(18)
    x[12:15] = w
    x[15:18] = a
    xd = ref.rhs(0, x, np.concatenate([[w] * 3, [a] * 3]))
    assert np.max(np.abs(xd)) < 1e-9
    assert w == pytest.approx(522.6, abs=0.1) and a == pytest.approx(0.06391, abs=1e-5)


def _random_state(rng):
    hover = tr.NOMINAL.hover_actuators()
    x = np.zeros(18)
    x[0:3] = rng.uniform(-1.5, 1.5, 3)
    x[3:6] = rng.uniform(-0.8, 0.8, 3)
    x[6:9] = rng.uniform([-0.4, -0.4, -3.0], [0.4, 0.4, 3.0])
    x[9:12] = rng.uniform(-5, 5, 3)
    x[12:15] = hover[:3] * rng.uniform(0.7, 1.3, 3)
    x[15:18] = rng.uniform(-0.5, 0.5, 3)
    return x


@pytest.mark.parametrize("seed", range(6))
def test_law_makes_every_third_derivative_equal_nu(seed):
    rng = np.random.default_rng(seed)
    x = _random_state(rng)
    nu = rng.uniform(-3, 3, 6)
    res = tr.feedback_linearise(x, nu)
    assert not res.floored
    y3 = _third_derivative(x, res.u_a)
    assert np.max(np.abs(y3 - nu)) < 1e-3, (y3, nu)


def test_hover_needs_hover_setpoints():
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    res = tr.feedback_linearise(x, np.zeros(6))
    np.testing.assert_allclose(res.u_a, tr.NOMINAL.hover_actuators(), atol=1e-6)


def test_motor_speed_near_zero_is_floored_not_singular():
    x = np.zeros(18)
    x[12:15] = [0.0, 3.0, 520.0]
    x[15:18] = 0.06
    res = tr.feedback_linearise(x, np.ones(6))
    assert res.floored
    assert np.all(np.isfinite(res.u_a))
    # the floor is what enters J: same beta as with the speeds raised to the floor
    x_f = x.copy()
    x_f[12:15] = np.maximum(x_f[12:15], tr.FLConfig().motor_floor)
    beta_f, _, _ = tr.output_derivative_terms(x_f, tr.NOMINAL, 0.0)
    np.testing.assert_allclose(res.beta, beta_f)


@pytest.mark.parametrize("angle_index, value", [(6, 1.25), (7, -1.3), (7, math.pi / 2)])
def test_beyond_the_tilt_bound_the_law_refuses(angle_index, value):
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    x[angle_index] = value
    with pytest.raises(tr.FeedbackLinearisationError, match="tilt"):
        tr.feedback_linearise(x, np.zeros(6))


def test_non_finite_state_refused():
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    x[3] = np.nan
    with pytest.raises(tr.FeedbackLinearisationError, match="non-finite"):
        tr.feedback_linearise(x, np.zeros(6))


def test_actuator_estimate_is_the_exact_first_order_response():
    xa = np.array([100.0, 200, 300, 0.1, -0.2, 0.3])
    u = np.array([500.0, 500, 500, 0.0, 0.0, 0.0])
    dt = 0.004
    sol = solve_ivp(
        lambda t, z: ref.rhs(t, np.concatenate([np.zeros(12), z]), u)[12:],
        (0, dt),
        xa,
        rtol=1e-12,
        atol=1e-12,
    )
    e, gain = tr.actuator_discretisation(tr.NOMINAL, dt)
    np.testing.assert_allclose(e * xa + gain * u, sol.y[:, -1], rtol=1e-9, atol=1e-9)
