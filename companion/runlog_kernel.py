"""Compiled (numba) copy of one control step's figures into a :class:`~companion.runlog.RunLogBuilder` row.

One call per control step instead of a numpy slice assignment per column
group: the same numbers (float64 copies; the booleans of ``saturated`` and
``failsafe`` as 1.0 and 0.0, as numpy's assignment makes them). The vectors may
have any layout (the signature is explicit: no compilation in a flight); lengths
that do not fit the row are refused, not written.

This module imports numba; ``cache=True`` keeps the compiled code in
``__pycache__``.
"""

from __future__ import annotations

import numba
from numba import types

_VEC = types.Array(types.float64, 1, "A")
_ROW_SIGNATURE = types.boolean(
    types.Array(types.float64, 2, "C"),  # rows
    types.int64,  # row index
    types.float64,  # t
    _VEC,  # r
    _VEC,  # y
    _VEC,  # y_nominal
    _VEC,  # command
    types.Array(types.boolean, 1, "A"),  # saturated
    _VEC,  # actuator_state
    types.boolean,  # failsafe
    types.float64,  # step_us
    types.float64,  # latency_us
)


@numba.njit(_ROW_SIGNATURE, cache=True)
def write_sample(
    rows, n, t, r, y, y_nominal, command, saturated, actuator_state, failsafe, step_us, latency_us
):  # pragma: no cover - compiled
    """``rows[n] = [t | r | y | y_nominal | command | saturated | actuator_state | failsafe |
    step_us | latency_us]`` (p = ``len(r)``, m = ``len(command)``).

    Returns False, writing nothing, when the lengths do not fit the row (``y`` and
    ``y_nominal`` of p, ``saturated`` and ``actuator_state`` of m, ``1 + 3 p + 3 m + 3``
    columns) or ``n`` is not a row.
    """
    p, m = r.shape[0], command.shape[0]
    if (
        y.shape[0] != p
        or y_nominal.shape[0] != p
        or saturated.shape[0] != m
        or actuator_state.shape[0] != m
        or rows.shape[1] != 1 + 3 * p + 3 * m + 3
        or not 0 <= n < rows.shape[0]
    ):
        return False
    row = rows[n]
    row[0] = t
    k = 1
    for v in (r, y, y_nominal, command):
        for j in range(v.shape[0]):
            row[k] = v[j]
            k += 1
    for j in range(saturated.shape[0]):
        row[k] = 1.0 if saturated[j] else 0.0
        k += 1
    for j in range(actuator_state.shape[0]):
        row[k] = actuator_state[j]
        k += 1
    row[k] = 1.0 if failsafe else 0.0
    row[k + 1] = step_us
    row[k + 2] = latency_us
    return True
