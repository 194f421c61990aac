"""The standard two-degree-of-freedom H-infinity loop-shaping design (pure math, no I/O).

Hoyle, Hyde & Limebeer, "An H-infinity approach to two degree of freedom
design", Proc. 30th IEEE CDC, 1991; Limebeer, Kasenally & Perkins, "On the
design of robust two degree of freedom controllers", Automatica 29(1), 1993;
Skogestad & Postlethwaite, *Multivariable Feedback Control* (2nd ed., 2005),
section 9.4.3. RobustAndOptimalControl.jl has it as ``glover_mcfarlane_2dof``.

The controller ``u_s = K1 r_s + K2 y_s`` (positive feedback ``K2``) on the
shaped plant ``Ps = M~^-1 N~`` (normalised left coprime factors) minimises
``gamma`` in

    || [ rho (I - K2 Ps)^-1 K1          K2 (I - Ps K2)^-1 M~^-1 ] ||
    || [ rho (I - Ps K2)^-1 Ps K1       (I - Ps K2)^-1 M~^-1    ] ||  <= gamma
    || [ rho^2 ((I - Ps K2)^-1 Ps K1 - T_ref)   rho (I - Ps K2)^-1 M~^-1 ] ||_inf

from ``[r; phi]`` (reference, coprime-factor perturbation) to ``[u_s; y_s; e]``.
The right-hand column is the robust stabilisation of the one-degree-of-freedom
design (``gamma >= gamma_min``); the bottom-left block bounds the
model-matching error ``||T_ry - T_ref||_inf <= gamma / rho^2``: ``rho`` trades
robustness for matching the reference model. ``rho = 0`` gives back the
one-degree-of-freedom problem.

Generalised plant (states ``[x; x_ref]``; ``L = -(B D' + Z C') S^-1``,
``S = I + D D'``, ``Z`` the filter Riccati solution, so that
``M~^-1 = (A, -L S^1/2, C, S^1/2)`` shares the realisation of ``Ps``)::

    x'     = A x - L S^1/2 phi + B u_s
    x_ref' = A_ref x_ref + B_ref r
    z      = [u_s;  y_s;  rho (y_s - rho T_ref r)]
    v      = [rho r;  y_s],     y_s = C x + S^1/2 phi + D u_s

solved with python-control's ``hinfsyn`` (SLICOT ``sb10ad``), part by part
when the problem is a direct sum of decoupled channels. The implemented
controller feeds the reference without ``rho`` and with the constant
prescaling ``W_i = T_0(0)^-1 T_ref(0)`` (Skogestad & Postlethwaite section 9.4.3),
``T_0 = (I - Ps K2)^-1 Ps K1``, so that the steady-state gain is exactly
``T_ref(0)``. In physical units ``u = W1 [K1 W_i, K2] [W2 r; W2 y]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from slycot import sb10ad

from companion.design._blas import one_blas_thread
from companion.design._matrices import (
    Matrices,
    append,
    assemble,
    components,
    dcgain,
    scale_input,
    series,
    subsystem,
)
from companion.design.ffb import ffb_controller
from companion.design.interconnect import closed_loop
from companion.design.loopshaping import LoopShapingDesign, loopshape
from companion.design.ncf import filter_riccati
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct

Coordinates = Literal["shaped", "physical"]

#: The controller is the central one at ``GAMMA_FACTOR`` times the optimal ``gamma``.
GAMMA_FACTOR = 1.05
#: Relative accuracy of the bisection for the optimal ``gamma``.
GAMMA_RTOL = 1e-4


@dataclass(frozen=True)
class TwoDofDesign:
    """Result of :func:`loopshape_2dof`.

    Attributes
    ----------
    design : LoopShapingDesign
        The one-degree-of-freedom design on the same shaped plant (weights, ``Ps``,
        ``gamma_min``); its ``K`` is not part of this controller.
    rho : float
        The model-matching weight.
    gamma : float
        Achieved H-infinity bound of the generalised problem (``>= design.gamma_min``).
    Tref : StateSpace
        The reference model in shaped coordinates (``r_s -> y_s``).
    K_feedback : StateSpace
        The feedback part ``-K2`` in the negative-feedback convention ``u_s = -K_feedback y_s``.
    """

    design: LoopShapingDesign
    rho: float
    gamma: float
    _K: Matrices  # shaped, inputs [r_s; y_s], output u_s, reference path K1 W_i
    _Tref: Matrices

    @property
    def ninputs(self) -> int:
        return self.design._P.ninputs

    @property
    def noutputs(self) -> int:
        return self.design._P.noutputs

    @property
    def Tref(self) -> ct.StateSpace:
        return self._Tref.to_statespace()

    @property
    def K_feedback(self) -> ct.StateSpace:
        p = self.noutputs
        K = self._K
        return Matrices(K.A, K.B[:, p:], -K.C, -K.D[:, p:]).to_statespace()

    def controller_shaped_matrices(self) -> Matrices:
        """``u_s = [K1 W_i, K2] [r_s; y_s]``."""
        return self._K

    def controller_physical_matrices(self) -> Matrices:
        """``u = W1 [K1 W_i, K2] [W2 r; W2 y]``."""
        d = self.design
        return series(d._W1, series(self._K, append(d._W2, d._W2)))

    def controller_physical(self) -> ct.StateSpace:
        """Continuous ``StateSpace``: inputs ``[r (p); y (p)]`` physical, output ``u`` (m) physical."""
        return self.controller_physical_matrices().to_statespace()

    def closed_loop_matrices(self, coordinates: Coordinates = "physical") -> Matrices:
        """Exact closed loop ``r -> [y; u]`` in shaped or physical coordinates."""
        d = self.design
        if coordinates == "shaped":
            return closed_loop(d._Ps, self._K)
        if coordinates == "physical":
            return closed_loop(d._P, self.controller_physical_matrices())
        raise ValueError(f"coordinates must be 'shaped' or 'physical', got {coordinates!r}")

    def closed_loop(self, coordinates: Coordinates = "physical") -> ct.StateSpace:
        """Exact closed loop ``r -> [y; u]`` as a continuous ``StateSpace``."""
        return self.closed_loop_matrices(coordinates).to_statespace()


def _generalised_plant(Ps: Matrices, Z: np.ndarray, Tref: Matrices, rho: float) -> Matrices:
    """Inputs ``[r; phi; u_s]``, outputs ``[u_s; y_s; e; rho r; y_s]`` (module docstring)."""
    A, B, C, D = Ps
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    S = np.eye(p) + D @ D.T
    w, V = np.linalg.eigh(S)
    Sh = (V * np.sqrt(w)) @ V.T
    L = -np.linalg.solve(S, (B @ D.T + Z @ C.T).T).T
    At, Bt, Ct, Dt = Tref
    nt = At.shape[0]
    Ip, Z_pp, Z_pm = np.eye(p), np.zeros((p, p)), np.zeros((p, m))
    Ag = np.block([[A, np.zeros((n, nt))], [np.zeros((nt, n)), At]])
    Bg = np.block([[np.zeros((n, p)), -L @ Sh, B], [Bt, np.zeros((nt, p)), np.zeros((nt, m))]])
    Cg = np.block(
        [
            [np.zeros((m, n)), np.zeros((m, nt))],
            [C, np.zeros((p, nt))],
            [rho * C, -(rho**2) * Ct],
            [np.zeros((p, n)), np.zeros((p, nt))],
            [C, np.zeros((p, nt))],
        ]
    )
    Dg = np.block(
        [
            [np.zeros((m, p)), np.zeros((m, p)), np.eye(m)],
            [Z_pp, Sh, D],
            [-(rho**2) * Dt, rho * Sh, rho * D],
            [rho * Ip, Z_pp, Z_pm],
            [Z_pp, Sh, D],
        ]
    )
    return Matrices(Ag, Bg, Cg, Dg)


def _central(G: Matrices, ncon: int, nmeas: int, gamma: float) -> Matrices | None:
    """SLICOT ``sb10ad`` (job 4): the central controller for ``gamma``; ``None`` if none exists."""
    A, B, C, D = G
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    try:
        out = sb10ad(n, m, p, ncon, nmeas, gamma, A, B, C, D, job=4)
    except Exception:  # slycot's SlycotArithmeticError: no stabilising controller for gamma
        return None
    return Matrices(*out[1:5])


def _hinfsyn(G: Matrices, ncon: int, nmeas: int, lower: float) -> tuple[Matrices, float]:
    """Bisection for ``gamma_opt`` (relative ``GAMMA_RTOL``), then the central controller at
    ``GAMMA_FACTOR gamma_opt``.

    python-control's ``hinfsyn`` (``sb10ad`` job 3) bisects from ``1e100`` down to
    ``sqrt(eps)`` and returns the controller there, where it is ill-conditioned;
    the usual suboptimal factor keeps it well conditioned. ``lower`` is a known
    lower bound (the one-degree-of-freedom ``gamma_min``).
    """
    hi = 2.0 * lower
    while _central(G, ncon, nmeas, hi) is None:
        hi *= 2.0
        if hi > 1e6 * lower:
            raise ValueError("2-DOF H-infinity synthesis: no stabilising controller found")
    lo = lower * (1.0 - 1e-9)
    while hi - lo > GAMMA_RTOL * hi:
        mid = 0.5 * (lo + hi)
        if _central(G, ncon, nmeas, mid) is None:
            lo = mid
        else:
            hi = mid
    gamma = GAMMA_FACTOR * hi
    K = _central(G, ncon, nmeas, gamma)
    if K is None:  # cannot happen for gamma above an admissible one; kept as a clear error
        raise ValueError(f"2-DOF H-infinity synthesis failed at gamma = {gamma}")
    return K, gamma


def _synthesise(G: Matrices, nw: int, nz: int, lower: float) -> tuple[Matrices, float]:
    """``hinfsyn`` on each decoupled part of ``G``; the controller maps ``v -> u`` (positive feedback)."""
    nu, nv = G.ninputs - nw, G.noutputs - nz
    parts = []
    gamma = 0.0
    for states, inputs, outputs in components(G):
        u_idx, v_idx = inputs[inputs >= nw], outputs[outputs >= nz]
        if u_idx.size == 0 and v_idx.size == 0:
            continue  # exogenous-only part: its map from w to z does not depend on K
        if u_idx.size == 0 or v_idx.size == 0:
            raise ValueError("2-DOF problem: a part of the plant has controls but no measurements")
        sub = subsystem(G, states, inputs, outputs)
        K, gam = _hinfsyn(sub, int(u_idx.size), int(v_idx.size), lower)
        gamma = max(gamma, gam)
        parts.append((K, v_idx - nz, u_idx - nw))
    return assemble(parts, nv, nu), gamma


@one_blas_thread
def loopshape_2dof(
    P: ct.StateSpace,
    W1: object = None,
    W2: object = None,
    Tref: object = None,
    rho: float = 1.0,
) -> TwoDofDesign:
    """Two-degree-of-freedom H-infinity loop shaping (Hoyle, Hyde & Limebeer 1991).

    Parameters
    ----------
    P : StateSpace or TransferFunction
        Plant (p outputs, m inputs), continuous time, as for :func:`loopshape`.
    W1, W2 : optional
        Input and output weights, as for :func:`loopshape`.
    Tref : StateSpace, TransferFunction or array, optional
        Stable p x p reference model in shaped coordinates (``r_s -> y_s``).
        Default: the Ff/Fb controller's nominal response ``N_s F``
        (:func:`ffb_controller`), so that both designs aim at the same response.
    rho : float, optional
        Model-matching weight, > 0 (default 1). Larger ``rho`` matches
        ``Tref`` more closely (``||T_ry - Tref||_inf <= gamma / rho^2``) at
        the cost of a smaller robust stability margin.

    Returns
    -------
    TwoDofDesign
        The controller (``controller_physical()`` with inputs ``[r; y]``), its
        closed loops, ``gamma`` and the feedback part ``K_feedback``.

    Raises
    ------
    ValueError
        ``rho`` not positive and finite, an unstable or wrongly sized ``Tref``,
        a shaped plant with ``D != 0``, or any error of :func:`loopshape`.

    See Also
    --------
    loopshape : the one-degree-of-freedom design (``gamma_min``).
    ffb_controller : the Ff/Fb two-degree-of-freedom controller.

    Examples
    --------
    >>> import control as ct
    >>> from companion.design import loopshape_2dof, stability_margin
    >>> two = loopshape_2dof(ct.tf(1, [1, 0, 0]), ct.tf([10.5, 6.3], [1, 8]), rho=1.0)
    >>> bool(two.gamma >= two.design.gamma_min)
    True
    >>> b = stability_margin(two.design.Ps, two.K_feedback)
    >>> bool(0 < b <= two.design.b_max)
    True
    """
    if not (np.isfinite(rho) and rho > 0):
        raise ValueError(f"rho must be a positive finite number, got {rho}")
    design = loopshape(P, W1, W2)
    Ps = design._Ps
    p, m = Ps.noutputs, Ps.ninputs
    if np.any(Ps.D):
        raise ValueError("loopshape_2dof needs a strictly proper shaped plant (D = 0)")
    if Tref is None:
        ffb = ffb_controller(design)
        Tm = scale_input(design.factors.N, ffb.F)
    else:
        Tm = as_matrices(Tref, "Tref")
    if (Tm.noutputs, Tm.ninputs) != (p, p):
        raise ValueError(f"Tref must be {p}x{p}, got {Tm.noutputs}x{Tm.ninputs}")
    if Tm.nstates and np.any(np.linalg.eigvals(Tm.A).real >= 0):
        raise ValueError("Tref must be stable")
    Z = filter_riccati(Ps) if Ps.nstates else np.zeros((0, 0))
    G = _generalised_plant(Ps, Z, Tm, rho)
    K0, gamma = _synthesise(G, nw=2 * p, nz=m + 2 * p, lower=design.gamma_min)
    # v = [rho r_s; y_s]: the implemented controller takes r_s directly.
    Kr = Matrices(K0.A, K0.B[:, :p], K0.C, K0.D[:, :p])
    Ky = Matrices(K0.A, K0.B[:, p:], K0.C, K0.D[:, p:])
    Kc = Matrices(K0.A, np.hstack([Kr.B, Ky.B]), K0.C, np.hstack([Kr.D, Ky.D]))
    T0 = dcgain(_ry(Ps, Kc, p))
    Wi = np.linalg.solve(T0, dcgain(Tm))
    Kc = Matrices(
        Kc.A,
        np.hstack([Kc.B[:, :p] @ Wi, Kc.B[:, p:]]),
        Kc.C,
        np.hstack([Kc.D[:, :p] @ Wi, Kc.D[:, p:]]),
    )
    return TwoDofDesign(design=design, rho=float(rho), gamma=gamma, _K=Kc, _Tref=Tm)


def _ry(Ps: Matrices, Kc: Matrices, p: int) -> Matrices:
    cl = closed_loop(Ps, Kc)
    return Matrices(cl.A, cl.B, cl.C[:p], cl.D[:p])
