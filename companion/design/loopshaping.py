"""McFarlane-Glover H-infinity loop-shaping synthesis on the shaped plant ``Ps = W2 P W1``.

For ``Ps = (A, B, C, D)`` with ``R = I + D'D``, ``S = I + DD'``, ``X`` and ``Z``
the stabilising solutions of the normalised control and filter Riccati
equations (:func:`companion.design.ncf.control_riccati`, ``filter_riccati``):

    gamma_min = sqrt(1 + rho(X Z)),    b_max = 1 / gamma_min.

For ``gamma > gamma_min`` the central controller (Glover & McFarlane,
"Robust stabilization of normalized coprime factor plant descriptions with
H-infinity-bounded uncertainty", IEEE Trans. Automatic Control 34(8):821-830,
1989; McFarlane & Glover, *Robust Controller Design Using Normalized Coprime
Factor Plant Descriptions*, Lecture Notes in Control and Information Sciences
138, Springer, 1990), in the positive-feedback convention ``u = K+ y``, is

    K+ = [A + BF + gamma^2 (L')^-1 Z C'(C + DF) | gamma^2 (L')^-1 Z C' ;
          B'X                                   | -D'],
    F = -R^-1 (D'C + B'X),  L = (1 - gamma^2) I + X Z.

As ``gamma -> gamma_min`` the matrix ``L'`` becomes singular. Written in
descriptor form, ``L' xi' = (L'(A+BF) + gamma^2 Z C'(C+DF)) xi + gamma^2 Z C' y``,
the controller stays well defined at ``gamma = gamma_min``: the singular
directions of ``L'`` become algebraic equations, and eliminating them gives
the *optimal* controller of reduced order ``n - r`` (``r`` the multiplicity of
the largest eigenvalue of ``XZ``; Safonov, Limebeer & Chiang, Int. J. Control
50(6), 1989). That is this module's default (``gamma_factor = 1``); a factor
above 1 gives the usual suboptimal central controller.

The returned ``K`` uses the negative-feedback convention ``u_s = -K+ y_s = K (r - y_s)``:
``K = -K+``. The implemented controller around the physical plant is
``K_physical = W1 K W2``.

Weights may have poles on the imaginary axis (integral action, ``W1 = (s + a)/s``):
the theory needs only the shaped plant ``Ps`` stabilisable and detectable
(the Riccati equations then have stabilising solutions), not stable weights.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import (
    Matrices,
    PartKey,
    assemble,
    components,
    expand_scalar,
    part_key,
    series,
)
from companion.design.ncf import CoprimeFactors, coprime_factors, filter_riccati
from companion.design.validate import as_matrices, check_stabilisable_detectable, check_weight

if TYPE_CHECKING:
    import control as ct

_log = logging.getLogger(__name__)

#: Relative size below which a singular value of ``L'`` counts as zero at gamma_min.
RANK_TOL = 1e-8


@dataclass(frozen=True)
class LoopShapingDesign:
    """Result of :func:`loopshape`. All systems continuous time, python-control ``StateSpace``.

    Attributes
    ----------
    P, W1, W2 : StateSpace
        Plant and weights as used (``W1`` input side m x m, ``W2`` output side p x p;
        scalar and 1x1 weights expanded to the plant's size).
    Ps : StateSpace
        Shaped plant ``W2 P W1``.
    Ns, Ms : StateSpace
        Normalised right coprime factors of ``Ps`` (``Ps = Ns Ms^-1``).
    K : StateSpace
        Controller for ``Ps``, negative feedback ``u_s = K (r_s - y_s)``.
    K_physical : StateSpace
        ``W1 K W2``, negative feedback around ``P``.
    gamma : float
        Achieved bound on ``||[I; K](I + Ps K)^-1 [I, Ps]||_inf``.
    gamma_min : float
        Optimal value ``sqrt(1 + rho(XZ))``.
    b_max : float
        ``1 / gamma_min``, the largest achievable NCF stability margin.
    optimal : bool
        True if ``K`` is the (reduced-order) optimal controller, ``gamma = gamma_min``.
    factors : CoprimeFactors
        The factorisation with its Riccati solution ``X`` and state feedback ``F``.
    """

    _P: Matrices
    _W1: Matrices
    _W2: Matrices
    _Ps: Matrices
    factors: CoprimeFactors
    _K: Matrices
    gamma: float
    gamma_min: float
    b_max: float
    optimal: bool

    @property
    def P(self) -> ct.StateSpace:
        return self._P.to_statespace()

    @property
    def W1(self) -> ct.StateSpace:
        return self._W1.to_statespace()

    @property
    def W2(self) -> ct.StateSpace:
        return self._W2.to_statespace()

    @property
    def Ps(self) -> ct.StateSpace:
        return self._Ps.to_statespace()

    @property
    def K(self) -> ct.StateSpace:
        return self._K.to_statespace()

    @property
    def K_physical(self) -> ct.StateSpace:
        return series(self._W1, series(self._K, self._W2)).to_statespace()

    @property
    def Ns(self) -> ct.StateSpace:
        return self.factors.N.to_statespace()

    @property
    def Ms(self) -> ct.StateSpace:
        return self.factors.M.to_statespace()


def shape_plant(P: Matrices, W1: Matrices, W2: Matrices) -> Matrices:
    """``Ps = W2 P W1``."""
    return series(W2, series(P, W1))


def gamma_min_of(X: np.ndarray, Z: np.ndarray) -> float:
    """``sqrt(1 + rho(X Z))`` (``XZ`` has real non-negative eigenvalues)."""
    if X.size == 0:
        return 1.0
    rho = float(np.max(np.abs(np.linalg.eigvals(X @ Z))))
    return float(np.sqrt(1.0 + rho))


def _descriptor_controller(
    Ps: Matrices, cf: CoprimeFactors, Z: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positive-feedback central controller in descriptor form ``E xi' = Ak xi + Bk y``."""
    A, B, C, D = Ps
    X, F = cf.X, cf.F
    n = A.shape[0]
    E = ((1.0 - gamma**2) * np.eye(n) + X @ Z).T
    Ak = E @ (A + B @ F) + gamma**2 * Z @ C.T @ (C + D @ F)
    Bk = gamma**2 * Z @ C.T
    Ck = B.T @ X
    Dk = -D.T
    return E, Ak, Bk, Ck, Dk


def _reduce_descriptor(E, Ak, Bk, Ck, Dk, scale: float) -> Matrices:
    """Eliminate the algebraic part of a descriptor system with singular ``E``.

    A singular value of ``E`` counts as zero below ``RANK_TOL * scale``, ``scale``
    the size of the terms that cancel in ``E`` (``gamma^2`` and ``||XZ||``): at
    ``gamma_min`` the cancellation leaves rounding noise of that relative size,
    also when every direction is algebraic (an optimal controller of order zero).
    Decoupled parts (see :func:`companion.design._matrices.components`) are
    reduced one by one, so a block-diagonal problem keeps a block-diagonal
    controller.
    """
    pattern = Matrices((E != 0) | (Ak != 0), Bk, Ck, Dk)
    parts = components(pattern)
    reduced = []
    removed = 0
    done: dict[PartKey, tuple[Matrices, int]] = {}  # equal parts reduced once
    for states, inputs, outputs in parts:
        rows = states[:, None]
        arrays = (
            E[rows, states],
            Ak[rows, states],
            Bk[rows, inputs],
            Ck[outputs[:, None], states],
            Dk[outputs[:, None], inputs],
        )
        key = part_key(*arrays)
        if key not in done:
            done[key] = _reduce_part(*arrays, scale)
        part, r = done[key]
        reduced.append((part, inputs, outputs))
        removed += r
    if removed == 0:
        raise np.linalg.LinAlgError("E is not singular at gamma_min: no algebraic part")
    return assemble(reduced, Bk.shape[1], Ck.shape[0])


def _reduce_part(E, Ak, Bk, Ck, Dk, scale: float) -> tuple[Matrices, int]:
    """One part of :func:`_reduce_descriptor`: the reduced system and the number of states removed."""
    n = E.shape[0]
    if n == 0:
        return Matrices(Ak, Bk, Ck, Dk), 0
    U, sv, Vt = np.linalg.svd(E)
    k = int(np.sum(sv > RANK_TOL * scale))
    V = Vt.T
    At = U.T @ Ak @ V
    Bt = U.T @ Bk
    Ct = Ck @ V
    A11, A12, A21, A22 = At[:k, :k], At[:k, k:], At[k:, :k], At[k:, k:]
    B1, B2 = Bt[:k], Bt[k:]
    C1, C2 = Ct[:, :k], Ct[:, k:]
    S1 = 1.0 / sv[:k]
    if k == n:
        return Matrices(S1[:, None] * A11, S1[:, None] * B1, C1, Dk), 0
    if np.linalg.cond(A22) > 1e10:
        raise np.linalg.LinAlgError("optimal descriptor controller is impulsive (singular A22)")
    A22i_A21 = np.linalg.solve(A22, A21)
    A22i_B2 = np.linalg.solve(A22, B2)
    Ar = S1[:, None] * (A11 - A12 @ A22i_A21)
    Br = S1[:, None] * (B1 - A12 @ A22i_B2)
    Cr = C1 - C2 @ A22i_A21
    Dr = Dk - C2 @ A22i_B2
    return Matrices(Ar, Br, Cr, Dr), n - k


def _central_controller(Ps: Matrices, cf: CoprimeFactors, Z: np.ndarray, gamma: float) -> Matrices:
    E, Ak, Bk, Ck, Dk = _descriptor_controller(Ps, cf, Z, gamma)
    return Matrices(np.linalg.solve(E, Ak), np.linalg.solve(E, Bk), Ck, Dk)


@one_blas_thread
def loopshape(
    P: ct.StateSpace,
    W1: object = None,
    W2: object = None,
    gamma_factor: float = 1.0,
) -> LoopShapingDesign:
    """McFarlane-Glover H-infinity loop-shaping design on the shaped plant ``Ps = W2 P W1``.

    Parameters
    ----------
    P : StateSpace or TransferFunction
        Plant, p outputs and m inputs, continuous time, stabilisable and
        detectable; stable, unstable, integrating and ``D != 0`` plants are all
        supported.
    W1 : StateSpace, TransferFunction, scalar or array, optional
        Input weight, m x m or 1x1 (repeated on the diagonal), proper, poles in
        the closed left half-plane (integral action ``(s + a)/s`` allowed).
        ``None`` (default) for the identity.
    W2 : StateSpace, TransferFunction, scalar or array, optional
        Output weight, p x p or 1x1, as ``W1``. ``None`` for the identity.
    gamma_factor : float, optional
        ``gamma = gamma_factor * gamma_min``. ``1`` (default) gives the
        reduced-order optimal controller (the paper's designs); above 1 the
        suboptimal central controller (MATLAB's ``ncfsyn`` default is 1.1).

    Returns
    -------
    LoopShapingDesign
        ``K`` (negative feedback on ``Ps``), ``K_physical = W1 K W2``,
        ``gamma_min``, ``b_max = 1/gamma_min`` and the coprime factors.

    Raises
    ------
    ValueError
        Bad dimensions, improper weights or weights with right half-plane
        poles, non-finite data, discrete-time systems, an unstabilisable or
        undetectable shaped plant (the message names the mode), or
        ``gamma_factor < 1``.

    See Also
    --------
    ncf : the normalised coprime factors of the shaped plant.
    stability_margin : ``b(P, K)``, equal to ``b_max`` for the optimal ``K``.
    ffb_controller : the Ff/Fb two-degree-of-freedom controller built on the design.
    loopshape_2dof : the standard two-degree-of-freedom loop-shaping design.

    Examples
    --------
    Skogestad & Postlethwaite (2005), Example 9.3, with integral action in ``W1``:

    >>> import control as ct
    >>> from companion.design import loopshape, stability_margin
    >>> G = ct.tf(200, [10, 1]) * ct.tf(1, [0.05, 1]) ** 2
    >>> design = loopshape(G, ct.tf([1, 2], [1, 0]))
    >>> round(design.gamma_min, 4)
    2.3388
    >>> round(1 / stability_margin(design.Ps, design.K), 4)
    2.3388
    """
    if not np.isfinite(gamma_factor) or gamma_factor < 1.0:
        raise ValueError(f"gamma_factor must be a finite number >= 1, got {gamma_factor}")
    Pm = as_matrices(P, "P")
    p, m = Pm.noutputs, Pm.ninputs
    W1m = as_matrices(np.eye(m) if W1 is None else W1, "W1")
    W2m = as_matrices(np.eye(p) if W2 is None else W2, "W2")
    W1m = expand_scalar(W1m, m)
    W2m = expand_scalar(W2m, p)
    check_weight(W1m, "W1", m)
    check_weight(W2m, "W2", p)
    check_stabilisable_detectable(Pm, "P")
    Ps = shape_plant(Pm, W1m, W2m)
    check_stabilisable_detectable(Ps, "the shaped plant W2 P W1")
    cf = coprime_factors(Ps, "the shaped plant W2 P W1", checked=True)
    Z = filter_riccati(Ps) if Ps.nstates else np.zeros((0, 0))
    gmin = gamma_min_of(cf.X, Z)
    gamma = gamma_factor * gmin
    optimal = False
    if Ps.nstates == 0:
        optimal = gamma_factor == 1.0
        Kpos = Matrices(np.zeros((0, 0)), np.zeros((0, p)), np.zeros((m, 0)), -Ps.D.T)
    elif gamma_factor == 1.0:
        try:
            scale = max(gmin**2, float(np.linalg.norm(cf.X @ Z, 2)))
            Kpos = _reduce_descriptor(*_descriptor_controller(Ps, cf, Z, gmin), scale)
            optimal = True
        except np.linalg.LinAlgError as exc:
            gamma = (1.0 + 1e-6) * gmin
            _log.warning(
                "optimal controller unavailable (%s); using gamma = (1 + 1e-6) gamma_min", exc
            )
            Kpos = _central_controller(Ps, cf, Z, gamma)
    else:
        Kpos = _central_controller(Ps, cf, Z, gamma)
    K = Matrices(Kpos.A, Kpos.B, -Kpos.C, -Kpos.D)
    return LoopShapingDesign(
        _P=Pm,
        _W1=W1m,
        _W2=W2m,
        _Ps=Ps,
        factors=cf,
        _K=K,
        gamma=gamma,
        gamma_min=gmin,
        b_max=1.0 / gmin,
        optimal=optimal,
    )
