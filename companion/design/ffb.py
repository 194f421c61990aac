"""The combined feedforward/feedback (Ff/Fb) two-degree-of-freedom controller.

Control law in shaped coordinates (negative feedback ``K`` from
:func:`companion.design.loopshape`):

    u_s = X r_s + K (Y r_s - y_s),   X = M_s F Fh,   Y = N_s F Fl

With ``Fl = Fh = I`` the exact closed loop is ``[y_s; u_s] = [N_s; M_s] F r_s``
(docs/method.md Eq. 4-7): ``K`` cancels. Feedback-only (the baseline) is ``X = 0``,
``Y = I`` with the same ``K``.

Reference coordinates. The user's reference ``r`` is in physical output units;
the shaped reference is ``r_s = W2 r`` (the shaped output is ``W2 y``), so the
physical loop is ``u = W1 [X + K Y, -K] [W2 r; W2 y]``.

Choice of ``F`` (m x p constant, ``N_s(0) F = I``). Default: the Moore-Penrose
right inverse ``F = N_s(0)^+``, the minimum-norm solution (least DC actuator
effort for a given reference among all right inverses); for square plants the
ordinary inverse. With ``r_s = W2 r`` the physical DC gain is
``W2(0)^-1 N_s(0) F W2(0) = I``. For the paper's integrating plants ``M_s(0) = 0``
and normalisation make ``N_s(0)`` unitary, so ``F = N_s(0)^-1`` is exactly the
sign/phase correction the paper's filters provide; for other plants it also
fixes the DC gain. When the paper's filters ``Fl``, ``Fh`` are given explicitly
``F`` defaults to the identity for square plants (the paper's recipe).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import (
    Matrices,
    append,
    dcgain,
    expand_scalar,
    scale_input,
    series,
    static,
    vstack,
)
from companion.design.interconnect import closed_loop, two_dof_controller
from companion.design.loopshaping import LoopShapingDesign
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct

Mode = Literal["ffb", "fb"]


@dataclass(frozen=True)
class FfFbController:
    """A two-degree-of-freedom controller built from a loop-shaping design.

    Attributes:
        design: the :class:`LoopShapingDesign` (``K``, weights, factors).
        mode: ``"ffb"`` (``X = M_s F Fh``, ``Y = N_s F Fl``) or ``"fb"`` (``X = 0``, ``Y = I``).
        F: the constant m x p reference map (identity-free for ``"fb"``).
    """

    design: LoopShapingDesign
    mode: Mode
    F: np.ndarray
    _Q: Matrices

    @property
    def ninputs(self) -> int:
        return self.design._P.ninputs

    @property
    def noutputs(self) -> int:
        return self.design._P.noutputs

    @property
    def X(self) -> ct.StateSpace:
        m = self.ninputs
        return Matrices(self._Q.A, self._Q.B, self._Q.C[:m], self._Q.D[:m]).to_statespace()

    @property
    def Y(self) -> ct.StateSpace:
        m = self.ninputs
        return Matrices(self._Q.A, self._Q.B, self._Q.C[m:], self._Q.D[m:]).to_statespace()

    def controller_shaped_matrices(self) -> Matrices:
        """``u_s = C_s [r_s; y_s]``."""
        return two_dof_controller(self.design._K, self._Q, self.ninputs)

    def controller_physical_matrices(self) -> Matrices:
        """``u = W1 C_s [W2 r; W2 y]``: physical reference and output in, physical input out."""
        d = self.design
        return series(d._W1, series(self.controller_shaped_matrices(), append(d._W2, d._W2)))

    def split_physical_matrices(self) -> tuple[Matrices, Matrices]:
        """The Ff/Fb law split at its nominal output, in physical units.

        ``u = U_ff r + U_fb (y_nom - y)`` with ``y_nom`` the nominal response
        (:meth:`nominal_response_matrices`): ``U_ff = W1 X W2`` and
        ``U_fb = W1 K W2``. Connected so (``y_nom`` undelayed) it is the transfer
        function of :meth:`controller_physical_matrices`, since
        ``W1 K W2 W2^-1 Y W2 = W1 K Y W2``; with ``y_nom`` delayed it is the
        delay-matched wiring of :class:`companion.runtime.controller.FfFbCore`.

        Returns
        -------
        feedforward : Matrices
            ``U_ff``: ``r`` (p, physical) -> ``u`` (m, physical).
        feedback : Matrices
            ``U_fb``: ``y_nom - y`` (p, physical) -> ``u`` (m, physical).

        Raises
        ------
        ValueError
            For the feedback-only controller (``mode="fb"``), which has no nominal output.
        """
        if self.mode != "ffb":
            raise ValueError("feedback only (mode 'fb') has no nominal output to split at")
        d, m = self.design, self.ninputs
        X = Matrices(self._Q.A, self._Q.B, self._Q.C[:m], self._Q.D[:m])
        feedforward = series(d._W1, series(X, d._W2))
        feedback = series(d._W1, series(d._K, d._W2))
        return feedforward, feedback

    def controller_physical(self) -> ct.StateSpace:
        """Continuous ``StateSpace``: inputs ``[r (p); y (p)]`` physical, output ``u`` (m) physical."""
        return self.controller_physical_matrices().to_statespace()

    def closed_loop_matrices(
        self, coordinates: Literal["shaped", "physical"] = "physical"
    ) -> Matrices:
        """Exact closed loop (Eq. 9) ``r -> [y; u]`` in shaped or physical coordinates."""
        d = self.design
        if coordinates == "shaped":
            return closed_loop(d._Ps, self.controller_shaped_matrices())
        if coordinates == "physical":
            return closed_loop(d._P, self.controller_physical_matrices())
        raise ValueError(f"coordinates must be 'shaped' or 'physical', got {coordinates!r}")

    def closed_loop(self, coordinates: Literal["shaped", "physical"] = "physical") -> ct.StateSpace:
        """Exact closed loop ``r -> [y; u]`` (p + m outputs) as a continuous ``StateSpace``.

        ``"physical"``: reference and output in the plant's units, ``u`` the plant input;
        ``"shaped"``: ``r_s``, ``y_s = W2 y``, ``u_s`` (the input of ``Ps``).
        """
        return self.closed_loop_matrices(coordinates).to_statespace()

    def nominal_response_matrices(self) -> Matrices:
        """The designed response ``r -> y`` (physical units) of the nominal linear loop.

        For Ff/Fb with a static ``W2`` this is ``W2^-1 N_s F Fl W2`` directly (its
        minimal form); otherwise the ``y`` rows of the exact physical closed loop.
        """
        d, p = self.design, self.noutputs
        if self.mode == "ffb" and d._W2.nstates == 0:
            W2 = d._W2.D
            Y = Matrices(self._Q.A, self._Q.B, self._Q.C[self.ninputs :], self._Q.D[self.ninputs :])
            return series(static(np.linalg.inv(W2)), series(Y, static(W2)))
        cl = self.closed_loop_matrices("physical")
        return Matrices(cl.A, cl.B, cl.C[:p], cl.D[:p])

    def nominal_response(self) -> ct.StateSpace:
        """Continuous ``StateSpace`` ``r -> y_nominal`` (p x p), physical units."""
        return self.nominal_response_matrices().to_statespace()


def default_F(design: LoopShapingDesign) -> np.ndarray:
    """``F = N_s(0)^+`` (minimum-norm right inverse); ValueError if ``N_s(0)`` lacks full row rank."""
    N0 = dcgain(design.factors.N)
    p = N0.shape[0]
    sv = np.linalg.svd(N0, compute_uv=False)
    if sv.size < p or sv[-1] <= 1e-9 * max(1.0, sv[0]):
        raise ValueError(
            "N_s(0) does not have full row rank (the shaped plant has a transmission zero at s = 0): "
            "no constant F gives unit DC tracking gain"
        )
    # The ordinary inverse for square N_s(0) keeps exact zeros (decoupled channels stay decoupled).
    return np.linalg.inv(N0) if N0.shape[0] == N0.shape[1] else np.linalg.pinv(N0)


def _as_filter(f: object, size: int, name: str) -> Matrices:
    sys = expand_scalar(as_matrices(f, name), size)
    if sys.ninputs != size or sys.noutputs != size:
        raise ValueError(
            f"{name} must be scalar or {size}x{size}, got {sys.noutputs}x{sys.ninputs}"
        )
    if sys.nstates and np.any(np.linalg.eigvals(sys.A).real >= 0):
        raise ValueError(f"{name} is unstable")
    return sys


@one_blas_thread
def ffb_controller(
    design: LoopShapingDesign,
    F: np.ndarray | None = None,
    Fl: object = None,
    Fh: object = None,
    mode: Mode = "ffb",
) -> FfFbController:
    """Build the Ff/Fb controller (or, with ``mode="fb"``, feedback only) from ``design``.

    Parameters
    ----------
    design : LoopShapingDesign
        Result of :func:`loopshape`.
    F : array, optional
        Constant m x p map with ``N_s(0) F = I``; default ``N_s(0)^-1`` (square)
        or ``N_s(0)^+`` (identity for square plants when ``Fl``/``Fh`` are given).
    Fl : optional
        Low-pass phase compensator on the ``N_s`` path (scalar or p x p), e.g.
        the paper's ``-1/(0.01 s + 1)``.
    Fh : optional
        High-pass phase compensator on the ``M_s`` path, e.g. ``-s^2/(s^2 + 0.2 s + 0.01)``.
    mode : {"ffb", "fb"}
        ``"fb"``: ``X = 0``, ``Y = I`` (``F``, ``Fl``, ``Fh`` unused).

    Returns
    -------
    FfFbController
        ``controller_physical()`` (inputs ``[r; y]``, output ``u``),
        ``closed_loop(coordinates)``, ``nominal_response()``.

    Raises
    ------
    ValueError
        Wrong dimensions of ``F``/``Fl``/``Fh``, ``N_s(0)`` without full row rank,
        unstable filters, unknown mode.

    See Also
    --------
    loopshape : the design this builds on.
    loopshape_2dof : the standard two-degree-of-freedom alternative.

    Examples
    --------
    >>> import control as ct
    >>> from companion.design import ffb_controller, hinf_norm, loopshape
    >>> design = loopshape(ct.tf(1, [1, 0, 0]), ct.tf([10.5, 6.3], [1, 8]))
    >>> ctrl = ffb_controller(design)
    >>> T = ctrl.closed_loop("shaped")  # r_s -> [y_s; u_s] = [N_s; M_s] F r_s
    >>> round(hinf_norm(T[0, 0])[0], 9)
    1.0
    """
    m, p = design._P.ninputs, design._P.noutputs
    if mode == "fb":
        Q = static(np.vstack([np.zeros((m, p)), np.eye(p)]))
        return FfFbController(design=design, mode="fb", F=np.zeros((m, p)), _Q=Q)
    if mode != "ffb":
        raise ValueError(f"mode must be 'ffb' or 'fb', got {mode!r}")
    if F is None:
        F = np.eye(m) if (Fl is not None or Fh is not None) and m == p else default_F(design)
    F = np.atleast_2d(np.asarray(F, dtype=float))
    if F.shape != (m, p):
        raise ValueError(f"F must be {m}x{p}, got {F.shape[0]}x{F.shape[1]}")
    factors = design.factors.factors  # [M_s; N_s], one realisation
    if Fl is None and Fh is None:
        Q = scale_input(factors, F)
    else:
        fl = _as_filter(1.0 if Fl is None else Fl, p, "Fl")
        fh = _as_filter(1.0 if Fh is None else Fh, p, "Fh")
        cf = design.factors
        X = series(cf.M, series(static(F), fh))
        Y = series(cf.N, series(static(F), fl))
        Q = vstack(X, Y)
    return FfFbController(design=design, mode="ffb", F=F, _Q=Q)
