"""The vehicle profile: everything the companion's runtime asks about a vehicle.

One :class:`VehicleProfile` per run, built from a vehicle file
(:mod:`vehicle_defs`): the output channels and their units, the actuators and
their limits, the wire normalisation, the safe output, the default trajectory,
the design plant and the control law's factory. The runtime asks the profile;
it never compares vehicle names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from companion.design._matrices import Matrices
from companion.vehicles import paper_data
from companion.vehicles import quadrotor_params as qp
from companion.vehicles import trirotor as tr
from vehicle_defs import VehicleFile, VehicleFileError, resolve

if TYPE_CHECKING:
    import control as ct


class SafeOutputSettings(Protocol):
    """What :meth:`VehicleProfile.safe_output` reads of the failsafe's configuration
    (:class:`companion.runtime.config.FailsafeConfig` has both)."""

    @property
    def hover_hold_s(self) -> float:
        """Time (s) the tri-rotor's safe output holds hover trim before descending."""
        ...

    @property
    def descent_thrust_fraction(self) -> float:
        """The descent's thrust as a fraction of hover thrust."""
        ...


#: Largest condition number of the tri-rotor's decoupling matrix ``beta`` at hover accepted.
MAX_HOVER_COND = 1e6


@dataclass(frozen=True)
class VehicleProfile:
    """One vehicle as the companion sees it (physical units, paper frames).

    Attributes:
        vehicle: the vehicle file (name, family, parameters, hash).
        params: :class:`companion.vehicles.trirotor.TriRotorParams` or
            :class:`companion.vehicles.quadrotor_params.QuadrotorParams`.
        channels, channel_units: output channels in the order of ``r`` and ``y``.
        actuator_names, actuator_units: actuators in the order of the commands.
        lower, upper: actuator setpoint limits (physical units).
        scale: wire normalisation, ``normalised = command / scale``.
        trim: actuator setpoints at the design's operating point (hover, or 0 V).
        default_trajectory: ``helix`` (tri-rotor) or ``square`` (trainer).
        require_position: the law needs LOCAL_POSITION_NED (free-flying vehicle).
    """

    vehicle: VehicleFile
    params: Any
    channels: tuple[str, ...]
    channel_units: tuple[str, ...]
    actuator_names: tuple[str, ...]
    actuator_units: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    trim: np.ndarray
    default_trajectory: str
    require_position: bool

    @property
    def family(self) -> str:
        """``trirotor`` or ``quadrotor``."""
        return self.vehicle.family

    @property
    def name(self) -> str:
        """The vehicle's name (from its file)."""
        return self.vehicle.name

    def normalise(self, command: np.ndarray) -> np.ndarray:
        """Physical setpoints -> the wire's normalised controls."""
        return np.asarray(command, dtype=float) / self.scale

    def safe_output(self, seconds_in_failsafe: float, cfg: SafeOutputSettings) -> np.ndarray:
        """The safe actuator setpoints (physical units) after this long in failsafe.

        Tri-rotor: hover trim for ``cfg.hover_hold_s``, then the motors at
        ``sqrt(descent_thrust_fraction)`` of hover speed (a slow descent). Trainer: 0 V.
        """
        if self.family == "quadrotor":
            return np.zeros(len(self.actuator_names))
        hover = self.trim.copy()
        if seconds_in_failsafe > cfg.hover_hold_s:
            hover[:3] *= math.sqrt(cfg.descent_thrust_fraction)
        return hover

    def design_plant(self) -> ct.StateSpace:
        """The linear plant the controller is designed for: ``I6/s^3`` (the tri-rotor after
        feedback linearisation, the same for every tri-rotor) or Eq. 32 ``B/s^2`` (trainer)."""
        return self.design_plant_matrices().to_statespace()

    def design_plant_matrices(self) -> Matrices:
        """:meth:`design_plant` as plain matrices (the synthesis needs no python-control)."""
        if self.family == "trirotor":
            return paper_data.trirotor_plant()
        return qp.linear_model_matrices(self.params)

    def paper_weights(self) -> tuple[Any, Any]:
        """The paper's loop-shaping weights ``(W1, W2)`` of this vehicle's family
        (``W1`` a StateSpace, ``W2`` a constant matrix)."""
        from companion.vehicles.paper_examples import EXAMPLES

        ex = EXAMPLES[self.family]
        return ex.W1, ex.W2

    def paper_weights_matrices(self) -> tuple[Matrices, np.ndarray]:
        """:meth:`paper_weights` with ``W1`` as plain matrices (no python-control)."""
        return paper_data.paper_weights(self.family)

    def input_to_actuators(self) -> np.ndarray:
        """Actuator setpoint deviation per unit design input at the operating point (m x m).

        Trainer: identity (the design input is the voltage). Tri-rotor: ``beta^-1`` at
        hover, with ``y''' = beta u_a + drift`` (the linearised feedback linearisation).
        """
        if self.family == "quadrotor":
            return np.eye(len(self.actuator_names))
        return np.linalg.inv(hover_beta(self.params))


def hover_beta(params: tr.TriRotorParams) -> np.ndarray:
    """The tri-rotor's decoupling matrix ``beta`` (6x6) at level hover."""
    x = np.zeros(18)
    x[12:18] = params.hover_actuators()
    beta, _, _ = tr.output_derivative_terms(x, params, 0.0)
    return beta


def _check_design_plant(vehicle: VehicleFile, params: Any) -> None:
    """Refuse a vehicle whose design plant cannot be stabilised (before anything starts)."""
    if vehicle.family == "trirotor":
        sv = np.linalg.svd(hover_beta(params), compute_uv=False)
        if not (sv[-1] > 0 and sv[0] / sv[-1] < MAX_HOVER_COND):
            raise VehicleFileError(
                f"{vehicle.source}: feedback linearisation is singular at hover (condition "
                f"number of beta {sv[0] / max(sv[-1], 1e-300):.3g} >= {MAX_HOVER_COND:g}): "
                "the design plant I6/s^3 is not reachable with these parameters"
            )
    else:
        rank = np.linalg.matrix_rank(qp.input_matrix(params))
        if rank < 3:
            raise VehicleFileError(
                f"{vehicle.source}: the input matrix B of Eq. 32 has rank {rank} < 3: "
                "roll, pitch and yaw are not all controllable (not stabilisable)"
            )


def profile_of(vehicle: VehicleFile) -> VehicleProfile:
    """The :class:`VehicleProfile` of a loaded vehicle file.

    Raises:
        VehicleFileError: the design plant is not stabilisable with these parameters.
    """
    if vehicle.family == "trirotor":
        p = tr.TriRotorParams.from_vehicle(vehicle)
        _check_design_plant(vehicle, p)
        return VehicleProfile(
            vehicle=vehicle,
            params=p,
            channels=tuple(tr.OUTPUT_NAMES),
            channel_units=("rad", "rad", "rad", "m", "m", "m"),
            actuator_names=tuple(tr.ACTUATOR_NAMES),
            actuator_units=("rad/s",) * 3 + ("rad",) * 3,
            lower=p.lower,
            upper=p.upper,
            scale=np.array([p.motor_speed_max] * 3 + [p.servo_angle_max] * 3),
            trim=p.hover_actuators(),
            default_trajectory="helix",
            require_position=True,
        )
    q = qp.QuadrotorParams.from_vehicle(vehicle)
    _check_design_plant(vehicle, q)
    v = q.voltage_max
    return VehicleProfile(
        vehicle=vehicle,
        params=q,
        channels=("roll", "pitch", "yaw"),
        channel_units=("rad", "rad", "rad"),
        actuator_names=("V1", "V2", "V3", "V4"),
        actuator_units=("V",) * 4,
        lower=-v * np.ones(4),
        upper=v * np.ones(4),
        scale=v * np.ones(4),
        trim=np.zeros(4),
        default_trajectory="square",
        require_position=False,
    )


def load_profile(vehicle: str | None, vehicle_file: str | None = None) -> VehicleProfile:
    """The profile of bundled ``vehicle`` or of ``vehicle_file`` (see :func:`vehicle_defs.resolve`)."""
    return profile_of(resolve(vehicle, vehicle_file))
