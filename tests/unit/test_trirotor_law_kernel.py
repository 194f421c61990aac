"""The compiled tri-rotor law agrees with the readable float algebra and numpy's LAPACK.

References: :func:`companion.vehicles.trirotor.output_derivative_terms` (the chain
rule on plain floats, itself checked against an independent model by finite
differences in test_feedback_linearisation.py), ``numpy.linalg.svd`` /
``numpy.linalg.solve`` (LAPACK) for the conditioning check and the 6x6 solve,
and the numpy form of the clamping and the actuator estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.vehicles import trirotor as tr
from companion.vehicles import trirotor_kernel as tk

K = tk.model_constants(tr.NOMINAL)
CFG = tr.FLConfig()


def _random_state(rng: np.random.Generator) -> np.ndarray:
    """Wide random states; motor speeds from 0 (floored) to above hover."""
    x = np.zeros(18)
    x[0:3] = rng.uniform(-3, 3, 3)
    x[3:6] = rng.uniform(-2, 2, 3)
    x[6:9] = rng.uniform([-1.1, -1.1, -math.pi], [1.1, 1.1, math.pi])
    x[9:12] = rng.uniform(-20, 20, 3)
    x[12:15] = rng.uniform(0.0, 900.0, 3)
    x[15:18] = rng.uniform(-0.6, 0.6, 3)
    return x


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest entry error relative to the reference's largest entry."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_derivative_terms_match_the_float_algebra_on_random_states():
    rng = np.random.default_rng(1)
    n_floored = 0
    for _ in range(400):
        x = _random_state(rng)
        beta_ref, drift_ref, floored_ref = tr.output_derivative_terms(x, tr.NOMINAL, 100.0)
        beta, drift = np.empty((6, 6)), np.empty(6)
        floored = tk.derivative_terms(x, K, 100.0, beta, drift)
        assert floored == floored_ref
        n_floored += floored
        for i in range(6):  # row by row: angle rows and position rows differ in scale
            assert _rel(beta[i], beta_ref[i]) < 1e-12
        assert _rel(drift, drift_ref) < 1e-12
    assert 50 < n_floored < 350  # both branches exercised


def test_singular_values_match_lapack_including_ill_conditioned():
    rng = np.random.default_rng(2)
    for cond in (1.0, 1e3, 1e8, 1e12):
        for _ in range(20):
            q1, _ = np.linalg.qr(rng.standard_normal((6, 6)))
            q2, _ = np.linalg.qr(rng.standard_normal((6, 6)))
            s = np.logspace(0, -math.log10(cond), 6)
            a = q1 @ np.diag(s) @ q2.T
            sv = np.empty(6)
            tk.singular_values(a, sv)
            ref = np.linalg.svd(a, compute_uv=False)
            np.testing.assert_allclose(sv, ref, rtol=1e-9 * max(1.0, cond * 1e-6))
            np.testing.assert_allclose(sv, s, rtol=1e-3)  # the constructed spectrum


def test_solve_matches_lapack_and_reports_a_zero_pivot():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.standard_normal((6, 6))
        b = rng.standard_normal(6)
        out = np.empty(6)
        assert tk.solve(a, b, out)
        np.testing.assert_allclose(out, np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)
    singular = np.ones((6, 6))
    assert not tk.solve(singular, np.ones(6), np.empty(6))


def test_condition_bound_brackets_the_condition_number():
    rng = np.random.default_rng(7)
    for _ in range(100):
        a = rng.standard_normal((6, 6)) @ np.diag(np.logspace(0, rng.uniform(0, 9), 6))
        lu, piv = np.empty((6, 6)), np.empty(6, dtype=np.int64)
        assert tk.lu_factor(a, lu, piv)
        cond = np.linalg.cond(a)
        bound = tk.condition_bound(a, lu, piv)
        assert cond * (1 - 1e-9) <= bound <= 6.0 * cond * (1 + 1e-9)


def test_law_matches_lapack_on_random_states():
    rng = np.random.default_rng(4)
    for _ in range(300):
        x = _random_state(rng)
        nu = rng.uniform(-5, 5, 6)
        beta_ref, drift_ref, floored_ref = tr.output_derivative_terms(x, tr.NOMINAL, 100.0)
        u_ref = np.linalg.solve(beta_ref, nu - drift_ref)
        res = tr.feedback_linearise(x, nu)
        assert res.floored == floored_ref
        assert _rel(res.u_a, u_ref) < 1e-12
        # the solution solves the reference system
        assert _rel(beta_ref @ res.u_a + drift_ref, nu) < 1e-11


@pytest.mark.parametrize(
    "change, match",
    [
        ({3: math.nan}, "non-finite state or virtual input"),
        ({12: math.inf}, "non-finite state or virtual input"),
        ({6: 1.25}, r"tilt \(roll 1.250, pitch 0.000 rad\) beyond the law's bound 1.2 rad"),
        ({7: -1.3}, r"tilt \(roll 0.000, pitch -1.300 rad\) beyond the law's bound 1.2 rad"),
    ],
)
def test_refusals_keep_their_messages(change, match):
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    for i, v in change.items():
        x[i] = v
    with pytest.raises(tr.FeedbackLinearisationError, match=match):
        tr.feedback_linearise(x, np.zeros(6))


def test_non_finite_virtual_input_refused():
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    with pytest.raises(tr.FeedbackLinearisationError, match="non-finite state or virtual input"):
        tr.feedback_linearise(x, np.array([0, 0, 0, 0, math.inf, 0.0]))


def test_ill_conditioned_beta_names_its_singular_values():
    x = np.zeros(18)
    x[12:18] = tr.NOMINAL.hover_actuators()
    sv = np.linalg.svd(tr.output_derivative_terms(x, tr.NOMINAL, 100.0)[0], compute_uv=False)
    cfg = tr.FLConfig(max_cond=0.5 * sv[0] / sv[-1])
    with pytest.raises(tr.FeedbackLinearisationError) as err:
        tr.feedback_linearise(x, np.zeros(6), cfg=cfg)
    assert str(err.value) == f"beta ill-conditioned (singular values {sv[0]:.3g} .. {sv[-1]:.3g})"
    # at the reference's own condition number the law accepts
    tr.feedback_linearise(x, np.zeros(6), cfg=tr.FLConfig(max_cond=1.001 * sv[0] / sv[-1]))


def test_state_vector_is_the_body_velocity_and_the_frame():
    rng = np.random.default_rng(5)
    for _ in range(50):
        att = rng.uniform([-1, -1, -3], [1, 1, 3])
        rates, pos, vel = rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(3)
        xa = rng.uniform(0, 800, 6)
        yaw = att[2] + 2 * math.pi
        x = np.empty(18)
        tk.state_vector(att, rates, pos, vel, xa, yaw, x)
        eta = np.array([att[0], att[1], yaw])
        np.testing.assert_allclose(x[0:3], tr.rotation(eta).T @ vel, rtol=1e-13, atol=1e-14)
        np.testing.assert_array_equal(x[3:], np.concatenate([rates, eta, pos, xa]))


def test_actuate_clamps_and_reports_what_the_clamp_achieves():
    p = tr.NOMINAL
    e, gain = tr.actuator_discretisation(p, 0.004)
    rng = np.random.default_rng(6)
    n_sat = 0
    for _ in range(200):
        x = _random_state(rng)
        x[12:15] = rng.uniform(300, 800, 3)
        nu = rng.uniform(-200, 200, 6)
        ws, out, sat = np.zeros((9, 6)), np.empty((3, 6)), np.empty(6, dtype=bool)
        status, _ = tk.actuate(x, nu, K, 100.0, 1.2, 1e8, p.lower, p.upper, e, gain, ws, out, sat)
        assert status == tk.OK
        cmd, nu_ach, xa_next = out
        beta, drift, _ = tr.output_derivative_terms(x, p, 100.0)
        u = np.linalg.solve(beta, nu - drift)
        ref_cmd = np.clip(u, p.lower, p.upper)
        assert _rel(cmd, ref_cmd) < 1e-12
        np.testing.assert_array_equal(sat, ref_cmd != u)
        n_sat += sat.any()
        ref_ach = beta @ ref_cmd + drift if sat.any() else nu
        assert _rel(nu_ach, ref_ach) < 1e-12
        np.testing.assert_allclose(
            xa_next, tr.actuator_estimate_step(x[12:18], ref_cmd, 0.004, p), rtol=1e-12
        )
    assert 20 < n_sat < 190
