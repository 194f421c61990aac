"""Right normalised coprime factorisation ``P = N M^-1`` with ``N~N + M~M = I``.

Formulas: Zhou, Doyle & Glover, *Robust and Optimal Control* (1996), section
13.8, for a general ``P = (A, B, C, D)``: with ``R = I + D'D``, the stabilising
solution ``X >= 0`` of

    (A - B R^-1 D'C)' X + X (A - B R^-1 D'C) - X B R^-1 B' X + C'(I + DD')^-1 C = 0

and ``F = -R^-1 (B'X + D'C)``,

    [M; N] = [A + BF | B R^-1/2 ; F | R^-1/2 ; C + DF | D R^-1/2].

For ``D = 0`` this is docs/method.md's ``M = (A+BF, B, F, I)``, ``N = (A+BF, B, Cp, 0)``.
The factors are unique up to a constant unitary matrix on the right; this one
has ``M(inf) = R^-1/2`` symmetric positive definite.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, components, solve_parts
from companion.design.validate import as_matrices, check_stabilisable_detectable

if TYPE_CHECKING:
    import control as ct


@dataclass(frozen=True)
class CoprimeFactors:
    """Normalised right coprime factors sharing one realisation.

    ``factors`` maps the input ``v`` to ``[u; y] = [M; N] v``; ``X`` is the
    control Riccati solution and ``F`` the state feedback of the factorisation.
    """

    factors: Matrices
    X: np.ndarray
    F: np.ndarray
    ninputs: int
    noutputs: int

    @property
    def M(self) -> Matrices:
        m = self.ninputs
        f = self.factors
        return Matrices(f.A, f.B, f.C[:m], f.D[:m])

    @property
    def N(self) -> Matrices:
        m = self.ninputs
        f = self.factors
        return Matrices(f.A, f.B, f.C[m:], f.D[m:])


def _inv_sqrt_spd(R: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(R)
    return (V / np.sqrt(w)) @ V.T


def _blockwise(P: Matrices, solve: Callable[[Matrices], np.ndarray]) -> np.ndarray:
    """``solve`` on each decoupled part of ``P`` (exact zeros elsewhere), assembled n x n.

    Equal parts are solved once (:func:`companion.design._matrices.solve_parts`).
    """
    parts = components(P)
    if len(parts) == 1:
        return solve(P)
    n = P.nstates
    X = np.zeros((n, n))
    parts = [part for part in parts if part[0].size]  # parts without states add nothing
    for (states, _, _), Xk in zip(parts, solve_parts(P, parts, solve)):
        X[states[:, None], states] = Xk
    return X


def _control_are(P: Matrices) -> np.ndarray:
    A, B, C, D = P
    R = np.eye(B.shape[1]) + D.T @ D
    return sla.solve_continuous_are(A, B, C.T @ C, R, s=C.T @ D)


def _filter_are(P: Matrices) -> np.ndarray:
    A, B, C, D = P
    S = np.eye(C.shape[0]) + D @ D.T
    return sla.solve_continuous_are(A.T, C.T, B @ B.T, S, s=B @ D.T)


def control_riccati(P: Matrices) -> np.ndarray:
    """Stabilising solution ``X`` of the normalised control Riccati equation of ``P``.

    Solved part by part when ``P`` is a direct sum of decoupled parts.
    """
    return _blockwise(P, _control_are)


def filter_riccati(P: Matrices) -> np.ndarray:
    """Stabilising solution ``Z`` of the normalised filter Riccati equation of ``P``."""
    return _blockwise(P, _filter_are)


def coprime_factors(P: Matrices, name: str = "P", checked: bool = False) -> CoprimeFactors:
    """Normalised right coprime factors of a realisation (see module docstring).

    ``P`` is checked to be stabilisable and detectable (ValueError naming
    ``name`` and the mode otherwise) unless the caller has (``checked=True``).
    """
    A, B, C, D = P
    p, m = D.shape
    if not checked:
        check_stabilisable_detectable(P, name)
    R = np.eye(m) + D.T @ D
    Rh = _inv_sqrt_spd(R)
    if P.nstates == 0:
        X = np.zeros((0, 0))
        F = np.zeros((m, 0))
    else:
        X = control_riccati(P)
        F = -np.linalg.solve(R, B.T @ X + D.T @ C)
    Af = A + B @ F
    factors = Matrices(Af, B @ Rh, np.vstack([F, C + D @ F]), np.vstack([Rh, D @ Rh]))
    return CoprimeFactors(factors=factors, X=X, F=F, ninputs=m, noutputs=p)


@one_blas_thread
def ncf(P: ct.StateSpace) -> tuple[ct.StateSpace, ct.StateSpace]:
    """Right normalised coprime factors ``(N, M)`` of ``P``: ``P = N M^-1``, ``N~N + M~M = I``.

    Parameters
    ----------
    P : StateSpace or TransferFunction
        Continuous-time plant, any size (square or not), ``D`` may be nonzero;
        must be stabilisable and detectable.

    Returns
    -------
    N, M : StateSpace
        Both stable, sharing the state matrix ``A + B F``.

    Raises
    ------
    ValueError
        ``P`` not stabilisable or not detectable, non-finite, or discrete-time.

    See Also
    --------
    loopshape : uses the factors of the shaped plant.

    Examples
    --------
    >>> import control as ct
    >>> from companion.design import ncf
    >>> N, M = ncf(ct.tf(1, [1, 0]))  # 1/s = (1/(s+1)) / (s/(s+1))
    >>> round(float(abs(N(1j))) ** 2 + float(abs(M(1j))) ** 2, 12)
    1.0
    """
    cf = coprime_factors(as_matrices(P, "P"))
    return cf.N.to_statespace(), cf.M.to_statespace()
