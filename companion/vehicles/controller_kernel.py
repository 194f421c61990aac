"""Compiled (numba) state-space updates of the discrete Ff/Fb controller, one call each.

The one implementation of the discrete state-space update (``y = C x + D u``,
``x <- A x + B u``) on the matrices and state of
:class:`companion.design.discretise.DiscreteStateSpace`, with the deviation
coordinates and the anti-windup correction of
:class:`companion.runtime.controller.FfFbCore` folded in, and the
delay-matched feedback input (:func:`delay_matched_output`), on float64 numpy arrays: at the loop rate the generic numpy calls on these small matrices cost
more than their arithmetic.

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
def _affine(M, x, N, v, out):
    """``out = M x + N v``, row by row (``out`` written in place, not aliasing ``x`` or ``v``)."""
    m, n, q = M.shape[0], M.shape[1], N.shape[1]
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += M[i, j] * x[j]
        for j in range(q):
            s += N[i, j] * v[j]
        out[i] = s


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def controller_output(C, D, x, r, y, offset, e, u):
    """``u = C x + D e`` with ``e = [r - offset; y - offset]`` (``e`` and ``u`` written in place).

    ``r``, ``y``, ``offset`` have ``p`` entries, ``e`` has ``2 p``.
    """
    p = r.shape[0]
    for i in range(p):
        e[i] = r[i] - offset[i]
        e[p + i] = y[i] - offset[i]
    _affine(C, x, D, e, u)


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def controller_advance(A, B, x, e, L, u, u_achieved):
    """``x <- A x + B e + L (u_achieved - u)`` in place (the back-calculation correction).

    ``L`` has as many columns as ``u``, or none (no anti-windup). The correction is
    skipped when ``u_achieved == u`` (no saturation: the designed update unchanged).
    """
    n = A.shape[0]
    nl = L.shape[1]
    saturated = False
    for i in range(nl):
        if u_achieved[i] != u[i]:
            saturated = True
    xn = np.empty(n)
    _affine(A, x, B, e, xn)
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
    _affine(C, x, D, u, y)
    n = A.shape[0]
    xn = np.empty(n)
    _affine(A, x, B, u, xn)
    for i in range(n):
        x[i] = xn[i]


@numba.njit(cache=True, fastmath=_REASSOCIATE)
def delay_matched_output(history, k, n, f, y_nom, y, y_fed):
    """The measured output the controller is fed when its nominal output is delay-matched.

    ``y_fed = y + (y_nom[k] - y_nom(k - n - f))``: ``history`` (``n + 2`` rows of ``p``)
    is a ring of the nominal outputs (deviation coordinates), row ``k % (n + 2)`` is
    written with ``y_nom`` (step ``k``'s); the delayed output is the linear interpolation
    ``(1 - f) y_nom[k - n] + f y_nom[k - n - 1]`` (``0 <= f < 1``; rows never written
    are the zeros of the rest before the run). ``y_fed`` written in place.
    """
    m, p = history.shape
    i = k % m
    for j in range(p):
        history[i, j] = y_nom[j]
    a = (k - n + m) % m
    b = (k - n - 1 + m) % m
    for j in range(p):
        delayed = (1.0 - f) * history[a, j] + f * history[b, j]
        y_fed[j] = y[j] + (y_nom[j] - delayed)


@numba.njit(cache=True)
def core_output(core, r, y, k, u):
    """The Ff/Fb core's output ``u`` (written in place) for reference ``r`` and measured ``y``.

    ``core`` is :attr:`companion.runtime.controller.FfFbCore.kernel_state` (its matrices,
    states and work arrays, in that tuple's order), ``k`` the delay-matched step count.
    With a delay-matched nominal output the nominal model is stepped on ``r`` first and
    the controller fed :func:`delay_matched_output`'s ``y_fed``; else :func:`controller_output`
    on ``y`` alone.
    """
    C, D, x, offset, e, rd, y_nom, y_fed, history, n, f, delayed, A, B, L, nA, nB, nC, nD, nx = core
    if delayed:
        for i in range(rd.shape[0]):
            rd[i] = r[i] - offset[i]
        state_space_step(nA, nB, nC, nD, nx, rd, y_nom)
        delay_matched_output(history, k, n, f, y_nom, y, y_fed)
        controller_output(C, D, x, r, y_fed, offset, e, u)
    else:
        controller_output(C, D, x, r, y, offset, e, u)


@numba.njit(cache=True)
def nominal_output(core, y_nominal):
    """The nominal response of the step :func:`core_output` computed, into ``y_nominal``
    (physical units: the model's output plus the deviation origin). Delay-matched: the
    output :func:`core_output` already stepped; else the nominal model is stepped now, on
    the reference's deviation :func:`core_output` left in ``rd``."""
    C, D, x, offset, e, rd, y_nom, y_fed, history, n, f, delayed, A, B, L, nA, nB, nC, nD, nx = core
    if delayed:
        for i in range(y_nominal.shape[0]):
            y_nominal[i] = y_nom[i] + offset[i]
    else:
        state_space_step(nA, nB, nC, nD, nx, rd, y_nominal)
        for i in range(y_nominal.shape[0]):
            y_nominal[i] += offset[i]
