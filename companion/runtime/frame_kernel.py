"""Compiled (numba) check of a lockstep state frame: the datagram read and the state judged in one call.

The loop's lockstep way (:meth:`companion.runtime.loop.Loop._lockstep_frame`) takes the
state-frame datagram as bytes and needs, before anything changes, both what
:func:`companion.runtime.wire_kernel.parse_state_frame` reads from it and what
:func:`companion.runtime.failsafe.state_problem` says of that state. Here they are one
call: the same two kernels, in that order, on the same arrays (the state's vectors are
views of the parsed vector, as the :class:`~companion.runtime.link.StateFrame` the
general way builds from it).

This module imports numba; ``cache=True`` keeps the compiled code in ``__pycache__``.
"""

from __future__ import annotations

import sys

import numba

from companion.runtime import failsafe as _failsafe
from companion.runtime.wire_kernel import parse_state_frame
from companion.vehicles.compiled import compiled

_state_problem = compiled(sys.modules[_failsafe.__name__]).state_problem
#: :func:`check_state_frame`'s ``problem`` for a datagram that is not a state frame.
NOT_READ = -1


@numba.njit(cache=True)
def check_state_frame(data, plan, vehicle, bits, value, x, limits):  # pragma: no cover - compiled
    """:func:`~companion.runtime.wire_kernel.parse_state_frame` of ``data`` into ``x``, then
    :func:`~companion.runtime.failsafe.state_problem` of the state read (attitude
    ``x[0:3]`` rad, body rates ``x[3:6]`` rad/s, position ``x[6:9]`` m and velocity
    ``x[9:12]`` m/s in the paper's frames, the ``count`` actuator states from
    ``x[12]``) against ``limits`` (tilt rad, rate rad/s, speed m/s, distance m).

    Returns ``(count, time_usec, problem)``: the parse's two answers and the state's
    problem code (:data:`companion.runtime.failsafe.USABLE` for a usable state), or
    :data:`NOT_READ` as the problem when the parse refused the datagram (``count < 0``).
    """
    n, t_us = parse_state_frame(data, plan, vehicle, bits, value, x)
    if n < 0:
        return n, t_us, NOT_READ
    problem = _state_problem(x[0:3], x[3:6], x[6:9], x[9:12], x[12 : 12 + n], limits)
    return n, t_us, problem
