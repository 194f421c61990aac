"""Exact H-infinity norm against python-control (SLICOT ab13dd), dense grids and closed forms."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from companion.design import hinf_norm, loopshape
from companion.design._matrices import Matrices, components
from companion.design.analysis import split_closed_loop
from companion.design.ffb import ffb_controller
from companion.design.norms import SCHUR_MIN_STATES
from tests.unit._random_systems import random_stable


def _grid_max(sys: ct.StateSpace, w: np.ndarray) -> float:
    return max(np.linalg.norm(np.atleast_2d(sys(1j * x)), 2) for x in w)


@pytest.mark.parametrize("seed", range(8))
def test_random_stable_systems_match_slicot_and_grid(seed: int) -> None:
    pytest.importorskip("slycot")
    rng = np.random.default_rng(100 + seed)
    n, p, m = int(rng.integers(1, 8)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
    G = random_stable(seed, n, p, m, with_d=bool(seed % 2))
    value, w_peak = hinf_norm(G)
    reference = ct.norm(G, "inf", tol=1e-10)
    assert value == pytest.approx(reference, rel=1e-6)
    grid = np.logspace(-3, 3, 3000)
    gmax = _grid_max(G, grid)
    assert gmax <= value * (1 + 1e-9)
    if math.isfinite(w_peak):
        assert np.linalg.norm(np.atleast_2d(G(1j * w_peak)), 2) == pytest.approx(value, rel=1e-8)


@pytest.mark.parametrize("zeta", [1e-2, 1e-4])
def test_lightly_damped_peak_is_found(zeta: float) -> None:
    wn = 7.0
    G = ct.ss(ct.tf([wn**2], [1, 2 * zeta * wn, wn**2]))
    value, w_peak = hinf_norm(G)
    exact = 1.0 / (2 * zeta * math.sqrt(1 - zeta**2))
    assert value == pytest.approx(exact, rel=1e-8)
    assert w_peak == pytest.approx(wn * math.sqrt(1 - 2 * zeta**2), rel=1e-6)


def test_unstable_system_has_infinite_norm() -> None:
    value, _ = hinf_norm(ct.ss(ct.tf([1], [1, -0.1])))
    assert value == math.inf
    value, _ = hinf_norm(ct.ss(ct.tf([1], [1, 0])))  # marginal: pole at 0
    assert value == math.inf


def test_feedthrough_dominated_norm_at_infinity() -> None:
    G = ct.ss(ct.tf([2, 1], [1, 1]))  # |G| rises from 1 to 2
    value, w_peak = hinf_norm(G)
    assert value == pytest.approx(2.0, rel=1e-10)
    assert w_peak == math.inf


def test_stiff_near_optimal_loop_matches_dense_grid() -> None:
    # gamma = (1 + 1e-6) gamma_min: the controller has a pole near -8e5 rad/s.
    d = loopshape(
        ct.ss(ct.tf([1], [1, 0, 0])), ct.ss(ct.tf([10.5, 6.3], [1, 8])), gamma_factor=1 + 1e-6
    )
    T_ry, _ = split_closed_loop(ffb_controller(d, mode="fb").closed_loop_matrices("shaped"), 1)
    G = T_ry.to_statespace()
    value, _ = hinf_norm(G)
    gmax = _grid_max(G, np.linspace(0.55, 0.60, 2001))
    assert value == pytest.approx(gmax, rel=1e-7)


def test_badly_scaled_loop_with_two_peaks_gives_the_higher_one() -> None:
    # A feedback-only loop of the retuning family k (s+z)^2/(s+p)^2 on 1/s^3, with a pole at
    # -0.011 rad/s and entries of A up to 2e3: |T| has a local peak of 1.0002 at 0.0057 rad/s
    # and the global one, 1.0050 (0.0432 dB), at 0.127 rad/s. SLICOT ab13dd on this
    # realisation as it is returns the local peak (python-control's norm too).
    k, z, p = 981.5783224042968, 0.01138075721375629, 11.536561735047473
    W1 = ct.ss(ct.tf([k, 2 * k * z, k * z * z], [1.0, 2 * p, p * p]))
    d = loopshape(ct.ss(ct.tf([1.0], [1.0, 0.0, 0.0, 0.0])), W1)
    T_ry, _ = split_closed_loop(ffb_controller(d, mode="fb").closed_loop_matrices("physical"), 1)
    G = T_ry.to_statespace()
    value, w_peak = hinf_norm(G)
    gmax = _grid_max(G, np.linspace(0.10, 0.16, 6001))
    assert gmax > 1.0049  # the grid alone shows the higher peak
    assert value == pytest.approx(gmax, rel=1e-7)
    assert w_peak == pytest.approx(0.1266, rel=2e-2)  # a flat top: 5e-8 in value is 1 % in w


@pytest.mark.parametrize("seed", range(6))
def test_larger_random_systems_in_schur_coordinates_match_slicot_and_grid(seed: int) -> None:
    # From SCHUR_MIN_STATES states on ab13dd gets the realisation in real Schur coordinates.
    rng = np.random.default_rng(300 + seed)
    n = int(rng.integers(SCHUR_MIN_STATES, 40))
    p, m = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    G = random_stable(300 + seed, n, p, m, with_d=bool(seed % 2))
    value, w_peak = hinf_norm(G)
    assert value == pytest.approx(ct.norm(G, "inf", tol=1e-10), rel=1e-8)
    assert _grid_max(G, np.logspace(-3, 3, 3000)) <= value * (1 + 1e-9)
    if math.isfinite(w_peak):
        assert np.linalg.norm(np.atleast_2d(G(1j * w_peak)), 2) == pytest.approx(value, rel=1e-8)


def test_badly_scaled_loop_behind_an_all_pass_in_schur_coordinates_gives_the_higher_peak() -> None:
    # The two-peak loop above in series with a 12-state all-pass (|H(jw)| = 1): one connected
    # realisation of more than SCHUR_MIN_STATES states with the same norm, 1.0050 at 0.127 rad/s.
    k, z, p = 981.5783224042968, 0.01138075721375629, 11.536561735047473
    W1 = ct.ss(ct.tf([k, 2 * k * z, k * z * z], [1.0, 2 * p, p * p]))
    d = loopshape(ct.ss(ct.tf([1.0], [1.0, 0.0, 0.0, 0.0])), W1)
    T_ry, _ = split_closed_loop(ffb_controller(d, mode="fb").closed_loop_matrices("physical"), 1)
    G = T_ry.to_statespace()
    all_pass = ct.ss(ct.tf(1, 1))
    for a in np.geomspace(0.05, 500.0, 12):
        all_pass = all_pass * ct.ss(ct.tf([1.0, -a], [1.0, a]))
    big = ct.series(all_pass, G)
    assert big.nstates >= SCHUR_MIN_STATES
    value, _ = hinf_norm(big)
    gmax = _grid_max(G, np.linspace(0.10, 0.16, 6001))
    assert gmax > 1.0049
    assert value == pytest.approx(gmax, rel=1e-7)


@pytest.mark.slow
def test_discrete_time_norm_matches_unit_circle_grid() -> None:
    G = random_stable(3, 4, 2, 2)
    Gd = ct.c2d(G, 0.05, "zoh")
    value, w_peak = hinf_norm(Gd)
    w = np.linspace(0, math.pi / 0.05, 20001)
    gmax = max(np.linalg.norm(np.atleast_2d(Gd(np.exp(1j * x * 0.05))), 2) for x in w)
    assert value == pytest.approx(gmax, rel=1e-5)
    assert value >= gmax * (1 - 1e-12)


def test_decoupled_parts_are_normed_one_by_one() -> None:
    parts = [random_stable(40 + k, 7, 2, 1, with_d=bool(k % 2)) for k in range(3)]
    G = ct.append(*parts)  # 21 states, block diagonal
    perm = np.random.default_rng(5).permutation(G.nstates)
    T = np.eye(G.nstates)[perm]
    Gp = ct.ss(T @ G.A @ T.T, T @ G.B, G.C @ T.T, G.D)  # the blocks interleaved
    value, w = hinf_norm(Gp)
    assert value == pytest.approx(max(ct.norm(P, "inf", tol=1e-10) for P in parts), rel=1e-8)
    assert value == pytest.approx(ct.norm(Gp, "inf", tol=1e-10), rel=1e-8)
    assert np.linalg.norm(np.atleast_2d(Gp(1j * w)), 2) == pytest.approx(value, rel=1e-8)


def test_pole_next_to_the_axis_uses_the_exact_iteration() -> None:
    # zeta = 1e-8: -Re(p) / |p| below NEAR_AXIS; the Hamiltonian iteration still gives the
    # closed form 1 / (2 zeta sqrt(1 - zeta^2)).
    zeta, wn = 1e-8, 3.0
    value, w = hinf_norm(ct.ss(ct.tf([wn**2], [1, 2 * zeta * wn, wn**2])))
    assert value == pytest.approx(1.0 / (2 * zeta * math.sqrt(1 - zeta**2)), rel=1e-6)
    assert w == pytest.approx(wn, rel=1e-6)


def _sparse_realisation(seed: int, n: int, density: float) -> Matrices:
    """A realisation with a random sparsity pattern (exact zeros), chain-like when sparse."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * (rng.uniform(size=(n, n)) < density)
    A += np.diag(rng.normal(size=n - 1), 1)[rng.permutation(n)][:, rng.permutation(n)] * (
        density > 0.05
    )
    B = rng.normal(size=(n, 2)) * (rng.uniform(size=(n, 2)) < 0.2)
    C = rng.normal(size=(2, n)) * (rng.uniform(size=(2, n)) < 0.2)
    D = rng.normal(size=(2, 2)) * (rng.uniform(size=(2, 2)) < 0.3)
    return Matrices(A, B, C, D)


def _scipy_part_count(sys: Matrices) -> int:
    """Connected components of the realisation's graph by scipy (states, inputs, outputs)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    n, m, p = sys.nstates, sys.ninputs, sys.noutputs
    pattern = np.zeros((n + m + p,) * 2, dtype=bool)
    pattern[:n, :n] = sys.A != 0
    pattern[:n, n : n + m] = sys.B != 0
    pattern[n + m :, :n] = sys.C != 0
    pattern[n + m :, n : n + m] = sys.D != 0
    return int(connected_components(csr_matrix(pattern), directed=False)[0])


@pytest.mark.parametrize("seed", range(12))
def test_decoupled_parts_agree_with_scipy_graph_components(seed: int) -> None:
    # The parts the norm is split into against scipy's connected components of the
    # same exact-zero pattern; long chains need many label-propagation passes.
    rng = np.random.default_rng(seed)
    n = int(rng.integers(16, 60))
    for density in (0.0, 0.02, 0.06, 0.3):
        sys = _sparse_realisation(seed, n, density)
        assert len(components(sys)) == _scipy_part_count(sys)
    chain = Matrices(
        np.diag(np.ones(n - 1), -1) - np.eye(n),
        np.eye(n, 1),
        np.eye(1, n, n - 1),
        np.zeros((1, 1)),
    )
    assert len(components(chain)) == 1  # diameter n + 1
    split = Matrices(chain.A.copy(), chain.B, chain.C, chain.D)
    split.A[n // 2, n // 2 - 1] = 0.0  # two chains, the output on the second
    assert len(components(split)) == 2 == _scipy_part_count(split)


def test_non_finite_statespace_is_rejected_by_name() -> None:
    A = np.array([[-1.0, np.nan], [0.0, -2.0]])
    with pytest.raises(ValueError, match="non-finite entries in its A matrix"):
        hinf_norm(ct.ss(A, np.ones((2, 1)), np.ones((1, 2)), 0))
