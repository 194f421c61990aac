"""Vinnicombe's nu-gap metric between two plants (pure math, no I/O).

For plants ``P1``, ``P2`` of the same size, with normalised right coprime
factors ``G1 = [M1; N1]``, ``G2 = [M2; N2]`` and the normalised left factors
``P2 = M2~^-1 N2~`` (Vinnicombe, *Uncertainty and Feedback: H-infinity
loop-shaping and the nu-gap metric*, Imperial College Press, 2001, chapter 3;
Vinnicombe, IEEE Trans. Automatic Control 38(9):1371-1383, 1993):

    delta_nu(P1, P2) = || M2~ N1 - N2~ M1 ||_inf    if det(G2* G1)(jw) != 0 for all w
                                                     and wno det(G2* G1) = 0,
                     = 1                             otherwise.

On the imaginary axis ``|| (M2~ N1 - N2~ M1)(jw) ||`` is the chordal distance
``kappa(P1(jw), P2(jw)) = sigma_max((I + P2 P2*)^-1/2 (P2 - P1) (I + P1* P1)^-1/2)``
(for SISO plants ``|P1 - P2| / sqrt((1 + |P1|^2)(1 + |P2|^2))``).

Winding number. ``H = G2~ G1`` (``G2~(s) = G2(-s)'``) is an m x m system whose
poles are those of ``G1`` (stable) and the mirror images of those of ``G2``
(``n2`` of them, all in the open right half-plane); its determinant's zeros are
the eigenvalues of ``A_H - B_H D_H^-1 C_H``. By the argument principle
``wno det H`` along the imaginary axis is the number of right half-plane zeros
minus the number of right half-plane poles (up to orientation), so the
condition ``wno det H = 0`` holds exactly when ``det H`` has ``n2`` zeros in the
open right half-plane and none on the axis. This is the condition of
Vinnicombe's definition, ``wno det(I + P2* P1) + eta(P1) - eta(P2) - eta0(P2) = 0``,
written with coprime factors.

Robust stability: if ``K`` stabilises ``P1`` with margin ``b(P1, K)`` and
``delta_nu(P1, P2) < b(P1, K)``, then ``K`` stabilises ``P2``, with
``arcsin b(P2, K) >= arcsin b(P1, K) - arcsin delta_nu(P1, P2)``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, series, static
from companion.design.ncf import coprime_factors
from companion.design.norms import hinf_norm_matrices
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct

#: Relative distance from the imaginary axis below which a zero of ``det(G2* G1)`` counts as on it.
AXIS_TOL = 1e-9


def _transpose(sys: Matrices) -> Matrices:
    return Matrices(sys.A.T, sys.C.T, sys.B.T, sys.D.T)


def _conjugate(sys: Matrices) -> Matrices:
    """``G~(s) = G(-s)'``."""
    return Matrices(-sys.A.T, -sys.C.T, sys.B.T, sys.D.T)


def _winding_condition(G1: Matrices, G2: Matrices) -> tuple[bool, float]:
    """``(condition holds, frequency of a zero of det(G2* G1) on the axis or nan)``."""
    H = series(_conjugate(G2), G1)
    n_rhp_poles = G2.nstates  # the mirrored (stable) poles of G2
    D = H.D
    sv = np.linalg.svd(D, compute_uv=False)
    if sv.size == 0 or sv[-1] <= 1e-12 * max(1.0, sv[0]):
        return False, math.inf  # det(G2* G1) vanishes at infinite frequency
    if H.nstates == 0:
        return True, math.nan
    zeros = np.linalg.eigvals(H.A - H.B @ np.linalg.solve(D, H.C))
    on_axis = np.abs(zeros.real) <= AXIS_TOL * np.maximum(1.0, np.abs(zeros))
    if np.any(on_axis):
        return False, float(np.min(np.abs(zeros[on_axis].imag)))
    return int(np.sum(zeros.real > 0)) == n_rhp_poles, math.nan


@one_blas_thread
def nugap(P1: ct.StateSpace, P2: ct.StateSpace, rtol: float = 1e-10) -> tuple[float, float]:
    """Vinnicombe's nu-gap metric ``delta_nu(P1, P2)`` and the frequency where it is attained.

    Parameters
    ----------
    P1, P2 : StateSpace or TransferFunction
        Continuous-time plants of the same size (p outputs, m inputs), each
        stabilisable and detectable; stable, unstable and integrating plants
        and ``D != 0`` are all supported.
    rtol : float, optional
        Relative tolerance of the H-infinity norm (default 1e-10).

    Returns
    -------
    value : float
        ``delta_nu`` in ``[0, 1]``: ``sup_w kappa(P1(jw), P2(jw))`` when the
        winding-number condition holds, else 1.
    frequency : float
        Frequency (rad/s) where the chordal distance peaks (``inf`` at
        infinite frequency); where the winding-number condition fails, the
        frequency at which ``det(G2* G1)`` vanishes, or ``nan`` when it does
        not vanish on the axis but winds.

    Raises
    ------
    ValueError
        Plants of different sizes, discrete-time or non-finite data, or a plant
        that is not stabilisable or not detectable.

    See Also
    --------
    stability_margin : ``b(P, K)``; ``delta_nu(P1, P2) < b(P1, K)`` guarantees that
        ``K`` also stabilises ``P2``.
    ncf : the normalised coprime factors used here.

    Notes
    -----
    As MATLAB's ``gapmetric`` (second output) and RobustAndOptimalControl.jl's
    ``nugap``. The metric is symmetric, ``delta_nu(P1, P2) = delta_nu(P2, P1)``.

    Examples
    --------
    Constant gains, ``|k1 - k2| / sqrt((1 + k1^2)(1 + k2^2))``:

    >>> import control as ct
    >>> from companion.design import nugap
    >>> value, _ = nugap(ct.tf(2, 1), ct.tf(3, 1))
    >>> round(value, 6), round(1 / (5 * 10) ** 0.5, 6)
    (0.141421, 0.141421)

    A stable and an unstable plant can be close (MATLAB ``gapmetric`` help: 0.0020):

    >>> value, w = nugap(ct.tf(1, [1, -0.001]), ct.tf(1, [1, 0.001]))
    >>> round(value, 4), w
    (0.002, 0.0)
    """
    A = as_matrices(P1, "P1")
    B = as_matrices(P2, "P2")
    if (A.noutputs, A.ninputs) != (B.noutputs, B.ninputs):
        raise ValueError(
            f"P1 and P2 must have the same size, got {A.noutputs}x{A.ninputs} "
            f"and {B.noutputs}x{B.ninputs}"
        )
    p, m = A.noutputs, A.ninputs
    G1 = coprime_factors(A, "P1").factors  # [M1; N1]
    G2 = coprime_factors(B, "P2").factors  # [M2; N2]
    holds, w_zero = _winding_condition(G1, G2)
    if not holds:
        return 1.0, w_zero
    # Left factors of P2 from the right factors of P2': [M2~, N2~] = ([Mr; Nr])'.
    left = _transpose(coprime_factors(_transpose(B), "P2").factors)  # inputs [a (p); b (m)]
    # Psi = M2~ N1 - N2~ M1: feed a = N1 v, b = -M1 v.
    swap = static(np.block([[np.zeros((p, m)), np.eye(p)], [-np.eye(m), np.zeros((m, p))]]))
    psi = series(left, series(swap, G1))
    value, w = hinf_norm_matrices(psi, rtol)
    return min(float(value), 1.0), w
