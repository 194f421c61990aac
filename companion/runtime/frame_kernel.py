"""Compiled (numba) lockstep frame in two calls: the state frame judged, then answered and counted.

The loop's lockstep way (:meth:`companion.runtime.loop.Loop._lockstep_frame`) flies a
plain frame in two compiled calls, with the reference evaluated between them (it needs
the frame's time):

* :func:`check_state_frame`: what :func:`companion.runtime.wire_kernel.parse_state_frame`
  reads from the datagram and what :func:`companion.runtime.failsafe.state_problem` says
  of that state, before anything changes (the state's vectors are views of the parsed
  vector, as the :class:`~companion.runtime.link.StateFrame` the general way builds);
* :func:`trirotor_answer` / :func:`quadrotor_answer`: the law's whole step
  (:mod:`companion.vehicles.law_kernels`), the command's datagram
  (:func:`~companion.runtime.wire_kernel.pack_actuator_controls`) and the step into the
  summary's figures and the recording's row
  (:func:`~companion.runtime.summary_kernel.accumulate`,
  :func:`~companion.runtime.summary_kernel.accumulate_and_record`).

The same kernels, in the order the general way calls them one by one, on the same arrays:
the arithmetic is theirs, not written again. One difference of order: the step is counted
before its command is sent, so the recording's timing columns of the row (the step's cost
and latency, known after the send) are written after it
(:meth:`companion.runtime.summary.RunStatistics.add_counted`).

This module imports numba; ``cache=True`` keeps the compiled code in ``__pycache__``.
"""

from __future__ import annotations

import sys
from typing import Any

import numba
import numpy as np

from companion.runtime import failsafe as _failsafe
from companion.runtime.summary_kernel import (
    FIGURES_REFUSED,
    RECORDED,
    accumulate,
    accumulate_and_record,
    figure_parts,
    figures_size,
)
from companion.runtime.wire_kernel import (
    HIL_FRAME_SIZE,
    pack_actuator_controls,
    parse_state_frame,
    scratch_float32,
)
from companion.vehicles.compiled import compiled
from companion.vehicles.law_kernels import (
    CMD,
    NOMINAL,
    NORMALISED,
    OK,
    OUTPUT,
    quadrotor_step,
    trirotor_step,
)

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


#: The answer kernels' ``counted`` when the step was not counted (the law refused, or the
#: command is one the compiled packer leaves to the general way): nothing was packed.
NOT_COUNTED = -1


@numba.njit(cache=True)
def _count(t, r, y, y_nominal, command, saturated, actuator_state, rows, row, settle_s, counts, figures, m):  # fmt: skip  # pragma: no cover - compiled
    """The step (outside failsafe) into the figures (``figures`` packed for ``m`` actuators,
    :func:`~companion.runtime.summary_kernel.figure_parts`), and into ``rows[row]`` when
    ``row >= 0`` (its timing columns 0 until they are known). Returns the recording
    kernel's answer."""
    peak, sq_total, sq_comp, max_error, model_match, scratch = figure_parts(figures, m)
    if row < 0:
        taken = accumulate(
            t, settle_s, False, r, y, y_nominal, command,
            counts, peak, sq_total, sq_comp, max_error, model_match, scratch,
        )  # fmt: skip
        return RECORDED if taken else FIGURES_REFUSED
    return accumulate_and_record(
        t, settle_s, False, r, y, y_nominal, command,
        counts, peak, sq_total, sq_comp, max_error, model_match, scratch,
        rows, row, saturated, actuator_state, 0.0, 0.0,
    )  # fmt: skip


@numba.njit(cache=True)
def trirotor_answer(
    attitude, rates, position, velocity, xa, yaw, r, core, k, fl, x, ws, out, res, sat,
    buf, seq, system, component, msg_id, extra, time_usec, bits, value,
    t, r_counted, actuator_state, rows, row,
    settle_s, counts, figures, m,
):  # fmt: skip  # pragma: no cover - compiled
    """The tri-rotor law's step, its command packed and the step counted, in one call.

    Arguments, in groups: those of :func:`companion.vehicles.law_kernels.trirotor_step`
    (the law's :meth:`~companion.vehicles.laws.TriRotorLaw.step_arguments`); those of
    :func:`companion.runtime.wire_kernel.pack_actuator_controls` but the controls (the
    step's normalised command is packed); the plant time ``t`` (s), the reference
    ``r_counted`` the figures measure against, the reported ``actuator_state``, the
    recording's ``rows`` and ``row`` (-1: not recording), then the running figures
    (:meth:`companion.runtime.summary.RunStatistics.figures`: ``settle_s``, ``counts``,
    the packed ``figures`` and the actuators' count ``m``).

    Returns ``(status, nbytes, counted)``: the law's status; the command's length in
    ``buf`` (0: not packed); the recording kernel's answer, or :data:`NOT_COUNTED` when
    the law refused or the packer left the command to the general way.
    """
    status = trirotor_step(
        attitude, rates, position, velocity, xa, yaw, r, core, k, fl, x, ws, out, res, sat
    )
    if status != OK:
        return status, 0, NOT_COUNTED
    nbytes = pack_actuator_controls(
        buf, seq, system, component, msg_id, extra, time_usec, res[NORMALISED], bits, value
    )
    if nbytes == 0:
        return status, 0, NOT_COUNTED
    counted = _count(
        t, r_counted, res[OUTPUT], res[NOMINAL], res[CMD], sat, actuator_state, rows, row,
        settle_s, counts, figures, m,
    )  # fmt: skip
    return status, nbytes, counted


@numba.njit(cache=True)
def quadrotor_answer(
    attitude, yaw, r, core, k, lower, upper, scale, outputs, actuators, sat,
    buf, seq, system, component, msg_id, extra, time_usec, bits, value,
    t, r_counted, actuator_state, rows, row,
    settle_s, counts, figures, m,
):  # fmt: skip  # pragma: no cover - compiled
    """The trainer law's step (:func:`companion.vehicles.law_kernels.quadrotor_step`, the
    law's :meth:`~companion.vehicles.laws.QuadrotorLaw.step_arguments`), its command
    packed and the step counted, in one call: arguments and answer as
    :func:`trirotor_answer`'s (the status is always :data:`OK`)."""
    quadrotor_step(attitude, yaw, r, core, k, lower, upper, scale, outputs, actuators, sat)
    nbytes = pack_actuator_controls(
        buf, seq, system, component, msg_id, extra, time_usec, actuators[2], bits, value
    )
    if nbytes == 0:
        return OK, 0, NOT_COUNTED
    counted = _count(
        t, r_counted, outputs[0], outputs[1], actuators[1], sat, actuator_state, rows, row,
        settle_s, counts, figures, m,
    )  # fmt: skip
    return OK, nbytes, counted


#: The answer kernel of each law family (the laws' ``step_family``).
ANSWERS: dict[str, Any] = {"trirotor": trirotor_answer, "quadrotor": quadrotor_answer}


def warm_up(family: str, step_arguments: tuple, p: int, m: int) -> None:
    """Run ``family``'s answer once on scratch arguments (``step_arguments``: the law's
    scratch ones; ``p`` outputs, ``m`` actuators): numba compiles it, or loads it from its
    cache, now, not in the first frame of a flight."""
    bits, value = scratch_float32()
    zp, zm = np.zeros(p), np.zeros(m)
    ANSWERS[family](
        *step_arguments, np.zeros(HIL_FRAME_SIZE, dtype=np.uint8), 0, 1, 191, 93, 0, 0, bits,
        value, 0.0, zp, zm, np.zeros((0, 1)), -1, 0.0, np.zeros(3, dtype=np.int64),
        np.zeros(figures_size(p, m)), m,
    )  # fmt: skip
