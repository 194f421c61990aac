"""Tustin-with-prewarping discretisation of continuous controllers."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from companion.design.discretise import DiscreteStateSpace, discretise, discretise_controller

DT = 1 / 250


def _random_stable(rng, n, m, p):
    sys = control.rss(n, p, m, strictly_proper=False)
    return sys


def _freqresp(sys, w):
    return np.array(
        [np.asarray(sys(1j * wi if sys.dt == 0 else np.exp(1j * wi * sys.dt))) for wi in w]
    )


@pytest.mark.parametrize("seed", range(4))
def test_matches_python_control_bilinear_with_prewarp(seed):
    np.random.seed(seed)
    sys = _random_stable(None, 5, 2, 3)
    wp = 30.0
    mine = discretise(sys, DT, prewarp_rad_s=wp).to_statespace()
    ref = control.sample_system(sys, DT, method="bilinear", prewarp_frequency=wp)
    w = np.logspace(-2, math.log10(0.9 * math.pi / DT), 60)
    np.testing.assert_allclose(_freqresp(mine, w), _freqresp(ref, w), rtol=1e-8, atol=1e-10)


def test_exact_at_the_prewarp_frequency_and_at_dc():
    np.random.seed(7)
    sys = control.rss(4, 2, 2)
    wp = 50.0
    d = discretise(sys, DT, prewarp_rad_s=wp).to_statespace()
    for w in (1e-9, wp):
        np.testing.assert_allclose(
            _freqresp(d, [w])[0], _freqresp(sys, [w])[0], rtol=1e-7, atol=1e-9
        )


def test_the_runtime_update_of_the_matrices_is_the_discrete_simulation():
    """The compiled update that flies (one call per step, on the state the class holds)
    against ``scipy.signal.dlsim`` of the same matrices."""
    from scipy.signal import dlsim

    from companion.vehicles.controller_kernel import state_space_step

    np.random.seed(3)
    d = discretise(control.rss(3, 2, 2), DT)
    u = np.random.default_rng(0).normal(size=(50, 2))
    ys = np.empty((50, 2))
    for k in range(50):
        state_space_step(d.A, d.B, d.C, d.D, d.x, u[k], ys[k])
    _, y_ref, x_ref = dlsim((d.A, d.B, d.C, d.D, DT), u)
    np.testing.assert_allclose(ys, y_ref, atol=1e-10)
    np.testing.assert_allclose(d.x, d.A @ x_ref[-1] + d.B @ u[-1], atol=1e-10)
    d.reset()
    assert not d.x.any()


def test_closed_loop_discrete_agrees_with_continuous_within_0p1_db_to_a_tenth_of_nyquist():
    """Illustration-like loop: P = 1/s^2 with a lead controller (continuous stable loop)."""
    P = control.ss(control.tf([1], [1, 0, 0]))
    C = control.ss(control.tf([10.5 * 4, 10.5 * 4 * 0.6], [1, 8]))  # lead, crossover ~ 5 rad/s
    T_c = control.feedback(P * C, 1)
    assert np.all(np.real(T_c.poles()) < 0)
    Cd = discretise_controller(C, DT).to_statespace()
    Pd = control.sample_system(P, DT, method="zoh")
    T_d = control.feedback(Pd * Cd, 1)
    w = np.logspace(-1, math.log10(0.1 * math.pi / DT), 80)
    db_c = 20 * np.log10(np.abs(_freqresp(T_c, w)).ravel())
    db_d = 20 * np.log10(np.abs(_freqresp(T_d, w)).ravel())
    assert np.max(np.abs(db_c - db_d)) < 0.1


def test_default_is_plain_tustin():
    np.random.seed(11)
    sys = control.rss(4, 2, 2)
    ref = control.sample_system(sys, DT, method="bilinear")
    w = np.logspace(-1, 2.5, 30)
    np.testing.assert_allclose(
        _freqresp(discretise(sys, DT).to_statespace(), w), _freqresp(ref, w), rtol=1e-8, atol=1e-10
    )


def _fr(sys, s):
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D


@pytest.mark.parametrize("vehicle", ["trirotor", "quadrotor"])
@pytest.mark.parametrize("mode", ["ffb", "fb"])
def test_paper_designs_sampled_loop_within_0p1_db_to_a_tenth_of_nyquist(vehicle, mode):
    """Continuous loop (P, C) against the sampled loop (zero-order-hold P, discretised C) at 250 Hz.

    Compared: the largest singular value of r -> y, frequency by frequency,
    each loop evaluated from its parts (no big closed-loop realisation).
    """
    from companion.design import loopshape
    from companion.design.ffb import ffb_controller
    from companion.vehicles.paper_examples import EXAMPLES

    ex = EXAMPLES[vehicle]
    ctrl = ffb_controller(loopshape(ex.plant, ex.W1, ex.W2), mode=mode)
    C = ctrl.controller_physical()
    P = ex.plant
    p = P.noutputs
    Cd = discretise_controller(C, DT).to_statespace()
    Pd = control.sample_system(P, DT, method="zoh")
    worst = 0.0
    for w in np.logspace(-2, math.log10(0.1 * math.pi / DT), 150):
        sv = []
        for plant, ctl, x in ((P, C, 1j * w), (Pd, Cd, np.exp(1j * w * DT))):
            Pw, Cw = _fr(plant, x), _fr(ctl, x)
            T = np.linalg.solve(np.eye(p) - Pw @ Cw[:, p:], Pw @ Cw[:, :p])
            sv.append(np.linalg.svd(T, compute_uv=False)[0])
        worst = max(worst, abs(20 * math.log10(sv[1] / sv[0])))
    assert worst < 0.1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": 0.0}, "positive"),
        ({"dt": -1.0}, "positive"),
        ({"dt": DT, "prewarp_rad_s": 1000.0}, "Nyquist"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        discretise(control.ss(-1, 1, 1, 0), **kwargs)


def test_discrete_input_refused():
    with pytest.raises(ValueError, match="continuous"):
        discretise(control.ss(0.5, 1, 1, 0, DT), DT)


def test_inconsistent_matrices_refused():
    with pytest.raises(ValueError, match="D has shape"):
        DiscreteStateSpace(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((2, 2)), DT)


@pytest.mark.parametrize("seed", range(3))
def test_hold_compensation_is_python_controls_series_bit_for_bit(seed):
    """The lead on plain matrices is python-control's ``append(*[ss(lead)] * p) * sys``, to the bit,
    for a ``StateSpace`` and for its :class:`Matrices` (the runtime's path, no python-control)."""
    from companion.design._matrices import from_statespace
    from companion.design.discretise import HOLD_LEAD_POLE_RATIO, hold_compensation

    np.random.seed(seed)
    sys = control.rss(4, 3, 2, strictly_proper=False)
    lead = control.ss(control.tf([DT / 2.0, 1.0], [DT / HOLD_LEAD_POLE_RATIO, 1.0]))
    ref = control.append(*([lead] * 3)) * sys
    for got in (hold_compensation(sys, DT), hold_compensation(from_statespace(sys), DT)):
        for name in "ABCD":
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    from_ss = discretise_controller(sys, DT)
    from_matrices = discretise_controller(from_statespace(sys), DT)
    for name in "ABCD":
        np.testing.assert_array_equal(getattr(from_matrices, name), getattr(from_ss, name))


def test_zero_order_hold_is_scipy_cont2discrete_zoh():
    from scipy.signal import cont2discrete

    from companion.design.discretise import zero_order_hold

    np.random.seed(5)
    sys = control.rss(5, 2, 3)
    Ad, Bd = zero_order_hold(sys.A, sys.B, 0.01)
    ref = cont2discrete((sys.A, sys.B, sys.C, sys.D), 0.01, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-12, atol=1e-14)
