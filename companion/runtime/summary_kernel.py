"""Compiled (numba) arithmetic of the run summary: one call per control step.

:class:`companion.runtime.summary.RunStatistics` keeps, per output channel, the
compensated (Kahan) sum of the squared tracking error, the largest ``|error|``
and the largest ``|y - y_nominal|`` after the settling time, and per actuator
the largest ``|command|``. :func:`accumulate` updates all of them for one
sample, in place, with the same IEEE double operations in the same order as
the element-by-element recurrences they replace (no fast-math: no reordering,
no fused multiply-add), so the figures are bit for bit those recurrences'.

``maximum of |v|`` follows ``numpy.maximum(acc, numpy.abs(v))``: a NaN on either
side wins and stays.

This module imports numba; ``cache=True`` keeps the compiled code in
``__pycache__``.
"""

from __future__ import annotations

import numba
from numba import types

from companion.runlog_kernel import write_sample
from companion.runtime.summary_counts import OK_SAMPLES, SETTLED_SAMPLES, STEPS

_SAMPLE = types.Array(types.float64, 1, "A")  # a sample's vector, any layout
_FIGURES = types.Array(types.float64, 1, "C")
_ACCUMULATE_SIGNATURE = types.boolean(
    types.float64,  # t
    types.float64,  # settle_s
    types.boolean,  # failsafe
    _SAMPLE,  # r
    _SAMPLE,  # y
    _SAMPLE,  # y_nominal
    _SAMPLE,  # command
    types.Array(types.int64, 1, "C"),  # counts
    *([_FIGURES] * 6),  # peak, sq_total, sq_comp, max_error, model_match, scratch
)


def figures_size(p, m):
    """Length of the one float64 array :func:`figure_parts` reads: ``m`` actuators, ``p``
    output channels."""
    return m + 5 * p


@numba.njit(cache=True)
def figure_parts(figures, m):  # pragma: no cover - compiled
    """The running figures kept in one float64 array (:func:`figures_size`) as the vectors
    :func:`accumulate` takes after ``counts``, views of it: ``(peak, sq_total, sq_comp,
    max_error, model_match, scratch)``, the first ``m`` long (actuators), the others
    ``p`` (output channels)."""
    p = (figures.shape[0] - m) // 5
    return (
        figures[:m], figures[m : m + p], figures[m + p : m + 2 * p],
        figures[m + 2 * p : m + 3 * p], figures[m + 3 * p : m + 4 * p],
        figures[m + 4 * p : m + 5 * p],
    )  # fmt: skip


@numba.njit(cache=True)
def max_abs_into(acc, values):  # pragma: no cover - compiled
    """``acc = numpy.maximum(acc, numpy.abs(values))`` in place (NaN wins, as numpy's)."""
    for j in range(values.shape[0]):
        v = abs(values[j])
        m = acc[j]
        if v > m or (v != v and m == m):
            acc[j] = v


@numba.njit(cache=True)
def kahan_add(total, comp, x):  # pragma: no cover - compiled
    """``total += x`` per element with Kahan's compensation ``comp`` (both in place)."""
    for j in range(x.shape[0]):
        y = x[j] - comp[j]
        t = total[j] + y
        comp[j] = (t - total[j]) - y
        total[j] = t


@numba.njit(_ACCUMULATE_SIGNATURE, cache=True)
def accumulate(
    t, settle_s, failsafe, r, y, y_nominal, command,
    counts, peak, sq_total, sq_comp, max_error, model_match, scratch,
):  # pragma: no cover - compiled  # fmt: skip
    """One sample into the running figures (all arrays float64 except ``counts``, int64).

    ``t`` plant time (s); ``r``, ``y``, ``y_nominal`` reference, output and nominal
    output (p); ``command`` actuator setpoints (m, physical units). The peak of
    ``|command|`` and ``counts[STEPS]`` always; outside failsafe the squared error
    (Kahan) and the largest ``|r - y|``, and from ``settle_s`` on the largest
    ``|y - y_nominal|``. ``scratch`` holds p floats. The signature is explicit (sample
    vectors of any layout): nothing is compiled in a flight. Returns False, changing
    nothing, when a vector's length is not p (m for ``command``).
    """
    p = scratch.shape[0]
    if (
        r.shape[0] != p
        or y.shape[0] != p
        or y_nominal.shape[0] != p
        or command.shape[0] != peak.shape[0]
    ):
        return False
    counts[STEPS] += 1
    max_abs_into(peak, command)
    if failsafe:
        return True
    counts[OK_SAMPLES] += 1
    for j in range(p):
        scratch[j] = r[j] - y[j]
    max_abs_into(max_error, scratch)
    for j in range(p):
        scratch[j] = scratch[j] * scratch[j]
    kahan_add(sq_total, sq_comp, scratch)
    if t >= settle_s:
        counts[SETTLED_SAMPLES] += 1
        for j in range(p):
            scratch[j] = y[j] - y_nominal[j]
        max_abs_into(model_match, scratch)
    return True


_RECORD_SIGNATURE = types.int64(
    *_ACCUMULATE_SIGNATURE.args,
    types.Array(types.float64, 2, "C"),  # rows of the recording
    types.int64,  # row index
    types.Array(types.boolean, 1, "A"),  # saturated
    _SAMPLE,  # actuator_state
    types.float64,  # step_us
    types.float64,  # latency_us
)
#: :func:`accumulate_and_record`'s answers: both done, the figures refused the sample (nothing
#: done), the recording refused it (the figures took it).
RECORDED, FIGURES_REFUSED, ROW_REFUSED = 0, 1, 2


@numba.njit(_RECORD_SIGNATURE, cache=True)
def accumulate_and_record(
    t, settle_s, failsafe, r, y, y_nominal, command,
    counts, peak, sq_total, sq_comp, max_error, model_match, scratch,
    rows, n, saturated, actuator_state, step_us, latency_us,
):  # pragma: no cover - compiled  # fmt: skip
    """:func:`accumulate` and then :func:`companion.runlog_kernel.write_sample` of the same
    sample into row ``n`` of ``rows``, in one call (a recording run's step). Returns
    :data:`RECORDED`, :data:`FIGURES_REFUSED` (nothing changed) or :data:`ROW_REFUSED`
    (the figures took the sample, the row is not written)."""
    if not accumulate(
        t, settle_s, failsafe, r, y, y_nominal, command,
        counts, peak, sq_total, sq_comp, max_error, model_match, scratch,
    ):  # fmt: skip
        return FIGURES_REFUSED
    if not write_sample(
        rows, n, t, r, y, y_nominal, command, saturated, actuator_state, failsafe, step_us,
        latency_us,
    ):  # fmt: skip
        return ROW_REFUSED
    return RECORDED
