"""The parameter fields of each family, shared by the companion's and the plant's models.

Each side subclasses these frozen dataclasses to add what it computes from the
parameters (the companion's allocation matrices, the plant's limits); the
fields themselves, their units and :meth:`from_vehicle` are defined once here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

from vehicle_defs.loader import VehicleFile, trirotor_hover_trim

_T = TypeVar("_T", bound="_FromVehicle")


class _FromVehicle:
    family = ""

    @classmethod
    def from_vehicle(cls: type[_T], vehicle: VehicleFile) -> _T:
        """The parameters of a loaded vehicle file of this family (ValueError otherwise)."""
        if vehicle.family != cls.family:
            raise ValueError(f"{vehicle.source}: a {vehicle.family} file, not a {cls.family}")
        fields: dict[str, Any] = dict(vehicle.params)
        return cls(**fields)


@dataclass(frozen=True)
class TrirotorFields(_FromVehicle):
    """Tri-rotor parameters, SI units (from the vehicle file, :mod:`vehicle_defs.schema`).

    Attributes:
        mass: total mass M, kg.
        inertia: principal moments (Ixx, Iyy, Izz) in body FLU, kg m^2.
        arm: arm length l, m; motor 1 at +x, motors 2, 3 at 120 and 240 deg.
        kf: thrust per squared motor speed, N/(rad/s)^2.
        kt: drag torque per squared motor speed, N m/(rad/s)^2.
        g: gravity, m/s^2.
        c_m, k_m: motor model ``w' = c_m w + k_m w_sp``, 1/s.
        c_s, k_s: servo model ``a' = c_s a + k_s a_sp``, 1/s.
        motor_speed_max: motor-speed setpoint upper limit, rad/s (lower limit 0).
        servo_angle_max: servo-angle setpoint limit, symmetric, rad.
    """

    family = "trirotor"
    mass: float
    inertia: tuple[float, float, float]
    arm: float
    kf: float
    kt: float
    g: float
    c_m: float
    k_m: float
    c_s: float
    k_s: float
    motor_speed_max: float
    servo_angle_max: float

    def hover_trim(self) -> tuple[float, float]:
        """Hover trim ``(omega rad/s, alpha rad)`` of these fields
        (:func:`vehicle_defs.loader.trirotor_hover_trim`)."""
        return trirotor_hover_trim(self.mass, self.g, self.arm, self.kf, self.kt)


@dataclass(frozen=True)
class QuadrotorFields(_FromVehicle):
    """Hinged quadrotor trainer parameters, SI units.

    Attributes:
        arm: pivot-to-rotor distance l, m.
        kf: rotor thrust per volt, N/V.
        kt: rotor drag torque per volt, N m/V.
        inertia: (Jx, Jy, Jz) about the pivot, body FLU, kg m^2.
        voltage_max: symmetric rotor-voltage limit, V (also the wire scale).
    """

    family = "quadrotor"
    arm: float
    kf: float
    kt: float
    inertia: tuple[float, float, float]
    voltage_max: float
