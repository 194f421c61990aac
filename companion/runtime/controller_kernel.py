"""Compiled (numba) state-space updates of the discrete Ff/Fb controller, one call each.

The same arithmetic as :class:`companion.design.discretise.DiscreteStateSpace`
(``y = C x + D u``, ``x <- A x + B u``) with the deviation coordinates and the
anti-windup correction of :class:`companion.runtime.controller.FfFbCore`
folded in, on float64 numpy arrays: at the loop rate the generic numpy calls on
these small matrices cost more than their arithmetic.

This module imports numba; :class:`~companion.runtime.controller.FfFbCore`
imports it when built (``cache=True``: compiled once per install, in
``__pycache__``).
"""

from __future__ import annotations

import numba
import numpy as np

#: Floating-point flags of the products: sums may be reordered (vectorised, as BLAS
#: does) and fused into multiply-adds; no other fast-math assumption (NaN and
#: infinity propagate as usual).
_REASSOCIATE = {"reassoc", "contract"}


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def controller_output(C, D, x, r, y, offset, e, u):
    """``u = C x + D e`` with ``e = [r - offset; y - offset]`` (``e`` and ``u`` written in place).

    ``r``, ``y``, ``offset`` have ``p`` entries, ``e`` has ``2 p``.
    """
    p = r.shape[0]
    for i in range(p):
        e[i] = r[i] - offset[i]
        e[p + i] = y[i] - offset[i]
    m, n, q = C.shape[0], C.shape[1], D.shape[1]
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += C[i, j] * x[j]
        for j in range(q):
            s += D[i, j] * e[j]
        u[i] = s


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def controller_advance(A, B, x, e, L, u, u_achieved):
    """``x <- A x + B e + L (u_achieved - u)`` in place (the back-calculation correction).

    ``L`` has as many columns as ``u``, or none (no anti-windup). The correction is
    skipped when ``u_achieved == u`` (no saturation: the designed update unchanged).
    """
    n, q = A.shape[0], B.shape[1]
    nl = L.shape[1]
    saturated = False
    for i in range(nl):
        if u_achieved[i] != u[i]:
            saturated = True
    xn = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x[j]
        for j in range(q):
            s += B[i, j] * e[j]
        xn[i] = s
    if saturated:
        for i in range(n):
            c = 0.0
            for j in range(nl):
                c += L[i, j] * (u_achieved[j] - u[j])
            xn[i] += c
    for i in range(n):
        x[i] = xn[i]


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def state_space_step(A, B, C, D, x, u, y):
    """``y = C x + D u``, then ``x <- A x + B u``; ``x`` and ``y`` written in place."""
    n, q, m = A.shape[0], B.shape[1], C.shape[0]
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += C[i, j] * x[j]
        for j in range(q):
            s += D[i, j] * u[j]
        y[i] = s
    xn = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x[j]
        for j in range(q):
            s += B[i, j] * u[j]
        xn[i] = s
    for i in range(n):
        x[i] = xn[i]
