"""PX4 airframes from vehicle files (companion/px4_airframe.py, ``ffb export px4-airframe``)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from companion.px4_airframe import (
    AirframeError,
    airframe_name,
    airframe_params,
    render_airframe,
)
from sitl_plant.backends.px4_simulator import N_CONTROLS, map_controls
from vehicle_defs import bundled, bundled_text, parse


def _params(vehicle, target: str = "sitl") -> dict[str, float]:
    return {p.name: p.value for p in airframe_params(vehicle, target)}


def _outputs_toml(rows: list[tuple[str, int, int, int, str, int]]) -> str:
    return "".join(
        f'\n[[outputs]]\nactuator = "{a}"\nchannel = {c}\npwm_min_us = {lo}\npwm_max_us = {hi}\n'
        f'px4_group = "{g}"\npx4_index = {i}\n'
        for a, c, lo, hi, g, i in rows
    )


#: motors on outputs 5-7 as PX4 motors 3, 1, 2; servos on 1-3 as PX4 servos 2, 3, 1,
#: servo2 wired reversed
PERMUTED = [
    ("motor1", 5, 1100, 1900, "motor", 3),
    ("motor2", 6, 1100, 1900, "motor", 1),
    ("motor3", 7, 1100, 1900, "motor", 2),
    ("servo1", 1, 1000, 2000, "servo", 2),
    ("servo2", 2, 2000, 1000, "servo", 3),
    ("servo3", 3, 1000, 2000, "servo", 1),
]


def _permuted():
    return parse(bundled_text("trirotor") + _outputs_toml(PERMUTED), "permuted.toml")


def test_trirotor_rotor_positions_thrust_and_moment_coefficients() -> None:
    p = _params(bundled("trirotor"))
    assert p["CA_AIRFRAME"] == 8 and p["CA_ROTOR_COUNT"] == 3 and p["CA_SV_TL_COUNT"] == 3
    arm = 0.25  # the bundled file's arm_m
    for i, deg in enumerate((0.0, 120.0, 240.0)):  # FLU counter-clockwise; FRD y = -FLU y
        assert p[f"CA_ROTOR{i}_PX"] == pytest.approx(arm * math.cos(math.radians(deg)), abs=1e-12)
        assert p[f"CA_ROTOR{i}_PY"] == pytest.approx(-arm * math.sin(math.radians(deg)), abs=1e-12)
        # kf w_max^2 with kf 1.8e-5 N/(rad/s)^2, w_max 10^4 rpm = 1047.1975 rad/s
        assert p[f"CA_ROTOR{i}_CT"] == pytest.approx(19.7392088, rel=1e-7)
        assert p[f"CA_ROTOR{i}_KM"] == pytest.approx(2.88e-7 / 1.8e-5, rel=1e-12)  # 0.016
        assert p[f"CA_ROTOR{i}_TILT"] == i + 1


def test_trirotor_tilts_are_tangential_counter_clockwise_seen_from_above() -> None:
    p = _params(bundled("trirotor"))
    for i in range(3):
        px, py = p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"]
        td = math.radians(p[f"CA_SV_TL{i}_TD"])
        dx, dy = math.cos(td), math.sin(td)  # FRD: heading clockwise from forward
        assert px * dx + py * dy == pytest.approx(0.0, abs=1e-9)  # perpendicular to the arm
        # counter-clockwise seen from above: the FLU cross product is positive, so the FRD
        # one (y flipped) is negative
        assert px * dy - py * dx < 0
        assert (p[f"CA_SV_TL{i}_MINA"], p[f"CA_SV_TL{i}_MAXA"]) == (-90.0, 90.0)
        assert p[f"CA_SV_TL{i}_CT"] == 1


def test_output_functions_follow_the_map_and_match_what_the_simulator_reads() -> None:
    vehicle = _permuted()
    p = _params(vehicle)
    assert [p[f"PWM_MAIN_FUNC{n}"] for n in (1, 2, 3, 5, 6, 7)] == [202, 203, 201, 103, 101, 102]
    assert p["PWM_MAIN_REV"] == 0b10  # output 2 (servo2)
    # the tilt of each rotor follows the actuators, not the PX4 indices
    assert p["CA_ROTOR2_TILT"] == 2  # motor1 = PX4 motor 3 (rotor 2), tilted by servo1 = servo 2
    assert p["CA_ROTOR0_TILT"] == 3  # motor2 = PX4 motor 1, tilted by servo2 = PX4 servo 3
    # PX4 SITL puts the value of output n into HIL_ACTUATOR_CONTROLS.controls[n - 1];
    # motors [0, 1], servos [-1, 1], output 2 reversed by PWM_MAIN_REV (value negated)
    value_of_function = {103: 0.3, 101: 0.5, 102: 0.7, 202: 0.1, 203: 0.2, 201: -0.4}
    controls = [0.0] * N_CONTROLS
    for n in range(1, 17):
        f = p.get(f"PWM_MAIN_FUNC{n}")
        if f is not None:
            v = value_of_function[int(f)]
            controls[n - 1] = -v if p["PWM_MAIN_REV"] & (1 << (n - 1)) else v
    mapped = map_controls(controls, vehicle.outputs)
    # motor1 = PX4 motor 3 (0.3), motor2 = motor 1, motor3 = motor 2; servo1 = servo 2 ...
    assert mapped.setpoints == pytest.approx((0.3, 0.5, 0.7, 0.1, 0.2, -0.4), abs=1e-12)


def test_trainer_has_reversible_rotors_and_no_flight_phase_checks() -> None:
    p = _params(bundled("quadrotor"))
    assert p["CA_AIRFRAME"] == 0 and p["CA_ROTOR_COUNT"] == 4 and p["CA_R_REV"] == 0b1111
    arm = 0.197
    assert [(p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"]) for i in range(4)] == [
        (arm, 0.0),
        (0.0, arm),
        (-arm, 0.0),
        (0.0, -arm),
    ]
    km = 0.0036 / 0.1188
    assert [p[f"CA_ROTOR{i}_KM"] for i in range(4)] == pytest.approx([km, -km, km, -km])
    assert p["CA_ROTOR0_CT"] == pytest.approx(0.1188 * 24.0)
    assert p["COM_DISARM_PRFLT"] == -1.0 and p["COM_DISARM_LAND"] == -1.0
    assert p["FD_FAIL_R"] == 0 and p["FD_FAIL_P"] == 0
    tri = _params(bundled("trirotor"))  # direct actuators: PX4's land detector is blind
    assert tri["COM_DISARM_PRFLT"] == -1.0 and tri["COM_DISARM_LAND"] == -1.0
    assert "FD_FAIL_R" not in tri
    assert tri["COM_OBL_RC_ACT"] == 4  # offboard lost: Land (Position mode needs RC)
    assert _params(bundled("trirotor"))["NAV_RCL_ACT"] == 0  # no RC: no RC-loss Return


def test_hardware_target_adds_the_pwm_limits_of_each_output() -> None:
    p = _params(_permuted(), "hardware")
    assert (p["PWM_MAIN_MIN5"], p["PWM_MAIN_MAX5"], p["PWM_MAIN_DIS5"]) == (1100, 1900, 1100)
    assert (p["PWM_MAIN_MIN2"], p["PWM_MAIN_MAX2"], p["PWM_MAIN_DIS2"]) == (1000, 2000, 1500)
    assert "PWM_MAIN_MIN1" not in _params(_permuted())  # SITL has no PWM limits


def test_vehicles_px4_cannot_describe_are_refused_by_name() -> None:
    rows = [r if r[0] != "servo3" else ("servo3", 3, 1000, 2000, "servo", 5) for r in PERMUTED]
    vehicle = parse(bundled_text("trirotor") + _outputs_toml(rows), "five.toml")
    with pytest.raises(AirframeError, match=r"five.toml: servo3 is PX4 servo 5"):
        airframe_params(vehicle)
    with pytest.raises(AirframeError, match="unknown target"):
        airframe_params(bundled("trirotor"), "nuttx")


def test_script_shape_comments_on_their_own_lines() -> None:
    text = render_airframe(bundled("trirotor"))
    assert text.startswith("#!/bin/sh\n")
    assert ". ${R}etc/init.d/rc.mc_defaults" in text
    for line in text.splitlines():
        assert not line or line.startswith(("#", ". ", "param set-default ")), line
        if line.startswith("param"):
            assert "#" not in line and len(line.split()) == 4
    assert airframe_name(bundled("quadrotor")) == "24002_ffb_quadrotor"


def _ffb(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, check=False
    )


def test_export_command_writes_the_airframe(tmp_path) -> None:
    out = tmp_path / "24001_ffb_trirotor"
    r = _ffb("export", "px4-airframe", "--vehicle", "trirotor", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_text() == render_airframe(bundled("trirotor"))
    bad = tmp_path / "bad.toml"
    bad.write_text('family = "trirotor"\n')
    r = _ffb("export", "px4-airframe", "--vehicle-file", str(bad))
    assert r.returncode == 2 and "bad.toml" in r.stderr
