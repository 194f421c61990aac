"""Robust stability margin ``b(P, K)`` of a negative-feedback loop (as MATLAB's ``ncfmargin``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.design._blas import one_blas_thread
from companion.design.interconnect import four_block
from companion.design.norms import hinf_norm_matrices
from companion.design.validate import as_matrices

if TYPE_CHECKING:
    import control as ct


@one_blas_thread
def stability_margin(P: ct.StateSpace, K: ct.StateSpace) -> float:
    """Normalised coprime-factor stability margin ``b(P, K)`` for negative feedback ``u = -K y``.

    Parameters
    ----------
    P : StateSpace or TransferFunction
        Plant, p outputs, m inputs, continuous time.
    K : StateSpace, TransferFunction or array
        Controller, m outputs, p inputs.

    Returns
    -------
    float
        ``b = 1 / ||[P; I] (I + K P)^-1 [K, I]||_inf`` in ``[0, 1]``; 0 when the
        loop is unstable. ``1/b`` is the loop-shaping ``gamma`` achieved by ``K``.

    Raises
    ------
    ValueError
        Dimension mismatch or non-finite data.

    See Also
    --------
    loopshape : the controller with the largest ``b``, ``b_max``.
    nugap : ``delta_nu(P, P2) < b(P, K)`` guarantees that ``K`` stabilises ``P2``.

    Examples
    --------
    MATLAB ``ncfmargin`` help: ``p = 4/(s - 0.001)`` with ``C = 1`` gives 0.7069.

    >>> import control as ct
    >>> from companion.design import stability_margin
    >>> round(stability_margin(ct.tf(4, [1, -0.001]), ct.tf(1, 1)), 4)
    0.7069
    """
    Pm, Km = as_matrices(P, "P"), as_matrices(K, "K")
    if Km.noutputs != Pm.ninputs or Km.ninputs != Pm.noutputs:
        raise ValueError(
            f"K must be {Pm.ninputs}x{Pm.noutputs} for a {Pm.noutputs}x{Pm.ninputs} plant, "
            f"got {Km.noutputs}x{Km.ninputs}"
        )
    value, _ = hinf_norm_matrices(four_block(Pm, Km))
    return 0.0 if not math.isfinite(value) else 1.0 / value
