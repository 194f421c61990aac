"""Normalised right coprime factors: P = N M^-1, N~N + M~M = I, stability, errors."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from companion.design import ncf
from tests.unit._random_systems import CASES, random_plant

W = np.logspace(-3, 3, 61)


def _fr(sys: ct.StateSpace, w: float) -> np.ndarray:
    return np.atleast_2d(sys(1j * w))


@pytest.mark.parametrize("seed,n,p,m,with_d", CASES)
def test_factorisation_identities(seed: int, n: int, p: int, m: int, with_d: bool) -> None:
    P = random_plant(seed, n, p, m, with_d)
    N, M = ncf(P)
    assert N.noutputs == p and N.ninputs == m and M.noutputs == m and M.ninputs == m
    assert np.all(np.linalg.eigvals(N.A).real < 0) and np.all(np.linalg.eigvals(M.A).real < 0)
    for w in W:
        Pw, Nw, Mw = _fr(P, w), _fr(N, w), _fr(M, w)
        np.testing.assert_allclose(Nw, Pw @ Mw, atol=1e-9 * max(1, np.abs(Pw).max()))
        gram = Nw.conj().T @ Nw + Mw.conj().T @ Mw
        np.testing.assert_allclose(gram, np.eye(m), atol=1e-9)


def test_double_integrator_closed_form() -> None:
    # 1/s^2: X = [[sqrt2, 1], [1, sqrt2]], F = -(1, sqrt2): M = s^2/(s^2 + sqrt2 s + 1).
    N, M = ncf(ct.ss(ct.tf([1], [1, 0, 0])))
    den = [1, np.sqrt(2), 1]
    for w in (0.1, 1.0, 10.0):
        s = 1j * w
        assert abs(M(s) - s**2 / np.polyval(den, s)) < 1e-12
        assert abs(N(s) - 1 / np.polyval(den, s)) < 1e-12


def test_unstabilisable_plant_is_rejected() -> None:
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not reachable
    with pytest.raises(ValueError, match="not stabilisable"):
        ncf(ct.ss(A, B, np.eye(2), np.zeros((2, 1))))


def test_undetectable_plant_is_rejected() -> None:
    A = np.diag([1.0, -1.0])
    C = np.array([[0.0, 1.0]])
    with pytest.raises(ValueError, match="not detectable"):
        ncf(ct.ss(A, np.ones((2, 1)), C, np.zeros((1, 1))))


def test_non_finite_plant_is_rejected() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        ncf(ct.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]))


def test_discrete_plant_is_rejected() -> None:
    with pytest.raises(ValueError, match="discrete-time"):
        ncf(ct.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01))
