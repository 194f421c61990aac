"""What the plant needs to know about each vehicle, beyond its equations.

A :class:`VehicleSpec` joins a model of :mod:`sitl_plant.dynamics`, with the
parameters of a vehicle file (:mod:`vehicle_defs`), to its actuator limits,
trim, normalisation on the wire, the paper's disturbance preset, and how its
state is published. Frames: paper (earth NWU, body FLU).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from sitl_plant.dynamics import quadrotor, trirotor
from sitl_plant.uncertainty import CompanionForm, DisturbanceSpec, InputFilter
from vehicle_defs import FAMILIES, VehicleFile, resolve
from vehicle_defs.scaling import scaled

if TYPE_CHECKING:
    from sitl_plant.dynamics.compiled import PlantKernel

VEHICLES = FAMILIES
#: A state or input vector: a list, or a numpy array (a view of it where sliced).
Vector = TypeVar("Vector", Sequence[float], np.ndarray)


@dataclass(frozen=True)
class VehicleSpec:
    """Static description of one vehicle model (SI units, paper frames).

    Attributes:
        name: the family, 'trirotor' or 'quadrotor'.
        params: the model's parameters (:class:`trirotor.TrirotorParams` or
            :class:`quadrotor.QuadrotorParams`) from ``vehicle``.
        vehicle: the vehicle file they come from.
        n_states, n_inputs: sizes of ``x`` and ``u``.
        u_min, u_max: physical actuator setpoint limits (rad/s, rad or V).
        u_trim: the trim inputs (the trainer's uncertainty is relative to them).
        scale: wire normalisation, physical = normalised * scale.
        norm_min, norm_max: the normalised range, ``u_min/scale`` .. ``u_max/scale``.
        paper_disturbance: the paper's disturbance amplitude per channel (physical units,
            or a fraction of the input when ``paper_disturbance_relative``).
        paper_disturbance_relative: whether the paper's disturbance is relative (tri-rotor).
        has_ground: whether the ground plane z = 0 applies (free-flying vehicle).
        input_names: actuator channel names with units.
        n_rho: number of components of the thrust vector rho on which the tri-rotor's
            model error acts inside the model (0: the trainer's acts on its inputs).
        model_kernel: ``model_kernel(form, input_filter, disturbance, compiled)``: the
            model (:class:`sitl_plant.dynamics.compiled.PlantKernel`) with the plant's
            per-step input pipeline: tri-rotor with the multiplicative uncertainty
            ``form`` and the relative disturbance (when ``disturbance`` is given) on
            rho, and the setpoint clamp; trainer with ``input_filter`` and
            ``disturbance`` on the voltages and the clamp. ``compiled``: numba's
            compiled functions or the same interpreted.
    """

    name: str
    params: trirotor.TrirotorParams | quadrotor.QuadrotorParams
    vehicle: VehicleFile
    n_states: int
    n_inputs: int
    u_min: tuple[float, ...]
    u_max: tuple[float, ...]
    u_trim: tuple[float, ...]
    scale: tuple[float, ...]
    paper_disturbance: tuple[float, ...]
    has_ground: bool
    input_names: tuple[str, ...]
    model_kernel: Callable[
        [CompanionForm | None, InputFilter | None, DisturbanceSpec | None, bool], PlantKernel
    ]
    n_rho: int = 0
    paper_disturbance_relative: bool = False

    @property
    def norm_min(self) -> tuple[float, ...]:
        """Lower limits of the normalised controls."""
        return tuple(lo / s for lo, s in zip(self.u_min, self.scale))

    @property
    def norm_max(self) -> tuple[float, ...]:
        """Upper limits of the normalised controls."""
        return tuple(hi / s for hi, s in zip(self.u_max, self.scale))

    def initial_state(
        self, position: Sequence[float] | None, attitude: Sequence[float]
    ) -> list[float]:
        """Initial state: tri-rotor hovering in trim at ``position`` (NWU, m, default
        (0, 0, 1)); trainer at rest. ``attitude`` (phi, theta, psi) in rad."""
        if self.name == "trirotor":
            return trirotor.initial_state(
                self.params,  # type: ignore[arg-type]
                position or (0.0, 0.0, 1.0),
                attitude,
            )
        if position is not None:
            raise ValueError(
                "the quadrotor trainer's pivot is fixed: --initial-position applies to the tri-rotor only"
            )
        return quadrotor.initial_state(attitude)

    def outputs(self, x: Sequence[float] | np.ndarray) -> list[float]:
        """Published 12-vector in paper frames: attitude (rad), body rates (rad/s),
        position (earth NWU, m), velocity (earth NWU, m/s). Trainer: position and
        velocity are zero (fixed pivot)."""
        if self.name == "trirotor":
            return trirotor.outputs(x)
        return [*x[0:6], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def actuator_values(self, x: Sequence[float], u_applied: Sequence[float]) -> list[float]:
        """FFB_ACTUATOR_STATE.values: tri-rotor actuator states (rad/s, rad);
        trainer applied voltages after saturation (V)."""
        return list(self.actuator_source(x, u_applied))

    def actuator_source(self, x: Vector, u_applied: Vector) -> Vector:
        """Where :meth:`actuator_values` are: a slice of the state ``x`` (tri-rotor) or
        ``u_applied`` itself (trainer); of numpy arrays, a view."""
        if self.name == "trirotor":
            return x[12:18]
        return u_applied


def _trirotor_spec(vehicle: VehicleFile) -> VehicleSpec:
    p = trirotor.TrirotorParams.from_vehicle(vehicle)
    trim = trirotor.hover_trim(p)
    scale = (p.motor_speed_max,) * 3 + (p.servo_angle_max,) * 3
    return VehicleSpec(
        name="trirotor",
        params=p,
        vehicle=vehicle,
        n_states=trirotor.N_STATES,
        n_inputs=trirotor.N_INPUTS,
        u_min=p.input_min,
        u_max=p.input_max,
        u_trim=trim.setpoints,
        scale=scale,
        # the paper's "+-10 % of the input" of the design plant: rho (1 + d), |d| <= 0.1 per component
        paper_disturbance=(0.1,) * 6,
        paper_disturbance_relative=True,
        has_ground=True,
        input_names=(
            "w_sp1 [rad/s]",
            "w_sp2 [rad/s]",
            "w_sp3 [rad/s]",
            "a_sp1 [rad]",
            "a_sp2 [rad]",
            "a_sp3 [rad]",
        ),
        n_rho=trirotor.N_RHO,
        model_kernel=lambda form, _filter, disturbance, compiled: trirotor.make_kernel(
            p, form, disturbance is not None, compiled
        ),
    )


def _quadrotor_spec(vehicle: VehicleFile) -> VehicleSpec:
    p = quadrotor.QuadrotorParams.from_vehicle(vehicle)
    trim = (0.0,) * quadrotor.N_INPUTS
    return VehicleSpec(
        name="quadrotor",
        params=p,
        vehicle=vehicle,
        n_states=quadrotor.N_STATES,
        n_inputs=quadrotor.N_INPUTS,
        u_min=p.input_min,
        u_max=p.input_max,
        u_trim=trim,
        scale=(p.voltage_max,) * 4,
        paper_disturbance=(1.0,) * 4,
        has_ground=False,
        input_names=("V1 [V]", "V2 [V]", "V3 [V]", "V4 [V]"),
        model_kernel=lambda _form, input_filter, disturbance, compiled: quadrotor.make_kernel(
            p, trim, input_filter, disturbance, compiled
        ),
    )


def vehicle_spec(
    name: str | None,
    vehicle_file: str | None = None,
    scale: Mapping[str, float] | None = None,
) -> VehicleSpec:
    """The :class:`VehicleSpec` of bundled vehicle ``name`` ('trirotor' or 'quadrotor', default
    'trirotor'), or
    of the vehicle file ``vehicle_file`` (whose family must match ``name`` when both are given),
    with its parameters multiplied by ``scale`` (:func:`vehicle_defs.scaling.scaled`).

    Raises:
        ValueError: unknown name; :class:`vehicle_defs.VehicleFileError` for a bad file.
    """
    if vehicle_file is None and name is None:
        name = "trirotor"
    if vehicle_file is None and name not in VEHICLES:
        raise ValueError(f"unknown vehicle {name!r}: choose one of {', '.join(VEHICLES)}")
    vehicle = resolve(name, vehicle_file)
    if scale:
        vehicle = scaled(vehicle, scale)
    if vehicle.family == "trirotor":
        return _trirotor_spec(vehicle)
    return _quadrotor_spec(vehicle)


def failsafe_setpoints(
    spec: VehicleSpec, seconds_in_failsafe: float, hold_s: float
) -> Sequence[float]:
    """The actuator failsafe (physical setpoints) after ``seconds_in_failsafe`` without commands.

    Tri-rotor: hover-trim setpoints for ``hold_s`` seconds (a short link glitch
    is bridged without a jump), then motor cut (speed 0, servos 0): the vehicle
    falls and the ground plane reports the crash, as a real ESC failsafe would.
    Trainer: 0 V on every rotor at once (it is hinged; it just stops).
    """
    if spec.name == "trirotor":
        if seconds_in_failsafe < hold_s:
            return spec.u_trim
        return (0.0,) * spec.n_inputs
    return (0.0,) * spec.n_inputs
