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


#: The arrays of a core's packed state (:attr:`companion.runtime.controller.FfFbCore.kernel_state`),
#: in the order of its ``index``: the controller's ``C``, ``D``, state ``x``, the deviation
#: origin ``offset``, the work ``e``, the nominal outputs ``y_nom``, ``y_fed`` and their ring
#: ``history``, the controller's ``A``, ``B``, the anti-windup gain ``L``, the nominal model's
#: ``nA``, ``nB``, ``nC``, ``nD`` and state ``nx``.
CORE_ARRAYS = (
    "C", "D", "x", "offset", "e", "y_nom", "y_fed", "history",
    "A", "B", "L", "nA", "nB", "nC", "nD", "nx",
)  # fmt: skip
#: Entries of a packed core's ``index`` after the arrays' ``(start, rows, columns)``: the
#: whole steps ``n`` of the delay and whether the nominal output is delay-matched (0/1); the
#: delay's fraction ``f`` is ``values[0]``.
CORE_DELAY_STEPS, CORE_DELAYED = 3 * len(CORE_ARRAYS), 3 * len(CORE_ARRAYS) + 1


def pack_core(arrays, delay_steps, delay_fraction, delayed):
    """A core's packed state ``(values, index)``: the float64 ``arrays`` of
    :data:`CORE_ARRAYS` (vectors and matrices) copied one after the other into ``values``
    (after the delay's fraction, ``values[0]``), and ``index`` (int64) their
    ``(start, rows, columns)`` (a vector: ``columns`` 0), then the delay's whole steps and
    ``delayed``. Plain numpy (no numba): :func:`core_parts` reads it back as views."""
    arrays = [np.asarray(a, dtype=np.float64) for a in arrays]
    sizes = [a.size for a in arrays]
    values = np.empty(1 + sum(sizes))
    values[0] = delay_fraction
    index = np.zeros(3 * len(arrays) + 2, dtype=np.int64)
    start = 1
    for i, a in enumerate(arrays):
        values[start : start + a.size] = np.ravel(a)
        rows, cols = (a.shape[0], 0) if a.ndim == 1 else a.shape
        index[3 * i : 3 * i + 3] = start, rows, cols
        start += a.size
    index[CORE_DELAY_STEPS] = delay_steps
    index[CORE_DELAYED] = 1 if delayed else 0
    return values, index


@numba.njit(cache=True)
def _vector(values, index, i):
    """Array ``i`` of a packed core (a vector), a view of ``values``."""
    start = index[3 * i]
    return values[start : start + index[3 * i + 1]]


@numba.njit(cache=True)
def _matrix(values, index, i):
    """Array ``i`` of a packed core (a matrix, C order), a view of ``values``."""
    start, rows, cols = index[3 * i], index[3 * i + 1], index[3 * i + 2]
    return values[start : start + rows * cols].reshape((rows, cols))


@numba.njit(cache=True)
def core_parts(core):
    """The packed core ``(values, index)`` (:func:`pack_core`) as its arrays (views of
    ``values``) and scalars: ``(C, D, x, offset, e, rd, y_nom, y_fed, history, n, f,
    delayed, A, B, L, nA, nB, nC, nD, nx)``, ``rd`` the first ``p`` entries of ``e`` (the
    reference's deviation, the nominal model's input)."""
    values, index = core
    e = _vector(values, index, 4)
    offset = _vector(values, index, 3)
    return (
        _matrix(values, index, 0), _matrix(values, index, 1), _vector(values, index, 2),
        offset, e, e[: offset.shape[0]], _vector(values, index, 5), _vector(values, index, 6),
        _matrix(values, index, 7), index[CORE_DELAY_STEPS], values[0],
        index[CORE_DELAYED] != 0, _matrix(values, index, 8), _matrix(values, index, 9),
        _matrix(values, index, 10), _matrix(values, index, 11), _matrix(values, index, 12),
        _matrix(values, index, 13), _matrix(values, index, 14), _vector(values, index, 15),
    )  # fmt: skip


@numba.njit(cache=True)
def core_output(core, r, y, k, u):
    """The Ff/Fb core's output ``u`` (written in place) for reference ``r`` and measured ``y``.

    ``core`` is :attr:`companion.runtime.controller.FfFbCore.kernel_state` (its matrices,
    states and work arrays packed, :func:`core_parts`), ``k`` the delay-matched step count:
    :func:`parts_output` on its parts.
    """
    parts_output(core_parts(core), r, y, k, u)


@numba.njit(cache=True)
def parts_output(parts, r, y, k, u):
    """:func:`core_output` on the core's :func:`core_parts` (a caller that unpacks them
    once per step). With a delay-matched nominal output the nominal model is stepped on
    ``r`` first and the controller fed :func:`delay_matched_output`'s ``y_fed``; else
    :func:`controller_output` on ``y`` alone.
    """
    C, D, x, offset, e, rd, y_nom, y_fed, history, n, f, delayed, A, B, L, nA, nB, nC, nD, nx = (
        parts
    )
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
    (physical units): :func:`parts_nominal` on the packed ``core``'s parts."""
    parts_nominal(core_parts(core), y_nominal)


@numba.njit(cache=True)
def parts_nominal(parts, y_nominal):
    """:func:`nominal_output` on the core's :func:`core_parts`. Delay-matched: the output
    :func:`parts_output` already stepped; else the nominal model is stepped now, on the
    reference's deviation :func:`parts_output` left in ``rd``."""
    C, D, x, offset, e, rd, y_nom, y_fed, history, n, f, delayed, A, B, L, nA, nB, nC, nD, nx = (
        parts
    )
    if delayed:
        for i in range(y_nominal.shape[0]):
            y_nominal[i] = y_nom[i] + offset[i]
    else:
        state_space_step(nA, nB, nC, nD, nx, rd, y_nominal)
        for i in range(y_nominal.shape[0]):
            y_nominal[i] += offset[i]
