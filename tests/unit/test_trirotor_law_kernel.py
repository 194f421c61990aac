"""The tri-rotor law (one source, :mod:`companion.vehicles.trirotor_kernel`) against independent references.

References: the law's defining property, ``y''' = beta u_a + drift``, checked by
finite differences of an independent model (:mod:`tests.utils.trirotor_reference`);
``numpy.linalg.svd`` / ``numpy.linalg.solve`` (LAPACK) for the conditioning check
and the 6x6 solve; the numpy form of the clamping and the actuator estimate; and
the same functions run interpreted (``.py_func``) against their compiled form.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from companion.vehicles import trirotor as tr
from companion.vehicles import trirotor_kernel as plain
from tests.utils import trirotor_reference as ref

tk = tr.compiled_law()  # the kernels of trirotor_kernel, compiled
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


def _moderate_state(rng: np.random.Generator) -> np.ndarray:
    """A state where the law is exact (no floored speed), tilts up to 0.5 rad."""
    hover = tr.NOMINAL.hover_actuators()
    x = np.zeros(18)
    x[0:3] = rng.uniform(-2, 2, 3)
    x[3:6] = rng.uniform(-1, 1, 3)
    x[6:9] = rng.uniform([-0.5, -0.5, -math.pi], [0.5, 0.5, math.pi])
    x[9:12] = rng.uniform(-10, 10, 3)
    x[12:15] = hover[:3] * rng.uniform(0.6, 1.4, 3)
    x[15:18] = rng.uniform(-0.5, 0.5, 3)
    return x


@pytest.mark.parametrize("seed", range(4))
def test_derivative_terms_are_the_models_third_derivative(seed):
    """``y''' = beta u_a + drift``: against finite differences of an independent model.

    ``y'''`` is affine in ``u_a`` (the setpoints enter only the actuator rates), so
    ``drift`` is ``y'''`` at ``u_a = 0`` and column ``j`` of ``beta`` is the change of
    ``y'''`` per unit of ``u_a[j]`` (measured over a step of 100 rad/s or 0.2 rad).
    """
    rng = np.random.default_rng(100 + seed)
    x = _moderate_state(rng)
    beta, drift, floored = tr.output_derivative_terms(x, tr.NOMINAL, 100.0)
    assert not floored
    y3_zero = ref.third_derivative(x, np.zeros(6))
    assert np.max(np.abs(y3_zero - drift)) < 1e-3 * max(1.0, np.max(np.abs(drift)))
    for j, step in enumerate([100.0] * 3 + [0.2] * 3):
        u = np.zeros(6)
        u[j] = step
        column = (ref.third_derivative(x, u) - y3_zero) / step
        scale = np.max(np.abs(beta[:, j]))
        assert np.max(np.abs(column - beta[:, j])) < 3e-4 * scale, (j, column, beta[:, j])


def test_interpreted_law_is_the_compiled_law():
    """The one source run two ways: plain Python (the module) and compiled agree."""
    for name in ("derivative_terms", "feedback_linearise", "actuate", "state_vector"):
        fn = getattr(tk, name)  # a dispatcher; with NUMBA_DISABLE_JIT=1 numba returns the twin
        assert getattr(fn, "py_func", fn).__code__ is getattr(plain, name).__code__
    rng = np.random.default_rng(1)
    n_floored = 0
    for _ in range(100):
        x = _random_state(rng)
        nu = rng.uniform(-5, 5, 6)
        beta, drift = np.empty((6, 6)), np.empty(6)
        beta_py, drift_py = np.empty((6, 6)), np.empty(6)
        floored = tk.derivative_terms(x, K, 100.0, beta, drift)
        assert plain.derivative_terms(x, K, 100.0, beta_py, drift_py) == floored
        n_floored += floored
        for i in range(6):  # row by row: angle rows and position rows differ in scale
            assert _rel(beta_py[i], beta[i]) < 1e-13
        assert _rel(drift_py, drift) < 1e-13
        out = [np.empty((6, 6)), np.empty(6), np.empty(6), np.empty(6)]
        out_py = [np.empty((6, 6)), np.empty(6), np.empty(6), np.empty(6)]
        args = (x, nu, K, CFG.motor_floor, CFG.max_tilt, CFG.max_cond)
        status = tk.feedback_linearise(*args, *out)
        assert plain.feedback_linearise(*args, *out_py) == status
        if status[0] == tk.OK:
            assert _rel(out_py[3], out[3]) < 1e-12
    assert 10 < n_floored < 90  # both branches of the motor floor


def test_the_design_path_runs_the_law_without_numba():
    """Loading a tri-rotor vehicle (its hover beta) runs the plain law: numba stays unimported."""
    code = "\n".join(
        [
            "import sys",
            "from companion.vehicles.profile import hover_beta, load_profile",
            "profile = load_profile('trirotor')",
            "assert abs(hover_beta(profile.params)).max() > 0",
            "assert 'numba' not in sys.modules, 'numba imported'",
        ]
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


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
        np.testing.assert_allclose(x[0:3], ref.rotation(eta).T @ vel, rtol=1e-13, atol=1e-14)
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
        np.testing.assert_allclose(xa_next, ref.actuator_step(x[12:18], ref_cmd, 0.004), rtol=1e-12)
    assert 20 < n_sat < 190
