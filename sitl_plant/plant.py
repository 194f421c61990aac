"""The simulated vehicle with its model error: one object, no I/O, no clock.

:class:`Plant` advances one physics step (:meth:`Plant.step`), or the steps of
a control period (:meth:`Plant.advance`), with a held actuator command
(physical units, already within limits), through

    command -> [trainer: Delta^2 on the trim-relative part] -> [trainer: + disturbance offset] -> saturation
            -> RK4 of the vehicle model [tri-rotor: Delta^2 on the thrust vector rho, then rho (1 + d)]
            -> ground plane / divergence check

The paper's uncertainty is ``P Delta^2`` on the plant the design sees: the
trainer's voltages, but the tri-rotor's *feedback-linearised* input. The
companion's feedback linearisation cancels the measured actuator dynamics, so a
``Delta^2`` on the tri-rotor's setpoints would not be the paper's model error
(it becomes positive feedback through the cancellation); there it acts on
``rho``, the rotor thrust map, and the actuator states stay the true ones
(docs/CONTRACTS.md). The tri-rotor's relative disturbance acts on ``rho`` for
the same reason: on the setpoints, the cancellation turns it into a step of
``k d`` in the actuator rates, i.e. a step in ``nu`` itself.

and publishes its state in the paper's frames (optionally with sensor noise).
Plant time is an integer count of physics steps, so time stamps are exact.
The whole path per step is the vehicle's model (:mod:`sitl_plant.dynamics`),
run compiled by numba or the same functions interpreted (:class:`Plant`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from sitl_plant.dynamics.compiled import GROUND, OK
from sitl_plant.uncertainty import (
    DisturbanceSpec,
    InputDisturbance,
    InputFilter,
    SensorNoise,
    SensorNoiseSpec,
    UncertaintySpec,
    rng_streams,
)
from sitl_plant.vehicles import VehicleSpec, vehicle_spec

if TYPE_CHECKING:
    from sitl_plant.dynamics.compiled import PlantKernel

_log = logging.getLogger(__name__)
#: With ground contact: the fastest descent (m/s) and the largest roll or pitch (rad) at
#: which the ground carries the vehicle instead of a crash.
TOUCHDOWN_SPEED_MAX = 1.0
TOUCHDOWN_TILT_MAX = math.radians(30.0)


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines a simulated vehicle and its model error.

    Attributes:
        vehicle: 'trirotor' or 'quadrotor' (the bundled vehicle, or the family of ``vehicle_file``).
        vehicle_file: path of a vehicle file (:mod:`vehicle_defs`), or None for the bundled one.
        vehicle_scale: ``(parameter, factor)`` pairs multiplying the vehicle's parameters
            (:mod:`vehicle_defs.scaling`), e.g. ``(("mass", 1.2),)``; empty = as in the file.
        physics_rate_hz: RK4 rate (Hz).
        uncertainty: ``Delta^2`` (trainer: on every input; tri-rotor: on every
            component of the thrust vector rho), or None for the nominal plant.
        disturbance: input disturbance (trainer: added to the voltages; tri-rotor: relative,
            on every component of rho), or None.
        noise: sensor noise on the published state.
        seed: seed of every random stream (disturbance, noise).
        initial_position: tri-rotor start (earth NWU, m); None = (0, 0, 1).
        initial_attitude: (phi, theta, psi) at start (rad, paper frame).
        failsafe_hold_s: tri-rotor failsafe: seconds of hover-trim setpoints before motor cut.
        ground_contact: tri-rotor: the ground carries a vehicle that reaches it gently
            (descending at most :data:`TOUCHDOWN_SPEED_MAX` m/s, tilted at most
            :data:`TOUCHDOWN_TILT_MAX` rad): it rests there, level at its yaw, until its
            thrust lifts it (:attr:`Plant.on_ground`); harder is a crash as without it.
            Off by default (the ground plane is a crash); physics backends serving an
            autopilot turn it on, since their vehicles stand on the ground when disarmed.
    """

    vehicle: str = "trirotor"
    vehicle_file: str | None = None
    vehicle_scale: tuple[tuple[str, float], ...] = ()
    physics_rate_hz: int = 1000
    uncertainty: UncertaintySpec | None = None
    disturbance: DisturbanceSpec | None = None
    noise: SensorNoiseSpec = field(default_factory=SensorNoiseSpec)
    seed: int = 0
    initial_position: tuple[float, float, float] | None = None
    initial_attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    failsafe_hold_s: float = 1.0
    ground_contact: bool = False

    def __post_init__(self) -> None:
        vehicle_spec(self.vehicle, self.vehicle_file, dict(self.vehicle_scale))  # validates all
        if not (isinstance(self.physics_rate_hz, int) and self.physics_rate_hz > 0):
            raise ValueError(
                f"physics_rate_hz must be a positive integer (Hz), got {self.physics_rate_hz!r}"
            )
        if not (math.isfinite(self.failsafe_hold_s) and self.failsafe_hold_s >= 0):
            raise ValueError(f"failsafe_hold_s must be >= 0 s, got {self.failsafe_hold_s!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")


class Plant:
    """The simulated vehicle. Call :meth:`step` once per physics step, or :meth:`advance`
    for several steps with a held command.

    The physics and the per-step input pipeline are the vehicle's model
    (:attr:`VehicleSpec.model_kernel`), written once: with ``compiled`` (default) numba's
    compiled functions, compiled or loaded from numba's disk cache here (the first build
    in a process with an empty cache takes a few seconds); ``compiled=False`` runs the
    same functions interpreted (the same bits, far slower: analysis and tests).
    """

    def __init__(self, config: PlantConfig, compiled: bool = True) -> None:
        self.config = config
        self.spec: VehicleSpec = vehicle_spec(
            config.vehicle, config.vehicle_file, dict(config.vehicle_scale)
        )
        self.dt = 1.0 / config.physics_rate_hz
        # The state: these lists, or (None) the model's arrays after an advance; the lists
        # are made from those when read (see :attr:`x`).
        self._x: list[float] | None = self.spec.initial_state(
            config.initial_position, config.initial_attitude
        )
        self._x_filter: list[float] = []
        self._u_applied: list[float] | None = list(self.spec.u_trim)
        self.steps = 0
        self.saturated = False  # the last step's applied input hit a limit
        self.crash_reason: str | None = None
        #: with ground contact: the last step ended resting on the ground
        self.on_ground = False
        dist_rng, noise_rng = rng_streams(config.seed, 2)
        n = self.spec.n_inputs
        in_model = self.spec.n_rho > 0  # the model error acts on rho inside the model
        input_filter: InputFilter | None = None
        #: tri-rotor: the disturbance's factors ``1 + d`` on each component of rho
        self.rho_gain: list[float] | None = None
        form = (
            config.uncertainty.companion_form()
            if config.uncertainty is not None and in_model
            else None
        )
        if config.uncertainty is not None and not in_model:
            input_filter = InputFilter(config.uncertainty, n, self.dt)
        self._disturbance = None
        if config.disturbance is not None:
            channels = self.spec.n_rho if in_model else n
            if len(config.disturbance.amplitude) != channels:
                raise ValueError(
                    f"disturbance needs {channels} amplitudes for {config.vehicle}, "
                    f"got {len(config.disturbance.amplitude)}"
                )
            if in_model:
                if not config.disturbance.relative:
                    raise ValueError(
                        f"the {config.vehicle} disturbance acts on rho and must be relative"
                    )
                self.rho_gain = [1.0] * channels
            self._disturbance = InputDisturbance(config.disturbance, dist_rng, self.dt)
        if form is not None:
            self._x_filter = [0.0] * (self.spec.n_rho * form.order)
        self._noise = SensorNoise(config.noise, noise_rng) if config.noise.enabled else None
        self._compiled = compiled
        self._kernel: PlantKernel = self.spec.model_kernel(
            form, input_filter, config.disturbance, compiled
        )
        #: the actuator values in the model's arrays (:meth:`VehicleSpec.actuator_source`)
        self._actuator_view = self.spec.actuator_source(self._kernel.x, self._kernel.u_applied)
        self._kernel_offsets: list[float] | None = None  # the disturbance the kernel holds
        #: the model computed the published outputs of its state in the last advance
        self._published = False
        if compiled:
            self._kernel.warm_up()

    @property
    def compiled(self) -> bool:
        """Whether the model runs compiled (see the class docstring)."""
        return self._compiled

    @property
    def x(self) -> list[float]:
        """The model states (SI units, paper frames; :attr:`VehicleSpec.n_states` of them).

        A list the caller may change in place (the next :meth:`advance` starts from it)
        or replace; after an advance the state lives in the model's arrays and this list
        is made from them when first read."""
        if self._x is None:
            self._x, self._x_filter = self._kernel.store()
        return self._x

    @x.setter
    def x(self, value: list[float]) -> None:
        if self._x is None:  # keep the filter states the model holds
            self._x_filter = self._kernel.store()[1]
        self._x = value

    @property
    def x_filter(self) -> list[float]:
        """Filter states of an uncertainty inside the model (tri-rotor), integrated with
        :attr:`x` (a list, as :attr:`x`)."""
        if self._x is None:
            self._x, self._x_filter = self._kernel.store()
        return self._x_filter

    @x_filter.setter
    def x_filter(self, value: list[float]) -> None:
        self.x  # noqa: B018 - the model's states as lists first, then this replaced
        self._x_filter = value

    @property
    def u_applied(self) -> list[float]:
        """The last step's applied input (after disturbance and saturation, physical units)."""
        if self._u_applied is None:
            self._u_applied = self._kernel.u_applied.tolist()
        return self._u_applied

    @u_applied.setter
    def u_applied(self, value: list[float]) -> None:
        self._u_applied = value

    @property
    def command(self) -> np.ndarray:
        """The model's command buffer (physical units, float64): a caller may write the
        command here and pass this array to :meth:`advance`, which then copies nothing."""
        return self._kernel.u_cmd

    @property
    def time_s(self) -> float:
        """Plant time (s)."""
        return self.steps * self.dt

    @property
    def crashed(self) -> bool:
        """True once the vehicle hit the ground or the integration diverged (state frozen)."""
        return self.crash_reason is not None

    def advance(self, u_cmd: Sequence[float] | np.ndarray, n: int) -> bool:
        """Advance ``n`` physics steps (``n dt`` s) holding command ``u_cmd`` (physical units):
        the same as ``n`` calls of :meth:`step`, in one model call per disturbance segment.
        Returns whether any step's applied input hit a limit (:attr:`saturated` is the
        last step's)."""
        kernel = self._kernel
        if n <= 0:
            return False
        if u_cmd is not kernel.u_cmd:  # not written into :attr:`command` already
            kernel.u_cmd[:] = u_cmd
        if self._x is not None:  # the state as lists (read, changed or set): the model takes it
            kernel.load(self._x, self._x_filter)
        any_sat = sat = False
        left = n
        while left > 0:
            m = left
            if self._disturbance is not None:  # the offsets of this segment, for its steps
                offsets = self._disturbance.at_step(self.steps)
                if offsets is not self._kernel_offsets:  # a new segment's (a new list)
                    if self.rho_gain is not None:
                        self.rho_gain[:] = [1.0 + d for d in offsets]
                    kernel.set_disturbance(offsets)
                    self._kernel_offsets = offsets
                m = min(m, self._disturbance.steps_left(self.steps))
            left -= m
            frozen = self.crash_reason is not None  # then only the inputs advance
            accepted, outcome, seg_sat, sat = kernel.advance(m, self.dt, frozen)
            any_sat = any_sat or seg_sat
            if frozen:
                self.steps += m
                continue
            self._x = None  # the state after the accepted steps is the model's
            if outcome == OK:
                self.steps += m
                self.on_ground = False
            else:  # the rejected step counts, the rest of the segment is frozen
                self.steps += accepted + 1
                self._reject(kernel.rejected(), ground=outcome == GROUND)
                rest = m - accepted - 1
                if self.on_ground and rest:  # carried by the ground: go on from there
                    kernel.load(self.x, self.x_filter)
                    left += rest
                else:
                    self.steps += rest
        self._u_applied = None  # the model's, read when asked for
        self.saturated = sat
        self._published = True
        return any_sat

    def step(self, u_cmd: Sequence[float]) -> None:
        """Advance one physics step (``dt`` s) holding command ``u_cmd`` (physical units)."""
        self.advance(u_cmd, 1)

    def _reject(self, x_new: list[float], ground: bool) -> None:
        """The step to ``x_new`` failed its checks (from :attr:`x`; :attr:`steps` already
        counts it): with ground contact and a gentle touchdown, rest on the ground;
        otherwise record the crash and freeze the vehicle, on the ground at z = 0 when
        ``ground``, else where it was."""
        if ground and self.config.ground_contact and self._gentle(x_new):
            x = list(x_new)
            x[0:6] = [0.0] * 6  # at rest: no velocity, no rates
            x[6] = x[7] = 0.0  # standing on its gear, level; yaw and actuators as they are
            x[11] = 0.0
            self.x = x
            self.on_ground = True
            return
        self.on_ground = False
        if ground:
            self.crash_reason = (
                f"hit the ground at {self.time_s:.3f} s (vertical speed {self._vz(self.x):.2f} m/s)"
            )
            x_new[11] = 0.0
            self._freeze(x_new)
        else:
            self.crash_reason = "diverged (non-finite state or pitch at +-90 deg)"
            self._freeze(self.x)
        _log.warning("plant %s: %s; state frozen", self.spec.name, self.crash_reason)

    def _freeze(self, x: list[float]) -> None:
        """Stop the motion: keep pose and actuators, zero velocities and rates."""
        x = list(x)
        rates = slice(0, 6) if self.spec.has_ground else slice(3, 6)
        x[rates] = [0.0] * (rates.stop - rates.start)
        self.x = x

    def _gentle(self, x_new: Sequence[float]) -> bool:
        """Whether the step to ``x_new`` reaches the ground slowly and upright enough to be carried."""
        return (
            self._vz(x_new) >= -TOUCHDOWN_SPEED_MAX
            and abs(x_new[6]) <= TOUCHDOWN_TILT_MAX
            and abs(x_new[7]) <= TOUCHDOWN_TILT_MAX
        )

    def _vz(self, x: Sequence[float]) -> float:
        return self.spec.outputs(x)[11]

    def state_derivative(self) -> list[float]:
        """``xdot = f(x, u)`` of the vehicle's state (its first ``n_states`` entries, SI
        units per second, paper frames) at the current state with the input applied in
        the last step, through the same model the steps integrate (with the model's own
        uncertainty states and disturbance gain). A physics backend's accelerometer
        reads it (:mod:`sitl_plant.sensors`)."""
        xdot = self._kernel.derivative(self.x, self.x_filter, self.u_applied)
        return xdot[: self.spec.n_states]

    def _model_outputs(self) -> list[float] | None:
        """The published 12-vector the model computed in the last advance, if it is of the
        current state (no state set or changed since), else None."""
        if not self._published:
            return None
        y = self._kernel.published()
        if y is None or self._x is None:
            return y
        model_x, _ = self._kernel.store()
        return y if model_x == self._x else None

    def observe(self) -> list[float]:
        """Published state (paper frames): attitude (rad), body rates (rad/s),
        position and velocity (earth NWU, m, m/s); with sensor noise if configured."""
        y = self._model_outputs()
        if y is None:  # not computed by the model for the current state
            y = self.spec.outputs(self.x)
        return self._noise.apply(y) if self._noise is not None else y

    def actuator_values(self) -> list[float]:
        """Actuator state for FFB_ACTUATOR_STATE (rad/s, rad, or applied V)."""
        return self.spec.actuator_values(self.x, self.u_applied)

    def observe_into(self, y_out: np.ndarray, actuators_out: np.ndarray) -> int:
        """:meth:`observe` into ``y_out`` (12 entries) and :meth:`actuator_values` into
        ``actuators_out`` (at least as many entries as actuators; the rest untouched):
        the same numbers and the same noise draw, from the model's arrays when the
        state is the model's (no list of it read or set since the last advance).
        Returns the number of actuator values."""
        kernel = self._kernel
        if self._x is not None or self._u_applied is not None or not self._published:
            act = self.actuator_values()
            y_out[:] = self.observe()
            actuators_out[: len(act)] = act
            return len(act)
        y = kernel.y
        if y is None:  # the model does not compute them: the vehicle's outputs of its state
            y_out[:] = self.spec.outputs(kernel.x)
            y = y_out
        if self._noise is not None:
            self._noise.apply_into(y, y_out)
        elif y is not y_out:
            y_out[:] = y
        act_view = self._actuator_view
        actuators_out[: len(act_view)] = act_view
        return len(act_view)
