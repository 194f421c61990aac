"""The two families' control laws (:class:`companion.vehicles.law_template.ControlLaw`).

Both wrap a discrete Ff/Fb controller ``core`` (:class:`companion.runtime.controller.FfFbCore`:
``compute(r, y) -> u``, ``commit(u, u_achieved)``, ``nominal()``, ``reset(y0)``):

* :class:`QuadrotorLaw`: the hinged trainer; the linear Eq. 32 design drives the
  rotor voltages directly.
* :class:`TriRotorLaw`: the Ff/Fb controller on ``I6/s^3`` gives the virtual
  inputs ``nu = y'''``; feedback linearisation turns them into motor-speed and
  servo-angle setpoints.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.vehicles import trirotor as tr
from companion.vehicles.law_template import StepResult

if TYPE_CHECKING:
    from companion.vehicles.law_template import ControlLaw
    from companion.vehicles.profile import VehicleProfile


class _StateStep:
    """:meth:`step_state`, the step on a parsed state vector, for a law with a compiled step
    ``_step``, its :meth:`step_arguments` and :meth:`stepped`."""

    _step: Any

    def step_arguments(self, r: np.ndarray, x: np.ndarray, n: int) -> tuple:  # pragma: no cover
        raise NotImplementedError

    def stepped(self, status: Any, args: tuple) -> tuple[np.ndarray, ...]:  # pragma: no cover
        raise NotImplementedError

    def scratch_step_arguments(self) -> tuple:  # pragma: no cover
        raise NotImplementedError

    def step_state(self, r: np.ndarray, x: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
        """:meth:`step` on a state vector instead of a frame: ``x`` as
        :func:`companion.runtime.wire_kernel.parse_state_frame` writes it (attitude rad,
        body rates rad/s, position m, velocity m/s in the paper's frames, then ``n``
        actuator states). Returns the :class:`StepResult`'s arrays in its constructor's
        order (no objects built); raises as the law's ``step``."""
        args = self.step_arguments(r, x, n)
        return self.stepped(self._step(*args), args)


class QuadrotorLaw(_StateStep):
    """Hinged quadrotor trainer: the linear design drives the voltages (``+-voltage_max``)."""

    def __init__(self, core: Any, profile: VehicleProfile) -> None:
        if core.p != 3 or core.controller.noutputs != 4:
            raise ValueError(
                "the trainer controller must map 3 references and 3 outputs to 4 voltages"
            )
        self.core = core
        self.profile = profile
        self.channels = profile.channels
        self.actuator_names = profile.actuator_names
        self.lower = np.ascontiguousarray(profile.lower, dtype=float)
        self.upper = np.ascontiguousarray(profile.upper, dtype=float)
        self._scale = np.ascontiguousarray(profile.scale, dtype=float)
        # the compiled step (numba, imported here: not on the design CLI's path)
        from companion.vehicles import law_kernels

        self._step = law_kernels.quadrotor_step
        self._step(*self.scratch_step_arguments())  # numba compiles it, or loads it, now

    def scratch_step_arguments(self) -> tuple:
        """Arguments of the compiled step (:meth:`step_arguments`' kinds) on scratch copies of
        everything it writes, at rest: a call on them changes nothing of the law."""
        p, m = self.core.p, len(self._scale)
        return (
            np.zeros(3), 0.0, np.zeros(p), self.core.scratch_kernel_state(), 0, self.lower,
            self.upper, self._scale, np.empty((2, p)), np.empty((3, m)), np.empty(m, dtype=bool),
        )  # fmt: skip

    def measured_output(self, frame) -> np.ndarray:
        """``y = (roll, pitch, yaw)``, rad."""
        return np.array(frame.attitude, dtype=float)

    def reset(self, frame) -> None:
        """Restart the controller at the frame's output."""
        self.core.reset(self.measured_output(frame))

    #: The compiled step (:mod:`companion.vehicles.law_kernels`) :meth:`step_arguments` are for.
    step_family = "quadrotor"

    def step(self, r: np.ndarray, frame) -> StepResult:
        """One control step on a valid frame (one compiled call,
        :func:`companion.vehicles.law_kernels.quadrotor_step`)."""
        args = self._arguments(r, frame.attitude)
        return StepResult(*self.stepped(self._step(*args), args))

    def step_arguments(self, r: np.ndarray, x: np.ndarray, n: int) -> tuple:
        """The arguments of this step's compiled call
        (:func:`companion.vehicles.law_kernels.quadrotor_step`, in its order, with new
        result arrays) on the state vector ``x`` of :meth:`step_state`; whoever makes the
        call hands its answer to :meth:`stepped`."""
        return self._arguments(r, x[0:3])

    def _arguments(self, r: np.ndarray, att: np.ndarray) -> tuple:
        r_psi = float(r[2])
        yaw = r_psi + math.remainder(float(att[2]) - r_psi, 2 * math.pi)
        core, m = self.core, len(self._scale)
        return (
            att, yaw, r, core.kernel_state, core.step_count, self.lower, self.upper,
            self._scale, np.empty((2, 3)), np.empty((3, m)), np.empty(m, dtype=bool),
        )  # fmt: skip

    def stepped(self, status: Any, args: tuple) -> tuple[np.ndarray, ...]:
        """After the compiled step on ``args`` (:meth:`step_arguments`): the step counted,
        and its results in :class:`StepResult`'s order (``status``: the call's answer)."""
        self.core.advance_step()
        (y, nominal), (u, cmd, normalised), sat = args[8], args[9], args[10]
        return cmd, normalised, sat, y, u, nominal

    def normalise(self, command: np.ndarray) -> np.ndarray:
        """Volts -> [-1, 1]."""
        return self.profile.normalise(command)


class TriRotorLaw(_StateStep):
    """Tri-rotor: discrete Ff/Fb on ``I6/s^3`` gives ``nu``; feedback linearisation gives setpoints.

    ``actuator_source``: ``measured`` uses ``FFB_ACTUATOR_STATE`` when the frame
    has it (else the estimate); ``estimate`` always uses the companion's own
    actuator-model estimate driven by its clamped commands.
    """

    #: The compiled step (:mod:`companion.vehicles.law_kernels`) :meth:`step_arguments` are for.
    step_family = "trirotor"

    def __init__(
        self,
        core: Any,
        dt: float,
        profile: VehicleProfile,
        fl: tr.FLConfig = tr.FLConfig(),
        actuator_source: str = "measured",
    ) -> None:
        if core.p != 6 or core.controller.noutputs != 6:
            raise ValueError(
                "the tri-rotor controller must map 6 references and 6 outputs to 6 virtual inputs"
            )
        if actuator_source not in ("measured", "estimate"):
            raise ValueError(
                f"actuator source must be 'measured' or 'estimate', got {actuator_source!r}"
            )
        self.core = core
        self.dt = dt
        self.profile = profile
        self.params: tr.TriRotorParams = profile.params  # type: ignore[assignment]
        self.channels = profile.channels
        self.actuator_names = profile.actuator_names
        self.fl = fl
        self.lower = profile.lower
        self.upper = profile.upper
        self.xa_estimate = self.params.hover_actuators()
        self.actuator_source = actuator_source
        self.used_estimate_steps = 0
        # the compiled law (numba, imported here: not on the design CLI's path) and its inputs
        self._kernel = tr.compiled_law()
        self._constants = self._kernel.model_constants(self.params)
        self._act_e, self._act_gain = tr.actuator_discretisation(self.params, dt)
        self._work = np.zeros((9, 6))
        self.lower = np.ascontiguousarray(self.lower, dtype=float)
        self.upper = np.ascontiguousarray(self.upper, dtype=float)
        self._scale = np.ascontiguousarray(profile.scale, dtype=float)
        # the whole step compiled (numba, imported here: not on the design CLI's path)
        from companion.vehicles import law_kernels

        self._step = law_kernels.trirotor_step
        self._ok = law_kernels.OK
        self._fl = law_kernels.pack_linearisation(
            self._constants, float(fl.motor_floor), float(fl.max_tilt), float(fl.max_cond),
            self.lower, self.upper, self._act_e, self._act_gain, self._scale,
        )  # fmt: skip
        self._x = np.empty(18)  # the state of the last step (a refusal's message)
        self._out = np.empty((3, 6))  # rows: cmd, nu achieved, xa next
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the compiled step once at hover on scratch states (numba compiles it, or
        loads it from its cache, now: not in the first control step)."""
        self._step(*self.scratch_step_arguments())

    def scratch_step_arguments(self) -> tuple:
        """Arguments of the compiled step (:meth:`step_arguments`' kinds) on scratch copies of
        everything it writes, at hover: a call on them changes nothing of the law."""
        z3 = np.zeros(3)
        return (
            z3, z3, z3, z3, self.xa_estimate.copy(), 0.0, np.zeros(6),
            self.core.scratch_kernel_state(), 0, self._fl, np.empty(18), np.zeros((9, 6)),
            np.empty((3, 6)), np.empty((6, 6)), np.empty(6, dtype=bool),
        )  # fmt: skip

    def measured_output(self, frame) -> np.ndarray:
        """``y = (phi, theta, psi, x, y, z)`` (rad, m)."""
        return np.concatenate([frame.attitude, frame.position])

    def _actuator_states(self, frame) -> np.ndarray:
        """The actuator states the law uses this step (measured, or the estimate)."""
        return self._actuators_used(frame.actuators)

    def _actuators_used(self, measured: np.ndarray | None) -> np.ndarray:
        """The actuator states the law uses this step: ``measured`` (the frame's), or the
        estimate when they are not used or fewer than six."""
        if self.actuator_source == "measured" and measured is not None and len(measured) >= 6:
            return np.ascontiguousarray(measured[:6], dtype=float)
        self.used_estimate_steps += 1
        return self.xa_estimate

    def full_state(self, frame, yaw: float | None = None) -> np.ndarray:
        """The 18-state of the nominal model from a frame: body velocity ``R^T v_earth``.

        ``yaw`` (rad) replaces the frame's yaw (the step passes it unwrapped to the reference).
        """
        att = frame.attitude
        x = np.empty(18)
        self._kernel.state_vector(
            att,
            frame.rates,
            frame.position,
            frame.velocity,
            self._actuator_states(frame),
            float(att[2]) if yaw is None else yaw,
            x,
        )
        return x

    def reset(self, frame) -> None:
        """Restart the controller at the frame's output, as a new law would start on it.

        The actuator estimate restarts from the frame's measured actuator states, or
        without them (an autopilot's frame) from the hover trim, where a new law's
        estimate starts: not from the commands before the restart, which a rebooted
        autopilot or a restarted plant never applied.
        """
        self.core.reset(self.measured_output(frame))
        if frame.actuators is not None and len(frame.actuators) >= 6:
            self.xa_estimate = np.asarray(frame.actuators[:6], dtype=float).copy()
        else:
            self.xa_estimate = self.params.hover_actuators()

    def step(self, r: np.ndarray, frame) -> StepResult:
        """One control step on a valid frame (one compiled call,
        :func:`companion.vehicles.law_kernels.trirotor_step`).

        Raises:
            FeedbackLinearisationError: the law refused (the loop enters failsafe);
                the controller state is not advanced.
        """
        args = self._arguments(
            r, frame.attitude, frame.rates, frame.position, frame.velocity,
            self._actuator_states(frame),
        )  # fmt: skip
        return StepResult(*self.stepped(self._step(*args), args))

    def step_arguments(self, r: np.ndarray, x: np.ndarray, n: int) -> tuple:
        """The arguments of this step's compiled call
        (:func:`companion.vehicles.law_kernels.trirotor_step`, in its order, with new
        result arrays) on the state vector ``x`` of :meth:`step_state`; whoever makes the
        call hands its answer to :meth:`stepped`."""
        xa = self._actuators_used(x[12 : 12 + n])
        return self._arguments(r, x[0:3], x[3:6], x[6:9], x[9:12], xa)

    def _arguments(self, r, att, rates, position, velocity, xa) -> tuple:
        r_psi = float(r[2])
        yaw = r_psi + math.remainder(float(att[2]) - r_psi, 2 * math.pi)
        core = self.core
        return (
            att, rates, position, velocity, xa, yaw, r, core.kernel_state, core.step_count,
            self._fl, self._x, self._work, self._out, np.empty((6, 6)), np.empty(6, dtype=bool),
        )  # fmt: skip

    def stepped(self, status: int, args: tuple) -> tuple[np.ndarray, ...]:
        """After the compiled step on ``args`` (:meth:`step_arguments`) answered ``status``:
        the step counted, and its results in :class:`StepResult`'s order.

        Raises:
            FeedbackLinearisationError: the law refused (``status`` not OK).
        """
        self.core.advance_step()
        if status != self._ok:
            raise tr.FeedbackLinearisationError(
                tr.refusal_message(status, self._x, self._work[7], self.fl)
            )
        res, sat = args[13], args[14]
        cmd, normalised, y, nu, nominal, self.xa_estimate = res
        return cmd, normalised, sat, y, nu, nominal

    def normalise(self, command: np.ndarray) -> np.ndarray:
        """Motor speed / its limit in [0, 1]; servo angle / its limit in [-1, 1]."""
        return self.profile.normalise(command)


def make_law(
    profile: VehicleProfile, core: Any, dt: float, actuator_source: str = "measured"
) -> ControlLaw:
    """The control law of ``profile``'s vehicle around the discrete Ff/Fb ``core``.

    ``dt`` is the control period (s); ``actuator_source`` (tri-rotor) is where the
    law takes the actuator state from: ``measured`` or ``estimate``.
    """
    if profile.family == "trirotor":
        return TriRotorLaw(core, dt, profile, actuator_source=actuator_source)
    return QuadrotorLaw(core, profile)
