"""The one sensor model (sitl_plant/sensors.py) against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.sensors import (
    Kinematics,
    SensorConfig,
    SensorModel,
    course_deg,
    geodetic,
    isa_pressure_pa,
    pressure_altitude_m,
    quaternion_from_euler,
    read,
    specific_force_flu,
)
from sitl_plant.uncertainty import SensorNoiseSpec, parse_sensor_noise

G0 = 9.80665


def _model(vehicle: str, **kw: object) -> SensorModel:
    return SensorModel(Plant(PlantConfig(vehicle=vehicle, **kw), compiled=False))  # type: ignore[arg-type]


def test_trainer_level_at_rest_reads_minus_g_and_no_rate() -> None:
    r = _model("quadrotor").read()
    assert r.accel == pytest.approx((0.0, 0.0, -G0), abs=1e-12)
    assert r.gyro == (0.0, 0.0, 0.0)
    assert r.quaternion == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-15)
    assert r.position_ned == (0.0, 0.0, 0.0) and r.velocity_ned == (0.0, 0.0, 0.0)
    home = SensorConfig().home
    assert (r.lat_deg, r.lon_deg, r.alt_m) == pytest.approx(home, abs=1e-12)


def test_trirotor_hover_trim_reads_its_thrust_minus_g() -> None:
    model = _model("trirotor")
    g = model.plant.spec.params.g  # type: ignore[union-attr]
    r = model.read()
    assert r.accel == pytest.approx((0.0, 0.0, -g), abs=1e-9)
    assert r.position_ned == pytest.approx((0.0, 0.0, -1.0))  # default start 1 m up (NWU z = 1)
    assert r.alt_m == pytest.approx(SensorConfig().home[2] + 1.0)


def test_accelerometer_reads_thrust_whatever_the_motion() -> None:
    """At trim thrust with body velocity (V, 0, 0) and yaw rate r (FLU) the kinematic
    terms cancel: v' = g_b - w x v + T/M, so f = v' + w x v - g_b = T/M = (0, 0, g)."""
    model = _model("trirotor")
    plant = model.plant
    g = plant.spec.params.g  # type: ignore[union-attr]
    x = list(plant.x)
    x[0:3] = [4.0, 0.0, 0.0]
    x[3:6] = [0.0, 0.0, 0.5]
    plant.x = x
    r = model.read()
    assert r.accel == pytest.approx((0.0, 0.0, -g), abs=1e-9)
    assert r.gyro == pytest.approx((0.0, 0.0, -0.5))  # FLU r = 0.5 is FRD r = -0.5
    assert r.velocity_ned == pytest.approx((4.0, 0.0, 0.0))


def test_steady_circle_specific_force_is_centripetal() -> None:
    """Level turn at speed V, yaw rate r: v' = 0 in the body, the accelerometer reads
    the centripetal V^2/R = r V toward the centre plus the lift that carries g."""
    v, rate = 5.0, 0.4
    g_b = (0.0, 0.0, -G0)  # level, FLU
    f = specific_force_flu((0.0, 0.0, 0.0), (0.0, 0.0, rate), (v, 0.0, 0.0), g_b)
    assert f == pytest.approx((0.0, rate * v, G0))  # left (FLU +y) for a left turn (r > 0)
    kin = Kinematics((0.0, 0.0, 0.0), (0.0, 0.0, rate), (0.0, 0.0, 0.0), (v, 0.0, 0.0), f)
    r = read(kin, SensorConfig(), 0.0)
    assert r.accel == pytest.approx((0.0, -rate * v, -G0))  # FRD: y right, z down


def test_known_rotation_rotates_gravity_and_field() -> None:
    """NED yaw 90 deg (nose east), roll 30 deg: gravity reaction and earth field in body FRD."""
    roll, yaw = math.radians(30.0), math.radians(90.0)
    field = (0.2, 0.05, 0.45)
    # paper frame: (phi, -theta, -psi) of the NED angles
    model = SensorModel(
        Plant(PlantConfig(vehicle="quadrotor", initial_attitude=(roll, 0.0, -yaw)), compiled=False),
        SensorConfig(mag_field_ned=field),
    )
    r = model.read()
    assert r.euler == pytest.approx((roll, 0.0, yaw))
    sr, cr = 0.5, math.sqrt(3.0) / 2.0
    assert r.accel == pytest.approx((0.0, -G0 * sr, -G0 * cr), abs=1e-12)
    mn, me, md = field
    # yaw 90: body x = east, body y = -north; then roll about x
    assert r.mag == pytest.approx((me, -cr * mn + sr * md, sr * mn + cr * md), abs=1e-12)
    c45, s45 = math.cos(math.pi / 4), math.sin(math.pi / 4)
    c15, s15 = math.cos(math.pi / 12), math.sin(math.pi / 12)
    # q = q_z(90 deg) q_x(30 deg)
    assert r.quaternion == pytest.approx((c45 * c15, c45 * s15, s45 * s15, s45 * c15), abs=1e-12)


def test_quaternion_rotates_as_the_euler_matrix() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        e = rng.uniform([-1.0, -1.2, -3.0], [1.0, 1.2, 3.0])
        w, x, y, z = quaternion_from_euler(e)
        rq = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        r, p, yaw = e
        rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
        ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
        rz = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        )
        np.testing.assert_allclose(rq, rz @ ry @ rx, atol=1e-12)


def test_gps_offsets_of_a_known_position_and_velocity() -> None:
    home = (47.397742, 8.545594, 488.0)
    north, east, down = 1000.0, 500.0, -20.0
    lat, lon, alt = geodetic(home, (north, east, down))
    # closed form: WGS-84 meridian and prime-vertical radii at the home latitude
    a, e2 = 6378137.0, 0.00669437999014
    s = math.sin(math.radians(home[0]))
    r_m = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    r_n = a / math.sqrt(1 - e2 * s * s)
    assert lat == pytest.approx(home[0] + math.degrees(north / (r_m + home[2])), abs=1e-12)
    assert lon == pytest.approx(
        home[1] + math.degrees(east / ((r_n + home[2]) * math.cos(math.radians(home[0])))),
        abs=1e-12,
    )
    assert alt == pytest.approx(508.0)
    # and the great-circle distance (sphere, R = 6371 km) agrees to 0.5 %
    p1, p2 = math.radians(home[0]), math.radians(lat)
    dl = math.radians(lon - home[1])
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    dist = 2 * 6371000.0 * math.asin(math.sqrt(h))
    assert dist == pytest.approx(math.hypot(north, east), rel=5e-3)
    assert course_deg((3.0, 4.0, 0.0)) == pytest.approx(math.degrees(math.atan2(4, 3)))
    assert course_deg((-1.0, -1.0, 0.0)) == pytest.approx(225.0)
    assert course_deg((0.0, -2.0, 0.0)) == pytest.approx(270.0)
    assert course_deg((0.0, 0.0, 1.0)) == 0.0


def test_trirotor_position_and_velocity_ned_from_home() -> None:
    model = _model("trirotor", initial_position=(10.0, -5.0, 2.0))  # NWU: 5 m east, 2 m up
    plant = model.plant
    x = list(plant.x)
    x[0:3] = [3.0, -4.0, 0.0]  # body FLU, level, yaw 0: 3 m/s north, 4 m/s east
    plant.x = x
    r = model.read()
    assert r.position_ned == pytest.approx((10.0, 5.0, -2.0))
    assert r.velocity_ned == pytest.approx((3.0, 4.0, 0.0))
    assert r.ground_speed == pytest.approx(5.0)
    assert r.course_deg == pytest.approx(math.degrees(math.atan2(4.0, 3.0)))
    lat, lon, alt = geodetic(SensorConfig().home, (10.0, 5.0, -2.0))
    assert (r.lat_deg, r.lon_deg, r.alt_m) == (lat, lon, alt)


@pytest.mark.parametrize(
    ("alt", "pressure"), [(0.0, 101325.0), (1000.0, 89874.6), (5000.0, 54019.9)]
)
def test_isa_pressure(alt: float, pressure: float) -> None:
    assert isa_pressure_pa(alt) == pytest.approx(pressure, abs=0.05)
    assert pressure_altitude_m(isa_pressure_pa(alt)) == pytest.approx(alt, abs=1e-6)


def test_isa_above_the_tropopause_and_baro_readings() -> None:
    assert isa_pressure_pa(11000.0) == pytest.approx(22632.1, abs=0.1)  # ISA table
    assert isa_pressure_pa(15000.0) == pytest.approx(12044.6, abs=0.5)
    assert pressure_altitude_m(12044.6) == pytest.approx(15000.0, abs=0.5)
    with pytest.raises(ValueError, match="> 0 Pa"):
        pressure_altitude_m(0.0)
    r = read(
        Kinematics((0.0,) * 3, (0.0,) * 3, (0.0, 0.0, 512.0), (0.0,) * 3, (0.0, 0.0, G0)),
        SensorConfig(home=(0.0, 0.0, 488.0)),
        1.5,
    )
    assert r.alt_m == pytest.approx(1000.0)
    assert r.pressure_pa == pytest.approx(89874.6, abs=0.05)
    assert r.pressure_hpa == pytest.approx(898.746, abs=5e-4)
    assert r.temperature_c == pytest.approx(8.5)
    assert r.pressure_alt_m == pytest.approx(1000.0, abs=1e-6)
    assert r.diff_pressure_pa == 0.0 and r.time_s == 1.5


def test_noise_is_seeded_and_of_the_configured_size() -> None:
    noise = SensorNoiseSpec(rate_rad_s=0.01, accel_m_s2=0.2, baro_pa=3.0, mag_gauss=0.005)
    a = _model("quadrotor", noise=noise, seed=4)
    b = _model("quadrotor", noise=noise, seed=4)
    ra = [a.read() for _ in range(2000)]
    rb = [b.read() for _ in range(2000)]
    assert [r.accel for r in ra] == [r.accel for r in rb]
    acc = np.array([r.accel for r in ra]) - (0.0, 0.0, -G0)
    assert np.std(acc, axis=0) == pytest.approx([0.2] * 3, rel=0.1)
    assert np.std([r.pressure_pa for r in ra]) == pytest.approx(3.0, rel=0.1)
    assert np.std(np.array([r.gyro for r in ra]), axis=0) == pytest.approx([0.01] * 3, rel=0.1)
    mag0 = read(
        Kinematics((0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0, 0.0, G0)),
        SensorConfig(),
        0.0,
    ).mag
    assert np.std(np.array([r.mag for r in ra]) - mag0, axis=0) == pytest.approx(
        [0.005] * 3, rel=0.1
    )


def test_instrument_noise_leaves_the_published_noise_as_it_was() -> None:
    base = SensorNoiseSpec(attitude_rad=0.01)
    more = SensorNoiseSpec(attitude_rad=0.01, accel_m_s2=0.5)
    a, b = _model("quadrotor", noise=base, seed=9), _model("quadrotor", noise=more, seed=9)
    for _ in range(5):
        assert a.read().euler == b.read().euler


def test_crashed_trirotor_reads_at_rest_on_the_ground() -> None:
    model = _model("trirotor", initial_position=(0.0, 0.0, 0.05))
    plant = model.plant
    for _ in range(2000):
        plant.step((0.0,) * 6)
        if plant.crashed:
            break
    assert plant.crashed
    r = model.read()
    assert r.accel == pytest.approx((0.0, 0.0, -plant.spec.params.g), abs=1e-6)  # type: ignore[union-attr]
    assert r.velocity_ned == pytest.approx((0.0, 0.0, 0.0))
    assert all(map(math.isfinite, (*r.accel, *r.gyro, *r.quaternion)))


def test_sensor_noise_option_takes_four_or_seven_numbers() -> None:
    assert parse_sensor_noise("none") == SensorNoiseSpec()
    assert parse_sensor_noise("0.1,0,0,0") == SensorNoiseSpec(attitude_rad=0.1)
    assert parse_sensor_noise("0,0,0,0,0.2,3,0.01") == SensorNoiseSpec(
        accel_m_s2=0.2, baro_pa=3.0, mag_gauss=0.01
    )
    with pytest.raises(ValueError, match="four numbers"):
        parse_sensor_noise("1,2")
    with pytest.raises(ValueError, match="baro_pa"):
        parse_sensor_noise("0,0,0,0,0,-1,0")


def test_bad_sensor_config_is_refused_with_its_name() -> None:
    with pytest.raises(ValueError, match="latitude"):
        SensorConfig(home=(95.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="mag_field_ned"):
        SensorConfig(mag_field_ned=(0.1, float("nan"), 0.3))
