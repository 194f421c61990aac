"""Each family's whole control step in one compiled (numba) call.

A law's step on a valid frame is a fixed sequence of compiled updates: the Ff/Fb
core's output (:func:`companion.vehicles.controller_kernel.core_output`), the
vehicle's actuation (tri-rotor: the 18-state and the feedback-linearisation law of
:mod:`companion.vehicles.trirotor_kernel`; trainer: the voltages clamped), the
controller's advance with the anti-windup correction and the nominal response
(:func:`~companion.vehicles.controller_kernel.controller_advance`,
:func:`~companion.vehicles.controller_kernel.nominal_output`). Here each sequence is
one function that calls those kernels in that order, so a step costs one call from
Python; the arithmetic is theirs, not written again.

This module imports numba (``cache=True``: compiled once per install, in
``__pycache__``); :class:`companion.vehicles.laws.TriRotorLaw` and
:class:`~companion.vehicles.laws.QuadrotorLaw` import it when built.
"""

from __future__ import annotations

import numba
import numpy as np

from companion.vehicles.controller_kernel import (
    controller_advance,
    core_parts,
    parts_nominal,
    parts_output,
)
from companion.vehicles.trirotor import compiled_law

_TRIROTOR = compiled_law()
_state_vector = _TRIROTOR.state_vector
_actuate = _TRIROTOR.actuate
#: :func:`trirotor_step`'s status when the setpoints are valid (the law's other codes:
#: :mod:`companion.vehicles.trirotor_kernel`).
OK = _TRIROTOR.OK
#: Rows of :func:`trirotor_step`'s results: command (rad/s, rad), normalised command,
#: output y (rad, m), virtual input nu, nominal response y_nominal, actuator estimate next.
CMD, NORMALISED, OUTPUT, VIRTUAL, NOMINAL, XA_NEXT = 0, 1, 2, 3, 4, 5


#: Offsets in :func:`trirotor_step`'s ``fl`` (:func:`pack_linearisation`): the model
#: constants (:func:`companion.vehicles.trirotor_kernel.model_constants`), the motor floor
#: (rad/s), the tilt limit (rad), the conditioning limit, then six entries each of the
#: actuator limits ``lower``, ``upper``, the actuator model's ``act_e``, ``act_gain``
#: and the command's ``scale``.
_NC = _TRIROTOR.N_CONSTANTS
FL_FLOOR, FL_TILT, FL_COND, FL_LOWER = _NC, _NC + 1, _NC + 2, _NC + 3
FL_UPPER, FL_ACT_E, FL_ACT_GAIN, FL_SCALE, FL_SIZE = (FL_LOWER + 6 * i for i in range(1, 6))


def pack_linearisation(constants, motor_floor, max_tilt, max_cond, lower, upper, act_e, act_gain, scale):  # fmt: skip
    """:func:`trirotor_step`'s ``fl``: the feedback linearisation's constants and limits in
    one float64 vector (offsets ``FL_*``; a compiled call takes one array, not nine)."""
    limits = (motor_floor, max_tilt, max_cond)
    parts = (constants, limits, lower, upper, act_e, act_gain, scale)
    fl = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in parts])
    if fl.shape != (FL_SIZE,):
        raise ValueError(
            f"the linearisation's constants and limits: {fl.size} values, not {FL_SIZE}"
        )
    return fl


@numba.njit(cache=True)
def trirotor_step(attitude, rates, position, velocity, xa, yaw, r, core, k, fl, x, ws, out, res, sat):  # fmt: skip
    """The tri-rotor law's step: ``res`` (6, 6) rows as :data:`CMD` ... :data:`XA_NEXT`.

    ``attitude``, ``rates``, ``position``, ``velocity`` the frame's (paper frames), ``xa``
    the actuator states the law uses, ``yaw`` (rad) the frame's yaw unwrapped to the
    reference ``r``; ``core`` the core's packed
    :attr:`~companion.runtime.controller.FfFbCore.kernel_state` and ``k`` its step count;
    ``fl`` the linearisation's constants and limits (:func:`pack_linearisation`). Work
    arrays: ``x`` (18, the state, kept for a refusal's message), ``ws`` (9, 6) and ``out``
    (3, 6) of
    :func:`~companion.vehicles.trirotor_kernel.actuate`; ``sat`` (6) written.

    Returns the law's status: on anything but :data:`OK` the controller state is not
    advanced and ``res`` is unset (the core's output, and a delay-matched nominal
    model, were stepped as in any step).
    """
    _state_vector(attitude, rates, position, velocity, xa, yaw, x)
    y = res[OUTPUT]
    for i in range(6):
        y[i] = x[6 + i]
    nu = res[VIRTUAL]
    parts = core_parts(core)
    parts_output(parts, r, y, k, nu)
    constants, lower, upper = fl[:FL_FLOOR], fl[FL_LOWER:FL_UPPER], fl[FL_UPPER:FL_ACT_E]
    act_e, act_gain = fl[FL_ACT_E:FL_ACT_GAIN], fl[FL_ACT_GAIN:FL_SCALE]
    motor_floor, max_tilt, max_cond, scale = fl[FL_FLOOR], fl[FL_TILT], fl[FL_COND], fl[FL_SCALE:]
    status, _ = _actuate(
        x, nu, constants, motor_floor, max_tilt, max_cond, lower, upper, act_e, act_gain,
        ws, out, sat,
    )  # fmt: skip
    if status != OK:
        return status
    A, B, cx, e, L = parts[12], parts[13], parts[2], parts[4], parts[14]
    controller_advance(A, B, cx, e, L, nu, out[1])
    parts_nominal(parts, res[NOMINAL])
    for i in range(6):
        res[CMD, i] = out[0, i]
        res[NORMALISED, i] = out[0, i] / scale[i]
        res[XA_NEXT, i] = out[2, i]
    return status


@numba.njit(cache=True)
def quadrotor_step(attitude, yaw, r, core, k, lower, upper, scale, outputs, actuators, sat):
    """The trainer law's step: ``outputs`` (2, p) rows y (rad; yaw unwrapped to ``yaw``) and
    y_nominal; ``actuators`` (3, m) rows u (V), the command clamped to ``[lower, upper]``
    and the command normalised (``/ scale``); ``sat`` (m) where the clamp acted.

    The clamp is ``numpy.minimum(numpy.maximum(u, lower), upper)`` (a NaN stays NaN) and
    the achieved output the anti-windup correction sees is the clamped command.
    """
    y = outputs[0]
    y[0] = attitude[0]
    y[1] = attitude[1]
    y[2] = yaw
    u = actuators[0]
    parts = core_parts(core)
    parts_output(parts, r, y, k, u)
    cmd = actuators[1]
    for i in range(u.shape[0]):
        c = u[i]
        if c < lower[i]:
            c = lower[i]
        if c > upper[i]:
            c = upper[i]
        cmd[i] = c
        sat[i] = c != u[i]
        actuators[2, i] = c / scale[i]
    A, B, cx, e, L = parts[12], parts[13], parts[2], parts[4], parts[14]
    controller_advance(A, B, cx, e, L, u, cmd)
    parts_nominal(parts, outputs[1])
