"""The one sensor model: what an autopilot's sensors read, from the plant's state.

Every physics backend of the plant (ArduPilot's JSON physics, PX4's
simulator_mavlink) serves its firmware these readings; the dynamics stay as
they are. Frames and units as the autopilots expect them: earth NED, body FRD,
SI units unless a name says otherwise. The models integrate in the paper's
frames (earth NWU, body FLU); each reading is converted here, once.

* IMU: specific force (m/s^2, body FRD; ``[0, 0, -g]`` level at rest) and
  gyro (rad/s, body FRD). The specific force is the non-gravitational
  acceleration ``a - g`` in body axes; for the tri-rotor it comes from the
  model's state derivative, ``f = v' + w x v - g_b`` (body FLU, ``v`` the body
  velocity), so it is the force the model itself applies.
* Attitude: quaternion body FRD to earth NED ``(w, x, y, z)`` and Euler
  roll, pitch, yaw (ZYX, rad, NED).
* Position and velocity NED from the home point (m, m/s); GPS latitude and
  longitude (deg) and altitude AMSL (m) from a configurable home by the
  local-tangent (flat-earth) map with the WGS-84 radii of curvature at the
  home latitude; ground speed (m/s) and course over ground (deg from north,
  clockwise, in [0, 360)).
* Barometer: static pressure (Pa; :attr:`SensorReadings.pressure_hpa` in hPa),
  temperature (degC) and pressure altitude (m) of the ISA standard atmosphere
  (troposphere to 11 km, isothermal above); differential pressure 0 (no
  airspeed sensor).
* Magnetometer: a fixed earth field (NED, gauss; :data:`DEFAULT_MAG_FIELD_NED`
  unless configured) rotated into body FRD.
* Noise: the plant's sensor noise (:class:`sitl_plant.uncertainty.SensorNoiseSpec`)
  on attitude, gyro, position and velocity through :meth:`Plant.observe`
  (the published state's stream), on accel, pressure and field from the
  instrument stream (:class:`sitl_plant.uncertainty.InstrumentNoise`), seeded.

The hinged trainer's pivot is fixed at the home point: its position and
velocity are zero and only its attitude moves; the IMU sits at the pivot (the
centre of mass), so it reads gravity only.

A tri-rotor resting on the ground (``PlantConfig.ground_contact``) or crashed
(frozen) reads as a vehicle held at rest where it is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from mavlink_defs.frames import quaternion_from_euler
from sitl_plant.dynamics import trirotor_kernel
from sitl_plant.dynamics.compiled import interpreted
from sitl_plant.uncertainty import INSTRUMENT_STREAM, InstrumentNoise, rng_streams

if TYPE_CHECKING:
    from sitl_plant.plant import Plant

#: The rotation and gravity of the models' equations, as plain Python (one source with the
#: compiled kernels; a reading per physics step needs no numba dispatch).
_rotation_body_to_earth = interpreted(trirotor_kernel)["rotation_body_to_earth"]
_gravity_body = interpreted(trirotor_kernel)["gravity_body"]

Vec3 = tuple[float, float, float]

#: Standard gravity, m/s^2 (the trainer's model has no gravity parameter).
STANDARD_GRAVITY = 9.80665
#: WGS-84 semi-major axis (m) and first eccentricity squared.
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
#: ISA sea level: pressure (Pa), temperature (K); troposphere lapse rate (K/m).
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
#: ISA tropopause altitude (m).
ISA_TROPOPAUSE_M = 11000.0
#: ``g0 M / (R L)`` of the ISA troposphere (dimensionless), with g0 = 9.80665 m/s^2,
#: M = 0.0289644 kg/mol, R = 8.31432 J/(mol K).
ISA_EXPONENT = STANDARD_GRAVITY * 0.0289644 / (8.31432 * ISA_LAPSE_K_M)
#: ``g0 M / R`` (K/m), the isothermal layer's scale.
_G_M_R = STANDARD_GRAVITY * 0.0289644 / 8.31432
#: PX4's default simulator home (lat deg, lon deg, alt m AMSL): Zurich.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
#: Earth field at :data:`DEFAULT_HOME`, NED, gauss: the World Magnetic Model's
#: field there (about 21.5 uT north, 1.1 uT east, 42.9 uT down; declination 3 deg,
#: inclination 63 deg), rounded.
DEFAULT_MAG_FIELD_NED = (0.215, 0.011, 0.429)


@dataclass(frozen=True)
class SensorConfig:
    """Where the vehicle is and which earth field it sees.

    Attributes:
        home: (latitude deg, longitude deg, altitude m AMSL) of the home point, the
            origin of the NED position (the NWU origin of the models, on the ground).
        mag_field_ned: earth magnetic field, NED, gauss.
    """

    home: tuple[float, float, float] = DEFAULT_HOME
    mag_field_ned: Vec3 = DEFAULT_MAG_FIELD_NED

    def __post_init__(self) -> None:
        lat, lon, _alt = self.home
        if not all(map(math.isfinite, self.home)) or not (-90.0 < lat < 90.0):
            raise ValueError(
                f"home needs a finite latitude inside (-90, 90) deg, longitude and altitude, got {self.home!r}"
            )
        if not (-180.0 <= lon <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] deg, got {lon!r}")
        if len(self.mag_field_ned) != 3 or not all(map(math.isfinite, self.mag_field_ned)):
            raise ValueError(
                f"mag_field_ned needs three finite numbers (gauss), got {self.mag_field_ned!r}"
            )


@dataclass(frozen=True)
class Kinematics:
    """The motion a sensor sees, in the paper's frames (earth NWU, body FLU).

    Attributes:
        attitude: (phi, theta, psi), ZYX Euler angles, rad.
        rates: body rates (p, q, r), rad/s, FLU.
        position: earth NWU from the home point, m.
        velocity: earth NWU, m/s.
        specific_force: non-gravitational acceleration, body FLU, m/s^2.
    """

    attitude: Vec3
    rates: Vec3
    position: Vec3
    velocity: Vec3
    specific_force: Vec3


# ---- closed forms (pure) ----------------------------------------------------------


def flu_to_frd(v: Sequence[float]) -> Vec3:
    """A body (or earth NWU) vector in FRD (NED): ``(x, -y, -z)`` (its own inverse); the
    float-tuple form of :func:`mavlink_defs.frames.flip_axes` for the per-step path."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def euler_ned(attitude_paper: Sequence[float]) -> Vec3:
    """ZYX Euler angles of the paper's frames (FLU to NWU) as NED/FRD angles:
    ``(phi, -theta, -psi)`` (rad)."""
    return flu_to_frd(attitude_paper)


def rotation_ned_frd(euler: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)``, body FRD to earth NED, rows of the matrix, of NED
    Euler angles (rad): the model's own matrix
    (:func:`sitl_plant.dynamics.trirotor_kernel.rotation_body_to_earth`), run interpreted."""
    r, p, y = euler
    return _rotation_body_to_earth(
        math.sin(r), math.cos(r), math.sin(p), math.cos(p), math.sin(y), math.cos(y)
    )


def earth_to_body(rot: tuple[Vec3, Vec3, Vec3], v: Sequence[float]) -> Vec3:
    """``R^T v``: an earth NED vector in body FRD axes."""
    return (
        rot[0][0] * v[0] + rot[1][0] * v[1] + rot[2][0] * v[2],
        rot[0][1] * v[0] + rot[1][1] * v[1] + rot[2][1] * v[2],
        rot[0][2] * v[0] + rot[1][2] * v[1] + rot[2][2] * v[2],
    )


def specific_force_flu(
    v_dot: Sequence[float], w: Sequence[float], v: Sequence[float], gravity_body: Sequence[float]
) -> Vec3:
    """Specific force in body axes ``f = v' + w x v - g_b`` (m/s^2): ``v'`` the body-frame
    derivative of the body velocity ``v`` (m/s), ``w`` the body rates (rad/s), ``g_b`` the
    gravity vector in body axes (all one body frame)."""
    return (
        v_dot[0] + (w[1] * v[2] - w[2] * v[1]) - gravity_body[0],
        v_dot[1] + (w[2] * v[0] - w[0] * v[2]) - gravity_body[1],
        v_dot[2] + (w[0] * v[1] - w[1] * v[0]) - gravity_body[2],
    )


def gravity_flu(attitude_paper: Sequence[float], g: float) -> Vec3:
    """Gravity in body FLU, ``R^T (0, 0, -g)`` (m/s^2), of the paper's attitude (rad): the
    model's own :func:`sitl_plant.dynamics.trirotor_kernel.gravity_body`, run interpreted."""
    ph, th = attitude_paper[0], attitude_paper[1]
    return _gravity_body(g, math.sin(ph), math.cos(ph), math.sin(th), math.cos(th))


def geodetic(home: Sequence[float], position_ned: Sequence[float]) -> Vec3:
    """(lat deg, lon deg, alt m AMSL) of a NED offset (m) from ``home`` (lat deg, lon deg,
    alt m): the local-tangent map with the WGS-84 meridian and prime-vertical radii of
    curvature at the home latitude (flat earth; sub-centimetre within a few km)."""
    lat0 = math.radians(home[0])
    s2 = math.sin(lat0) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    r_meridian = WGS84_A * (1.0 - WGS84_E2) / (w * w * w) + home[2]
    r_normal = WGS84_A / w + home[2]
    lat = home[0] + math.degrees(position_ned[0] / r_meridian)
    lon = home[1] + math.degrees(position_ned[1] / (r_normal * math.cos(lat0)))
    lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon, home[2] - position_ned[2]


def course_deg(velocity_ned: Sequence[float]) -> float:
    """Course over ground (deg from north, clockwise, in [0, 360)); 0 at zero speed."""
    c = math.degrees(math.atan2(velocity_ned[1], velocity_ned[0])) % 360.0
    return 0.0 if c >= 360.0 else c


def isa_temperature_k(alt_m: float) -> float:
    """ISA temperature (K) at geopotential altitude ``alt_m`` (m): lapse to 11 km, then constant."""
    return ISA_T0_K - ISA_LAPSE_K_M * min(alt_m, ISA_TROPOPAUSE_M)


def isa_pressure_pa(alt_m: float) -> float:
    """ISA static pressure (Pa) at ``alt_m`` (m): ``p0 (T/T0)^(g0 M/(R L))`` in the
    troposphere, ``p11 exp(-g0 M (h - 11 km)/(R T11))`` above."""
    if alt_m <= ISA_TROPOPAUSE_M:
        return ISA_P0_PA * (isa_temperature_k(alt_m) / ISA_T0_K) ** ISA_EXPONENT
    t11 = isa_temperature_k(ISA_TROPOPAUSE_M)
    p11 = ISA_P0_PA * (t11 / ISA_T0_K) ** ISA_EXPONENT
    return p11 * math.exp(-_G_M_R * (alt_m - ISA_TROPOPAUSE_M) / t11)


def pressure_altitude_m(pressure_pa: float) -> float:
    """ISA altitude (m) of a static pressure (Pa), the inverse of :func:`isa_pressure_pa`."""
    if not pressure_pa > 0.0:
        raise ValueError(f"pressure must be > 0 Pa, got {pressure_pa!r}")
    t11 = isa_temperature_k(ISA_TROPOPAUSE_M)
    p11 = ISA_P0_PA * (t11 / ISA_T0_K) ** ISA_EXPONENT
    if pressure_pa >= p11:
        return (ISA_T0_K / ISA_LAPSE_K_M) * (
            1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT)
        )
    return ISA_TROPOPAUSE_M + t11 / _G_M_R * math.log(p11 / pressure_pa)


@dataclass(frozen=True)
class InertialReadings:
    """What the IMU and the state estimate read at ``time_s`` (frames NED/FRD; what
    ArduPilot's JSON physics sends).

    Attributes:
        time_s: plant time, s.
        gyro: body rates, FRD, rad/s.
        accel: specific force, FRD, m/s^2.
        quaternion: body FRD to earth NED (w, x, y, z).
        euler: roll, pitch, yaw (ZYX, NED), rad.
        position_ned: from the home point, m.
        velocity_ned: m/s.
    """

    time_s: float
    gyro: Vec3
    accel: Vec3
    quaternion: tuple[float, float, float, float]
    euler: Vec3
    position_ned: Vec3
    velocity_ned: Vec3


@dataclass(frozen=True)
class SensorReadings(InertialReadings):
    """All the autopilot's sensors read at ``time_s``: :class:`InertialReadings` plus

    Attributes:
        lat_deg, lon_deg: GPS position, deg.
        alt_m: altitude AMSL, m.
        ground_speed: horizontal speed, m/s.
        course_deg: course over ground, deg from north clockwise, [0, 360).
        pressure_pa: static pressure, Pa.
        temperature_c: air temperature, degC.
        pressure_alt_m: ISA pressure altitude of ``pressure_pa``, m.
        diff_pressure_pa: differential (airspeed) pressure, Pa (always 0).
        mag: magnetic field, FRD, gauss.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float
    ground_speed: float
    course_deg: float
    pressure_pa: float
    temperature_c: float
    pressure_alt_m: float
    diff_pressure_pa: float
    mag: Vec3

    @property
    def pressure_hpa(self) -> float:
        """Static pressure, hPa (PX4's HIL_SENSOR unit)."""
        return self.pressure_pa / 100.0


def _noisy_parts(
    kin: Kinematics, noisy: Sequence[float] | None
) -> tuple[Sequence[float], Sequence[float], Sequence[float], Sequence[float]]:
    if noisy is not None:
        return noisy[0:3], noisy[3:6], noisy[6:9], noisy[9:12]
    return kin.attitude, kin.rates, kin.position, kin.velocity


def read_inertial(
    kin: Kinematics,
    time_s: float,
    noisy: Sequence[float] | None = None,
    accel_noise: Sequence[float] | None = None,
) -> InertialReadings:
    """The inertial readings of ``kin`` (pure).

    ``noisy``: the published 12-vector with the plant's noise (attitude, rates, position,
    velocity in paper frames, :meth:`Plant.observe`) used instead of ``kin``'s;
    ``accel_noise``: added to the specific force (FRD, m/s^2).
    """
    att, rates, pos, vel = _noisy_parts(kin, noisy)
    eul = euler_ned(att)
    accel = flu_to_frd(kin.specific_force)
    if accel_noise is not None:
        accel = (accel[0] + accel_noise[0], accel[1] + accel_noise[1], accel[2] + accel_noise[2])
    return InertialReadings(
        time_s=time_s,
        gyro=flu_to_frd(rates),
        accel=accel,
        quaternion=quaternion_from_euler(eul),
        euler=eul,
        position_ned=flu_to_frd(pos),
        velocity_ned=flu_to_frd(vel),
    )


def read(
    kin: Kinematics,
    config: SensorConfig,
    time_s: float,
    noisy: Sequence[float] | None = None,
    noise: Sequence[float] | None = None,
) -> SensorReadings:
    """All readings of ``kin`` (pure): :func:`read_inertial` plus GPS, barometer, magnetometer.

    ``noise``: one draw of :meth:`InstrumentNoise.draw` (accel 3, pressure 1, field 3).
    """
    inertial = read_inertial(kin, time_s, noisy, noise[0:3] if noise is not None else None)
    pos_ned, vel_ned = inertial.position_ned, inertial.velocity_ned
    lat, lon, alt = geodetic(config.home, pos_ned)
    mag = earth_to_body(rotation_ned_frd(inertial.euler), config.mag_field_ned)
    pressure = isa_pressure_pa(alt)
    if noise is not None:
        pressure += noise[3]
        mag = (mag[0] + noise[4], mag[1] + noise[5], mag[2] + noise[6])
    return SensorReadings(
        **inertial.__dict__,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        ground_speed=math.hypot(vel_ned[0], vel_ned[1]),
        course_deg=course_deg(vel_ned),
        pressure_pa=pressure,
        temperature_c=isa_temperature_k(alt) - 273.15,
        pressure_alt_m=pressure_altitude_m(pressure),
        diff_pressure_pa=0.0,
        mag=mag,
    )


# ---- from the plant ---------------------------------------------------------------


def gravity_of(plant: Plant) -> float:
    """The gravity (m/s^2) of the plant's model (standard gravity for the trainer)."""
    g = getattr(plant.spec.params, "g", None)
    return float(g) if g is not None else STANDARD_GRAVITY


def kinematics(plant: Plant) -> Kinematics:
    """The true motion of ``plant`` (paper frames), its specific force from the model's
    state derivative (tri-rotor in the air) or gravity alone (trainer; a tri-rotor resting
    on the ground or crashed: the support carries it)."""
    y = plant.spec.outputs(plant.x)
    att: Vec3 = (y[0], y[1], y[2])
    g_b = gravity_flu(att, gravity_of(plant))
    if plant.spec.has_ground and not plant.crashed and not plant.on_ground:
        x = plant.x
        xdot = plant.state_derivative()
        force = specific_force_flu(xdot[0:3], x[3:6], x[0:3], g_b)
    else:  # pivot at the centre of mass, or frozen: at rest, the support carries the weight
        force = (-g_b[0], -g_b[1], -g_b[2])
    return Kinematics(
        attitude=att,
        rates=(y[3], y[4], y[5]),
        position=(y[6], y[7], y[8]),
        velocity=(y[9], y[10], y[11]),
        specific_force=force,
    )


@dataclass
class SensorModel:
    """The sensors of one plant: :meth:`read` once per physics step served.

    The plant's configured noise applies (published-state stream through
    :meth:`Plant.observe`, instruments from the seed's instrument stream).
    """

    plant: Plant
    config: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self) -> None:
        cfg = self.plant.config
        self._noisy = cfg.noise.enabled
        self._noise = (
            InstrumentNoise(
                cfg.noise, rng_streams(cfg.seed, INSTRUMENT_STREAM + 1)[INSTRUMENT_STREAM]
            )
            if cfg.noise.instruments_enabled
            else None
        )

    def read(self) -> SensorReadings:
        """All readings at the plant's current time (one noise draw of each stream when noisy)."""
        plant = self.plant
        noisy = plant.observe() if self._noisy else None
        draw = self._noise.draw() if self._noise is not None else None
        return read(kinematics(plant), self.config, plant.time_s, noisy, draw)

    def read_inertial(self) -> InertialReadings:
        """The inertial readings at the plant's current time (the same draws as :meth:`read`)."""
        plant = self.plant
        noisy = plant.observe() if self._noisy else None
        draw = self._noise.draw() if self._noise is not None else None
        return read_inertial(
            kinematics(plant), plant.time_s, noisy, draw[0:3] if draw is not None else None
        )


__all__ = [
    "DEFAULT_HOME",
    "DEFAULT_MAG_FIELD_NED",
    "InertialReadings",
    "Kinematics",
    "SensorConfig",
    "SensorModel",
    "SensorReadings",
    "geodetic",
    "isa_pressure_pa",
    "kinematics",
    "pressure_altitude_m",
    "quaternion_from_euler",
    "read",
    "read_inertial",
    "rotation_ned_frd",
]
