"""The control-law interface the companion's loop runs: a template for a new vehicle.

A control law turns one state frame and the reference into actuator setpoints.
The loop (:mod:`companion.runtime.loop`) knows nothing else about the vehicle:
it calls :meth:`ControlLaw.reset` when a run (re)starts, :meth:`ControlLaw.step`
once per valid frame, sends ``StepResult.normalised``, and sends
``law.normalise(law.profile.safe_output(...))`` in failsafe. To fly a new kind
of vehicle, write a class with these members and have
:func:`companion.vehicles.laws.make_law` build it for the vehicle's family; the
loop does not change.

Units and frames: references and outputs in the paper's frames (earth NWU,
body FLU; rad and m), commands in the actuators' physical units (rad/s, rad,
V), normalised commands as on the wire (``HIL_ACTUATOR_CONTROLS``, see
:mod:`mavlink_defs.frames`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from companion.vehicles.law_error import ControlLawError

if TYPE_CHECKING:
    from companion.vehicles.profile import VehicleProfile

__all__ = ["ControlLaw", "ControlLawError", "StepResult"]


class StepResult:
    """One control step, complete when :meth:`ControlLaw.step` returns.

    Attributes:
        command: clamped actuator setpoints, physical units (rad/s, rad or V).
        normalised: the same, normalised for the wire.
        saturated: per actuator, True if clamped this step.
        output: measured output y (rad, m; paper frame, yaw unwrapped to the reference).
        virtual: the controller's output u (V, or nu in rad/s^3, m/s^3).
        nominal: the designed nominal response at this step (same units as ``output``).
            A law gives it as an array (the bundled laws: computed in their one compiled
            step call), or as a function evaluated on first read (then the law evaluates
            it before its next step if nobody did, so the nominal model never falls behind).
    """

    __slots__ = ("command", "normalised", "saturated", "output", "virtual", "_nominal", "_fn")

    def __init__(
        self,
        command: np.ndarray,
        normalised: np.ndarray,
        saturated: np.ndarray,
        output: np.ndarray,
        virtual: np.ndarray,
        nominal: np.ndarray | Callable[[], np.ndarray],
    ) -> None:
        self.command = command
        self.normalised = normalised
        self.saturated = saturated
        self.output = output
        self.virtual = virtual
        if callable(nominal):
            self._nominal: np.ndarray | None = None
            self._fn: Callable[[], np.ndarray] | None = nominal
        else:
            self._nominal, self._fn = np.asarray(nominal, dtype=float), None

    @property
    def nominal(self) -> np.ndarray:
        """The nominal response (evaluated once, on first read)."""
        if self._fn is not None:
            self._nominal, self._fn = self._fn(), None
        return self._nominal  # type: ignore[return-value]

    def settle(self) -> None:
        """Evaluate the nominal response now if it has not been read."""
        _ = self.nominal


@runtime_checkable
class ControlLaw(Protocol):
    """What the loop needs from a vehicle's control law.

    Attributes:
        profile: the vehicle profile (channels, limits, safe output).
        channels: output channel names, in the order of the reference ``r``.
        actuator_names: actuator names, in the order of ``StepResult.command``.
        lower, upper: actuator setpoint limits, physical units.
    """

    profile: VehicleProfile
    channels: tuple[str, ...]
    actuator_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    def measured_output(self, frame: Any) -> np.ndarray:
        """The output ``y`` of a state frame (the channels' units)."""
        ...

    def reset(self, frame: Any) -> None:
        """Restart from rest at this frame (controller states zeroed, deviation origin here)."""
        ...

    def step(self, r: np.ndarray, frame: Any) -> StepResult:
        """One control step on a valid frame.

        Raises:
            ControlLawError: the law cannot act on this frame; its state is not advanced.
        """
        ...

    def normalise(self, command: np.ndarray) -> np.ndarray:
        """Physical setpoints -> the wire's normalised controls."""
        ...
