"""Preview feedforward: the stable inverse of N_s F and the preview reference generator.

Expected values are worked out by hand from transfer functions (not from the
code under test): for ``T = 1/(s + 1)^2`` the input giving output ``y`` is
``u = y'' + 2 y' + y``; for ``T = (s + 2)/(s + 1)^3`` it is the solution of
``u' + 2 u = y''' + 3 y'' + 3 y' + y``.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from companion.design.preview import PreviewError, foh_matrices, stable_inverse
from companion.runtime.preview import PreviewReference, make_preview
from companion.trajectories import Helix, Hold, SquareWaves
from companion.trajectories.blend import smooth_step
from companion.trajectories.waypoints import Waypoints


class Sine:
    """``r_d = sin(t)`` on one channel, with its derivatives."""

    channels = ("y",)
    smoothness = 64

    def reference(self, t):
        return np.array([math.sin(t)])

    def derivatives(self, t, order):
        return np.array([[math.sin(t + k * math.pi / 2)] for k in range(order + 1)])

    def steps(self, duration):
        return []


def test_relative_degree_zeros_and_exact_inverse_of_a_double_lag():
    inv = stable_inverse(ct.ss(ct.tf([1.0], [1.0, 2.0, 1.0])))
    assert inv.relative_degree == (2,)
    assert inv.zeros.size == 0
    # on the trajectory (state consistent), u = y'' + 2 y' + y
    pv = PreviewReference(Sine(), inv, 0.001, startup_s=0.0)
    for t in (12.0, 13.3):  # after the start transient (poles at -5, -5)
        assert pv.reference(t)[0] == pytest.approx(2 * math.cos(t), abs=1e-5)  # FOH, dt 1 ms


def test_inverse_with_a_zero_follows_the_zero_dynamics():
    # T = (s + 2)/(s + 1)^3: relative degree 2, zero at -2; for y = sin t the steady input is
    # u = T(j)^-1 sin t: |T^-1(j)| = |(j+1)^3| / |j+2| = 2^1.5 / 5^0.5, phase 3 pi/4 - atan(1/2)
    inv = stable_inverse(ct.ss(ct.tf([1.0, 2.0], [1.0, 3.0, 3.0, 1.0])))
    assert inv.relative_degree == (2,)
    np.testing.assert_allclose(inv.zeros, [-2.0], atol=1e-9)
    pv = PreviewReference(Sine(), inv, 0.002, startup_s=0.0)
    gain, phase = 2**1.5 / 5**0.5, 3 * math.pi / 4 - math.atan(0.5)
    for t in (20.0, 21.7):
        assert pv.reference(t)[0] == pytest.approx(gain * math.sin(t + phase), abs=1e-5)


def test_non_minimum_phase_and_unstable_responses_are_refused():
    with pytest.raises(PreviewError, match="not minimum phase"):
        stable_inverse(ct.ss(ct.tf([-1.0, 1.0], [1.0, 2.0, 1.0])))  # zero at +1
    with pytest.raises(PreviewError, match="not stable"):
        stable_inverse(ct.ss(ct.tf([1.0], [1.0, -1.0])))
    with pytest.raises(PreviewError, match="singular"):
        # 2x2 with both outputs driven by the same input direction: decoupling matrix rank 1
        stable_inverse(ct.ss(-np.eye(2), np.array([[1.0, 1.0], [1.0, 1.0]]), np.eye(2), 0))
    with pytest.raises(PreviewError, match="square"):
        stable_inverse(ct.ss(-np.eye(2), np.eye(2), np.ones((1, 2)), 0))
    with pytest.raises(PreviewError, match="correction rate"):
        stable_inverse(ct.ss(ct.tf([1.0], [1.0, 1.0])), correction_rate=0.0)


def test_the_paper_designs_have_a_stable_inverse_with_the_weight_zeros():
    """N_s F carries the zeros of W1 (tri-rotor 105 (s + 0.6)^2, trainer 3e4 (s + 4)^2 (s+20)^-3)."""
    tri = make_preview(Helix(), "trirotor", "ffb", 0.004).inverse
    assert tri.relative_degree == (3,) * 6
    np.testing.assert_allclose(np.sort(tri.zeros.real), -0.6 * np.ones(12), atol=1e-5)
    trainer = make_preview(
        Hold((0.0, 0.0, 0.0), ("roll", "pitch", "yaw")), "quadrotor", "ffb", 0.004
    )
    assert trainer.inverse.relative_degree == (3, 3, 3)
    assert np.all(trainer.inverse.zeros.real < -3.9)
    with pytest.raises(PreviewError, match="--mode ffb"):
        make_preview(Helix(), "trirotor", "fb", 0.004)


def test_trajectories_without_the_derivatives_are_refused():
    inv = stable_inverse(ct.ss(ct.tf([1.0], [1.0, 3.0, 3.0, 1.0])))
    with pytest.raises(PreviewError, match="square waves step"):
        PreviewReference(SquareWaves(), inv, 0.004)
    linear = Waypoints(np.array([0.0, 5.0]), np.array([[0.0], [1.0]]), ("y",))
    with pytest.raises(PreviewError, match="minsnap"):
        PreviewReference(linear, inv, 0.004)


def test_nominal_output_is_on_the_helix_after_the_startup_blend():
    """Feed the preview reference to T itself (python-control simulation): y = r_d after start-up."""
    dt = 0.004
    pv = make_preview(Helix(), "trirotor", "ffb", dt)
    from companion.design import loopshape
    from companion.design.ffb import ffb_controller
    from companion.vehicles.paper_examples import EXAMPLES

    ex = EXAMPLES["trirotor"]
    T = ffb_controller(loopshape(ex.plant, ex.W1, ex.W2)).nominal_response()
    t = np.arange(0.0, 8.0, dt)
    r = np.array([pv.reference(tk) for tk in t]).T
    rd = np.array([Helix().reference(tk) for tk in t]).T
    x0 = np.linalg.solve(np.asarray(T.A), -np.asarray(T.B) @ rd[:, 0])
    y = ct.forced_response(T, t, r, X0=x0).outputs
    after = t >= 2.0
    assert np.max(np.abs(y - rd)[:, after]) < 2e-3  # m, rad (linear interpolation of r: O(dt^2))
    assert np.max(np.abs(y - rd)[:, t >= 4.0]) < 2e-4
    # and pure in t: a second, out-of-order query gives the same value
    assert pv.reference(3.0) == pytest.approx(pv.reference(3.0))
    v = pv.reference(5.0)
    pv.reference(1.0)
    np.testing.assert_allclose(pv.reference(5.0), v, atol=1e-12)


def test_smooth_step_ends_and_foh_step_matches_integration():
    s0, s1 = smooth_step(0.0, 3), smooth_step(1.0 - 1e-12, 3)
    np.testing.assert_allclose(s0, 0.0, atol=1e-12)
    assert s1[0] == pytest.approx(1.0) and np.allclose(s1[1:], 0.0, atol=1e-8)
    assert smooth_step(0.5, 0)[0] == pytest.approx(0.5)
    inv = stable_inverse(ct.ss(ct.tf([1.0], [1.0, 2.0, 1.0])))
    Phi, G0, G1 = foh_matrices(inv, 0.1)
    # x' = Ac x + Bc w with w linear in time: compare with a fine Euler-free integration (expm of 1e-4)
    Phi_s, G0_s, G1_s = foh_matrices(inv, 1e-4)
    x = np.array([0.3, -0.2])
    w0, w1 = np.array([1.0, 0.5, -0.2]), np.array([1.2, 0.4, 0.0])
    xs = x.copy()
    for k in range(1000):
        a, b = w0 + (w1 - w0) * k / 1000, w0 + (w1 - w0) * (k + 1) / 1000
        xs = Phi_s @ xs + G0_s @ a + G1_s @ (b - a)
    np.testing.assert_allclose(Phi @ x + G0 @ w0 + G1 @ (w1 - w0), xs, atol=1e-10)


def test_preview_inverts_the_design_of_the_vehicle_flown(tmp_path):
    """A vehicle file with other inertias gets the inverse of its own design, not the paper's."""
    from companion.runtime.controller import continuous_design
    from companion.vehicles.profile import load_profile
    from vehicle_defs import bundled_text

    path = tmp_path / "heavy_trainer.toml"
    text = bundled_text("quadrotor")
    assert "inertia_kg_m2 = [0.0552, 0.0552, 0.110]" in text
    path.write_text(text.replace("[0.0552, 0.0552, 0.110]", "[0.11, 0.0552, 0.22]"))
    profile = load_profile(None, str(path))
    hold = Hold((0.0, 0.0, 0.0), ("roll", "pitch", "yaw"))
    own = make_preview(hold, profile, "ffb", 0.004).inverse
    paper = make_preview(hold, "quadrotor", "ffb", 0.004).inverse
    _, nominal, _, _ = continuous_design(profile, "ffb")
    expected = stable_inverse(nominal, own.correction_rate)
    np.testing.assert_allclose(own.Dr, expected.Dr, rtol=1e-9, atol=1e-12)
    assert own.Dr.shape == paper.Dr.shape
    assert not np.allclose(own.Dr, paper.Dr)  # the roll and yaw inertias changed
