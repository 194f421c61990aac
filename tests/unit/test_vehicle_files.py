"""Vehicle files: the bundled paper vehicles, the one source of the numbers, clear errors."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.vehicles import quadrotor_params as cq
from companion.vehicles import trirotor as ct_
from companion.vehicles.profile import load_profile
from sitl_plant.dynamics import quadrotor as pq
from sitl_plant.dynamics import trirotor as pt
from sitl_plant.vehicles import vehicle_spec
from vehicle_defs import VehicleFileError, bundled, bundled_names, bundled_text, load, parse

ROOT = Path(__file__).resolve().parents[2]


def _write(tmp_path: Path, text: str, name: str = "v.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _edit(name: str, old: str, new: str) -> str:
    text = bundled_text(name)
    assert old in text
    return text.replace(old, new)


def test_bundled_files_hold_the_papers_numbers():
    """The published parameters (docs/method.md sections 4 and 5), written here independently."""
    assert bundled_names() == ("quadrotor", "trirotor")
    t = bundled("trirotor").params
    assert t["mass"] == 1.5 and t["inertia"] == (0.02, 0.02, 0.035) and t["arm"] == 0.25
    assert t["kf"] == 1.8e-5 and t["kt"] == 2.88e-7 and t["g"] == 9.81
    assert (t["c_m"], t["k_m"], t["c_s"], t["k_s"]) == (-20.0, 20.0, -50.0, 50.0)
    assert t["motor_speed_max"] == pytest.approx(1e4 * 2 * math.pi / 60, rel=1e-15)
    assert t["servo_angle_max"] == pytest.approx(math.pi / 2, rel=1e-15)
    q = bundled("quadrotor").params
    assert q == {
        "inertia": (0.0552, 0.0552, 0.110),
        "arm": 0.197,
        "kf": 0.1188,
        "kt": 0.0036,
        "voltage_max": 24.0,
    }


@pytest.mark.parametrize(
    "cls",
    [ct_.TriRotorParams, cq.QuadrotorParams, pt.TrirotorParams, pq.QuadrotorParams],
)
def test_parameter_dataclasses_have_no_numbers_of_their_own(cls):
    """No field has a default: every number comes from a vehicle file."""
    for f in dataclasses.fields(cls):
        assert f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING, f.name


def test_no_parameter_literals_left_in_the_model_modules():
    """Grep: the paper's parameter values appear in no model module, only in the TOML files."""
    values = ["1.8e-5", "2.88e-7", "0.0552", "0.1188", "0.0036", "0.197", "0.035", "9.81"]
    files = [
        "companion/vehicles/trirotor.py",
        "companion/vehicles/quadrotor_params.py",
        "companion/runtime/controller.py",
        "companion/runtime/failsafe.py",
        "sitl_plant/dynamics/trirotor.py",
        "sitl_plant/dynamics/quadrotor.py",
        "sitl_plant/vehicles.py",
    ]
    for rel in files:
        code = (ROOT / rel).read_text()
        for v in values:
            assert not re.search(rf"(?<![\d.]){re.escape(v)}(?![\d])", code), (rel, v)


def test_a_changed_file_reaches_both_sides(tmp_path):
    """Mass 2.0 kg and slower motors in a file: companion and plant both see them, and agree."""
    text = _edit("trirotor", "mass_kg = 1.5", "mass_kg = 2.0")
    text = text.replace(
        "pole_per_s = -20.0\ngain_per_s = 20.0", "pole_per_s = -12.0\ngain_per_s = 12.0"
    )
    path = _write(tmp_path, text)
    prof = load_profile(None, str(path))
    spec = vehicle_spec(None, str(path))
    assert prof.params.mass == 2.0 == spec.params.mass
    assert prof.params.c_m == -12.0 == spec.params.c_m
    hover = math.sqrt(2.0 * 9.81 / (3 * 1.8e-5 * math.cos(math.atan(2.88e-7 / (0.25 * 1.8e-5)))))
    np.testing.assert_allclose(prof.trim[:3], hover, rtol=1e-12)
    np.testing.assert_allclose(spec.u_trim[:3], hover, rtol=1e-12)
    # the nominal model's hover is an equilibrium of the plant's equations too
    x = pt.initial_state(spec.params)
    np.testing.assert_allclose(pt.rhs(x, spec.u_trim, spec.params)[:12], 0.0, atol=1e-12)


def test_trainer_file_reaches_both_sides(tmp_path):
    path = _write(tmp_path, _edit("quadrotor", "[0.0552, 0.0552, 0.110]", "[0.08, 0.07, 0.15]"))
    prof = load_profile(None, str(path))
    spec = vehicle_spec("quadrotor", str(path))
    assert prof.params.inertia == (0.08, 0.07, 0.15) == spec.params.inertia
    B = cq.input_matrix(prof.params)
    assert B[0, 3] == pytest.approx(0.197 * 0.1188 / 0.08)
    assert B[2, 1] == pytest.approx(0.0036 / 0.15)


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        (
            "mass_kg = 1.5\n",
            "",
            r"v\.toml: missing key 'body\.mass_kg' \(a finite number > 0, in kg\)",
        ),
        (
            "mass_kg = 1.5",
            "mass_kg = -1.5",
            r"v\.toml: key 'body\.mass_kg' must be a finite number > 0, in kg, got -1\.5",
        ),
        (
            'family = "trirotor"',
            'family = "hexarotor"',
            r"v\.toml: key 'family': must be one of 'trirotor', 'quadrotor', got 'hexarotor'",
        ),
        ("arm_m = 0.25", "arm_m = 0.25\nwingspan_m = 2", r"unknown key 'body\.wingspan_m'"),
        (
            "inertia_kg_m2 = [0.02, 0.02, 0.035]",
            "inertia_kg_m2 = [0.02, 0.02]",
            r"'body\.inertia_kg_m2' must be a list of three finite numbers > 0, in kg m\^2",
        ),
        (
            "mass_kg = 1.5",
            "mass_kg = 15.0",
            r"cannot hover within the motor limit: hover needs \d+ RPM",
        ),
        (
            "pole_per_s = -20.0",
            "pole_per_s = -25.0",
            r"'motors\.gain_per_s' must equal -motors\.pole_per_s",
        ),
        ("mass_kg = 1.5", "mass_kg = = 1.5", r"v\.toml: not valid TOML"),
        (
            "pole_per_s = -50.0",
            "pole_per_s = 50.0",
            r"'servos\.pole_per_s' must be a finite number < 0, in 1/s",
        ),
    ],
)
def test_bad_files_name_the_file_the_key_and_the_unit(tmp_path, old, new, pattern):
    path = _write(tmp_path, _edit("trirotor", old, new))
    with pytest.raises(VehicleFileError, match=pattern):
        load(path)


def test_missing_file_and_family_mismatch(tmp_path):
    with pytest.raises(VehicleFileError, match="cannot read the vehicle file"):
        load(tmp_path / "nope.toml")
    path = _write(tmp_path, bundled_text("quadrotor"))
    with pytest.raises(VehicleFileError, match="does not match --vehicle trirotor"):
        vehicle_spec("trirotor", str(path))


def test_hash_ignores_comments_but_not_numbers():
    base = bundled("trirotor")
    assert parse("# a comment\n" + base.text, "x").sha256 == base.sha256
    assert parse(base.text.replace("mass_kg = 1.5", "mass_kg = 1.6"), "x").sha256 != base.sha256


def _ffb(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True, timeout=60
    )


def test_ffb_vehicles_list_and_show():
    out = _ffb("vehicles", "list")
    assert out.returncode == 0
    assert re.search(r"^trirotor\s+trirotor\s+the paper's", out.stdout, re.M)
    assert re.search(r"^quadrotor\s+quadrotor\s+", out.stdout, re.M)
    show = _ffb("vehicles", "show", "trirotor")
    assert show.returncode == 0 and show.stdout == bundled_text("trirotor")
    bad = _ffb("vehicles", "show", "hexarotor")
    assert bad.returncode == 2 and "unknown bundled vehicle 'hexarotor'" in bad.stderr


def test_sitl_cli_refuses_a_bad_vehicle_file(tmp_path):
    path = _write(tmp_path, _edit("trirotor", "mass_kg = 1.5", "mass_kg = -2"))
    out = subprocess.run(
        [sys.executable, "-m", "sitl_plant.cli", "--vehicle-file", str(path), "--duration", "0.1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "body.mass_kg" in out.stderr and "in kg" in out.stderr


def test_one_hover_trim_balances_weight_and_drag_torque_for_companion_and_plant() -> None:
    """The trim of the shared fields: the rotor thrust vector's vertical sum carries ``M g`` and
    the tilted thrust's yaw torque ``l kf w^2 sin a`` cancels the drag torque ``kt w^2 cos a``
    (independent check by the force and torque balance); both sides use it bit for bit."""
    p = pt.nominal_params()
    omega, alpha = p.hover_trim()
    q = omega * omega
    assert 3.0 * p.kf * q * math.cos(alpha) == pytest.approx(p.mass * p.g, rel=1e-14)
    assert p.arm * p.kf * q * math.sin(alpha) == pytest.approx(
        p.kt * q * math.cos(alpha), rel=1e-14
    )
    trim = pt.hover_trim(p)
    assert (trim.omega, trim.alpha) == (omega, alpha)
    companion = ct_.TriRotorParams.from_vehicle(bundled("trirotor")).hover_actuators()
    assert companion.tolist() == [omega] * 3 + [alpha] * 3
