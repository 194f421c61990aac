"""The gap metric between two plants and its directed version (pure math, no I/O).

For plants ``P1``, ``P2`` of the same size with normalised right graph symbols
``G1 = [M1; N1]``, ``G2 = [M2; N2]`` (:func:`~companion.design.ncf`,
``G~ G = I``), the directed gap is (Georgiou, Systems & Control Letters 11,
1988; Georgiou & Smith, IEEE Trans. Automatic Control 35(6), 1990; Zhou,
Doyle & Glover, *Robust and Optimal Control*, 1996, chapter 17)

    delta_dir(P1, P2) = inf_{Q in RH_inf} || G1 - G2 Q ||_inf,

and the gap is ``delta_g(P1, P2) = max(delta_dir(P1, P2), delta_dir(P2, P1))``.
``Q = 0`` gives ``||G1||_inf = 1``, so both lie in ``[0, 1]``. The gap is
the norm of the difference of the orthogonal projections onto the two graphs;
when it is below 1 the two directed gaps are equal (Kato, *Perturbation
theory for linear operators*, 1966); when it is 1, one direction may be
smaller (from ``1/(s - 2)`` to ``1/(s + 2)`` it is 0.8, back it is 1).

Computation. ``[G2~; G2_perp]`` with the normalised left factors
``G2_perp = [-N2_l, M2_l]`` (``P2 = M2_l^-1 N2_l``) is unitary on the
imaginary axis, so

    || G1 - G2 Q ||_inf = || [R - Q; Psi] ||_inf,   R = G2~ G1,   Psi = M2_l N1 - N2_l M1,

a two-block distance problem whose value is at least ``||Psi||_inf`` (the
nu-gap's function, independent of ``Q``). For ``gamma > ||Psi||_inf``, with
the spectral factor ``W`` of ``W~ W = gamma^2 I - Psi~ Psi`` (``W``,
``W^-1`` stable):

    inf_Q || [R - Q; Psi] ||_inf < gamma   <=>   || Gamma(R W^-1) || < 1,

the Hankel norm of the anti-stable part of ``R W^-1`` (Nehari's theorem:
``Q W^-1`` ranges over all of RH_inf as ``Q`` does). The condition is
monotone in ``gamma``, so bisection gives the directed gap, inside the
bracket ``max(||Psi||, ||Gamma_R||) <= delta_dir <= min(1, sqrt(||Gamma_R||^2 +
||Psi||^2))`` (``||R - Q|| >= ||Gamma_R||`` for every ``Q``; the ``Q`` nearest
``R`` alone gives the upper end). Each step is one Riccati equation (the
spectral factor), one Sylvester equation (the anti-stable part, whose poles
are the mirror images of those of ``G2``) and two Lyapunov equations (its
Hankel singular values). The bracket also bounds the effect of rounding: near
``gamma = ||Psi||`` the spectral factor is ill-conditioned, and a step that
fails numerically counts as infeasible, which can only move the result
towards the (valid) upper end. If ``P2`` has no states, ``R`` is stable and
``delta_dir = ||Psi||_inf`` exactly.

Robust stability: if ``K`` stabilises ``P1`` with ``b(P1, K) > delta_g(P1, P2)``,
it stabilises ``P2``. ``delta_nu <= delta_g`` (Vinnicombe), so the nu-gap
gives the larger set of guaranteed plants; the gap is also the distance in
the graph topology's own metric (Zames & El-Sakkary, 1980).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, series, static
from companion.design.ncf import coprime_factors
from companion.design.norms import hinf_norm_matrices
from companion.design.nugap import _conjugate, _transpose
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct

#: Hankel norms this close to 1 count as 1 (gamma infeasible): rounding near the boundary.
_HANKEL_MARGIN = 1e-12


def _inv_sqrt_spd(R: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(R)
    return (V / np.sqrt(w)) @ V.T


def _spectral_factor_inverse(psi: Matrices, gamma: float) -> Matrices | None:
    """``W^-1`` with ``W~ W = gamma^2 I - Psi~ Psi`` and ``W``, ``W^-1`` stable; ``None`` if none.

    Bounded-real Riccati equation (Zhou, Doyle & Glover, chapter 13): with
    ``R = gamma^2 I - D'D > 0`` and the stabilising solution ``X`` of
    ``A'X + XA + C'C + (XB + C'D) R^-1 (B'X + D'C) = 0``, ``F = R^-1 (B'X + D'C)``:
    ``W = (A, B, -R^1/2 F, R^1/2)``, ``W^-1 = (A + BF, B R^-1/2, F, R^-1/2)``.
    A factor exists exactly when ``gamma > ||Psi||_inf``.
    """
    A, B, C, D = psi
    m = D.shape[1]
    R = gamma**2 * np.eye(m) - D.T @ D
    if np.linalg.eigvalsh(R)[0] <= 0.0:
        return None
    Rh = _inv_sqrt_spd(R)
    if psi.nstates == 0 or not B.any() or not C.any():  # Psi = D: a constant factor
        return Matrices(np.zeros((0, 0)), np.zeros((0, m)), np.zeros((m, 0)), Rh)
    for solve in (_riccati_pencil, _riccati_hamiltonian):
        X = solve(psi, R)
        if X is None:
            continue
        F = np.linalg.solve(R, B.T @ X + D.T @ C)
        Af = A + B @ F
        if np.all(np.isfinite(Af)) and np.max(np.linalg.eigvals(Af).real) < 0.0:
            return Matrices(Af, B @ Rh, F, Rh)
    return None


def _riccati_pencil(psi: Matrices, R: np.ndarray) -> np.ndarray | None:
    """``X`` of :func:`_spectral_factor_inverse` by scipy's extended-pencil solver (``r = -R``)."""
    A, B, C, D = psi
    try:
        return sla.solve_continuous_are(A, B, C.T @ C, -R, s=C.T @ D)
    except (np.linalg.LinAlgError, ValueError):  # reordering fails when badly conditioned
        return None


def _riccati_hamiltonian(psi: Matrices, R: np.ndarray) -> np.ndarray | None:
    """The same ``X`` from the stable invariant subspace of the Hamiltonian matrix.

    ``A_t' X + X A_t + X G X + Q_t = 0`` with ``A_t = A + B R^-1 D'C``,
    ``G = B R^-1 B'``, ``Q_t = C'(I + D R^-1 D')C``; ``H = [[A_t, G], [-Q_t, -A_t']]``
    and ``X = U2 U1^-1`` for the ordered Schur basis ``[U1; U2]`` of its
    left half-plane eigenvalues. Used where the pencil's reordering fails.
    """
    A, B, C, D = psi
    n = A.shape[0]
    Ri = np.linalg.inv(R)
    At = A + B @ Ri @ D.T @ C
    H = np.block([[At, B @ Ri @ B.T], [-(C.T @ C + C.T @ D @ Ri @ D.T @ C), -At.T]])
    try:
        _, Z, sdim = sla.schur(H, sort="lhp")
        if sdim != n:
            return None
        X = np.linalg.solve(Z[:n, :n].T, Z[n:, :n].T).T
    except (np.linalg.LinAlgError, ValueError):
        return None
    return 0.5 * (X + X.T)


def _antistable_hankel_norm(sys: Matrices, n_stable: int) -> float:
    """Hankel norm of the anti-stable part of a block lower-triangular realisation.

    ``sys`` has states ``[x_s; x_u]``: ``A = [[A_s, 0], [A_us, A_u]]`` with the
    first ``n_stable`` states stable and the rest anti-stable. The similarity
    ``x_u + T x_s`` (Sylvester equation ``A_u T - T A_s = A_us``) decouples
    them; the anti-stable part is ``(A_u, B_u + T B_s, C_u)`` and its Hankel
    singular values are those of the stable mirror ``(-A_u, B_u + T B_s, C_u)``.
    """
    A, B, C, _ = sys
    As, Au = A[:n_stable, :n_stable], A[n_stable:, n_stable:]
    if Au.shape[0] == 0:
        return 0.0
    Aus = A[n_stable:, :n_stable]
    Bs, Bu = B[:n_stable], B[n_stable:]
    Cu = C[:, n_stable:]
    T = sla.solve_sylvester(Au, -As, Aus) if n_stable else np.zeros((Au.shape[0], 0))
    Bt = Bu + T @ Bs
    Am = -Au  # stable
    P = sla.solve_continuous_lyapunov(Am, -Bt @ Bt.T)
    Qo = sla.solve_continuous_lyapunov(Am.T, -Cu.T @ Cu)
    lam = np.linalg.eigvals(P @ Qo)
    return float(math.sqrt(max(float(np.max(lam.real)), 0.0)))


def _feasible(R: Matrices, n_r_stable: int, psi: Matrices, gamma: float) -> bool:
    """Whether ``inf_Q || [R - Q; Psi] ||_inf < gamma`` (module docstring)."""
    winv = _spectral_factor_inverse(psi, gamma)
    if winv is None:
        return False
    # R W^-1 with R = G2~ G1 (its stable states first): the states of W^-1, then R's.
    # series() puts the first factor's states first: [W^-1; G1; G2~], G2~ anti-stable last.
    X = series(R, winv)
    return _antistable_hankel_norm(X, winv.nstates + n_r_stable) < 1.0 - _HANKEL_MARGIN


def _graph_symbols(P: Matrices, name: str) -> tuple[Matrices, Matrices]:
    """``([M; N], [M_l, N_l])``: normalised right and left coprime factors of ``P``."""
    right = coprime_factors(P, name).factors
    # Left factors of P from the right factors of P': [M_l, N_l] = ([Mr; Nr])'.
    left = _transpose(coprime_factors(_transpose(P), name).factors)
    return right, left


def _directed(G1: Matrices, G2: Matrices, left2: Matrices, tol: float) -> float:
    """Directed gap from the graph symbol ``G1`` to ``G2`` (left factors ``left2``) by bisection."""
    p = left2.noutputs
    m = G1.ninputs
    # Psi = M2_l N1 - N2_l M1: feed [a; b] = [N1 v; -M1 v] to [M2_l, N2_l].
    swap = static(np.block([[np.zeros((p, m)), np.eye(p)], [-np.eye(m), np.zeros((m, p))]]))
    psi = series(left2, series(swap, G1))
    psi_norm = float(hinf_norm_matrices(psi)[0])
    if G2.nstates == 0:
        return min(psi_norm, 1.0)  # R = G2~ G1 is stable: Q = R leaves only Psi
    R = series(_conjugate(G2), G1)  # states [G1 (stable); G2~ (anti-stable)]
    # Bracket: ||[R - Q; Psi]|| >= ||Psi||, >= ||R - Q|| >= ||Gamma_R|| (Nehari), and the
    # Q nearest R alone gives at most sqrt(||Gamma_R||^2 + ||Psi||^2); Q = 0 gives 1.
    hankel_r = _antistable_hankel_norm(R, G1.nstates)
    lo = max(psi_norm, hankel_r)
    hi = min(1.0, math.hypot(psi_norm, hankel_r))
    if hi - lo <= tol:
        return hi
    lo += tol
    if _feasible(R, G1.nstates, psi, lo):
        return lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if _feasible(R, G1.nstates, psi, mid):
            hi = mid
        else:
            lo = mid
    return hi


def _both_symbols(P1: object, P2: object) -> tuple[tuple[Matrices, Matrices], ...]:
    A = as_matrices(P1, "P1")
    B = as_matrices(P2, "P2")
    if (A.noutputs, A.ninputs) != (B.noutputs, B.ninputs):
        raise ValueError(
            f"P1 and P2 must have the same size, got {A.noutputs}x{A.ninputs} "
            f"and {B.noutputs}x{B.ninputs}"
        )
    return _graph_symbols(A, "P1"), _graph_symbols(B, "P2")


@one_blas_thread
def directed_gap(P1: ct.StateSpace, P2: ct.StateSpace, tol: float = 1e-9) -> float:
    """Directed gap ``inf_{Q in RH_inf} || G1 - G2 Q ||_inf`` from ``P1`` to ``P2``.

    Parameters
    ----------
    P1, P2 : StateSpace or TransferFunction
        Continuous-time plants of the same size, each stabilisable and detectable.
    tol : float, optional
        Absolute accuracy of the bisection on ``gamma`` (default 1e-9): the
        result ``d`` satisfies ``d - tol <= delta_dir(P1, P2) <= d`` up to
        rounding.

    Returns
    -------
    float
        In ``[0, 1]``.

    Raises
    ------
    ValueError
        Plants of different sizes, discrete-time or non-finite data, a plant
        that is not stabilisable or not detectable, or ``tol`` not positive.

    See Also
    --------
    gap : the larger of the two directed gaps.

    Examples
    --------
    >>> import control as ct
    >>> from companion.design import directed_gap
    >>> round(directed_gap(ct.tf(2, 1), ct.tf(3, 1)), 6)  # |k1 - k2| / sqrt((1 + k1^2)(1 + k2^2))
    0.141421
    """
    _check_tol(tol)
    (G1, _), (G2, left2) = _both_symbols(P1, P2)
    return _directed(G1, G2, left2, tol)


@one_blas_thread
def gap(P1: ct.StateSpace, P2: ct.StateSpace, tol: float = 1e-9) -> float:
    """The gap metric ``delta_g(P1, P2) = max(delta_dir(P1, P2), delta_dir(P2, P1))``.

    Parameters
    ----------
    P1, P2 : StateSpace or TransferFunction
        Continuous-time plants of the same size (p outputs, m inputs), each
        stabilisable and detectable; stable, unstable and integrating plants
        and ``D != 0`` are all supported.
    tol : float, optional
        Absolute accuracy (default 1e-9): the result ``d`` satisfies
        ``d - tol <= delta_g(P1, P2) <= d`` up to rounding (as MATLAB's
        ``gapmetric`` reports an upper bound within its tolerance).

    Returns
    -------
    float
        ``delta_g`` in ``[0, 1]``; ``0`` only for equal transfer functions,
        ``1`` for plants no controller is guaranteed to stabilise together.

    Raises
    ------
    ValueError
        Plants of different sizes, discrete-time or non-finite data, a plant
        that is not stabilisable or not detectable, or ``tol`` not positive.

    See Also
    --------
    nugap : Vinnicombe's nu-gap, ``delta_nu <= delta_g``.
    stability_margin : ``b(P1, K) > delta_g(P1, P2)`` guarantees that ``K``
        also stabilises ``P2``.
    ncf : the normalised coprime factors (graph symbols) used here.

    Notes
    -----
    As MATLAB's ``gapmetric`` (first output). The directed gap is a two-block
    distance problem solved by bisection on ``gamma`` with an exact
    (Hankel-norm) feasibility test at each step; see the module docstring and
    docs/method.md.

    Examples
    --------
    Constant gains, ``|k1 - k2| / sqrt((1 + k1^2)(1 + k2^2))`` (as the nu-gap):

    >>> import control as ct
    >>> from companion.design import gap, nugap
    >>> round(gap(ct.tf(2, 1), ct.tf(3, 1)), 6)
    0.141421

    MATLAB ``gapmetric`` help prints 0.1391, an upper bound within its
    tolerance 1e-3; here the gap equals the nu-gap:

    >>> P1, P2 = ct.tf([1, 2], [1, 5, 10]), ct.tf([1, 1], [1, 3, 10])
    >>> d = gap(P1, P2)
    >>> 0.1391 - 1e-3 < d <= 0.1391
    True
    >>> round(d, 6), round(nugap(P1, P2)[0], 6)
    (0.139048, 0.139048)
    """
    _check_tol(tol)
    (G1, left1), (G2, left2) = _both_symbols(P1, P2)
    forward = _directed(G1, G2, left2, tol)
    if forward >= 1.0:
        return 1.0
    return max(forward, _directed(G2, G1, left1, tol))


def _check_tol(tol: float) -> None:
    if not (tol > 0.0 and math.isfinite(tol)):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
