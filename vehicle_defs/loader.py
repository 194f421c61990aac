"""Load and check vehicle files (TOML, :mod:`vehicle_defs.schema`).

:func:`load` reads one file; :func:`bundled` one of the files shipped with the
package (the paper's two vehicles); :func:`resolve` picks one from the
command-line pair ``--vehicle NAME`` / ``--vehicle-file FILE``. Every error is a
:class:`VehicleFileError` naming the file, the key and the expected unit or
range.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from vehicle_defs.outputs import Output, OutputMapError, default_outputs, parse_outputs
from vehicle_defs.schema import FAMILIES, RULE_TEXT, SCHEMA, TOP_LEVEL, UNIT_DC_GAIN, check_value


class VehicleFileError(ValueError):
    """A vehicle file that cannot be used (the message names the file and the key)."""


@dataclass(frozen=True)
class VehicleFile:
    """One loaded vehicle file.

    Attributes:
        name: the vehicle's name (``name`` in the file, else the file's stem).
        family: ``trirotor`` or ``quadrotor`` (the hinged trainer).
        description: free text from the file ('' if absent).
        source: where it came from (a path, or ``bundled:NAME``).
        text: the file's text as read.
        params: the SI parameters by dataclass field name (``mass``, ``inertia``, ...);
            ``inertia`` is a tuple of three floats.
        sha256: hash of ``family`` and ``params`` (not of comments or layout), the
            identity a saved design is checked against.
        outputs: where each actuator sits on an autopilot, in wire order
            (:mod:`vehicle_defs.outputs`; the defaults when the file has no ``[[outputs]]``).
    """

    name: str
    family: str
    description: str
    source: str
    text: str
    params: dict[str, Any]
    sha256: str
    outputs: tuple[Output, ...] = ()


def _lookup(data: dict, dotted: str) -> tuple[bool, Any]:
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def _leaves(data: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in data.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _leaves(v, path + ".")
        else:
            out.append(path)
    return out


def parse(text: str, source: str, default_name: str = "vehicle") -> VehicleFile:
    """Check and convert the TOML ``text`` of a vehicle file (``source`` names it in errors).

    Raises:
        VehicleFileError: TOML syntax, unknown family, missing, unknown or out-of-range
            keys, actuators without unit DC gain, or a tri-rotor that cannot hover within
            its motor limit.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VehicleFileError(f"{source}: not valid TOML: {exc}") from None
    family = data.get("family")
    if family not in FAMILIES:
        raise VehicleFileError(
            f"{source}: key 'family': must be one of {', '.join(repr(f) for f in FAMILIES)}, "
            f"got {family!r}"
        )
    keys = SCHEMA[family]
    known = {k.path for k in keys} | set(TOP_LEVEL)
    try:
        outputs = (
            parse_outputs(data.pop("outputs"), family, source)
            if "outputs" in data
            else default_outputs(family)
        )
    except OutputMapError as exc:
        raise VehicleFileError(str(exc)) from None
    unknown = [p for p in _leaves(data) if p not in known]
    if unknown:
        raise VehicleFileError(
            f"{source}: unknown key {unknown[0]!r} for family {family!r} "
            f"(expected: {', '.join(k.path for k in keys)})"
        )
    params: dict[str, Any] = {}
    for key in keys:
        found, value = _lookup(data, key.path)
        expect = f"{RULE_TEXT[key.rule]}, in {key.unit}"
        if not found:
            raise VehicleFileError(f"{source}: missing key {key.path!r} ({expect})")
        if not check_value(value, key.rule):
            raise VehicleFileError(f"{source}: key {key.path!r} must be {expect}, got {value!r}")
        if key.rule == "triple_positive":
            params[key.param] = tuple(float(v) for v in value)
        else:
            v = float(value)
            params[key.param] = key.to_si(v) if key.to_si else v
    for table, pole, gain in UNIT_DC_GAIN.get(family, ()):
        if params[gain] != -params[pole]:
            raise VehicleFileError(
                f"{source}: key '{table}.gain_per_s' must equal -{table}.pole_per_s "
                f"(unit DC gain: the setpoint is the steady value), got {params[gain]!r} "
                f"with pole {params[pole]!r} 1/s"
            )
    if family == "trirotor":
        _check_hover(params, source)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise VehicleFileError(f"{source}: key 'name' must be a non-empty string, got {name!r}")
    blob = json.dumps({"family": family, "params": params}, sort_keys=True)
    return VehicleFile(
        name=name,
        family=family,
        description=str(data.get("description", "")),
        source=source,
        text=text,
        params=params,
        sha256=hashlib.sha256(blob.encode()).hexdigest(),
        outputs=outputs,
    )


def trirotor_hover_trim(
    mass: float, g: float, arm: float, kf: float, kt: float
) -> tuple[float, float]:
    """Tri-rotor hover trim at zero attitude ``(omega rad/s, alpha rad)``, all motors at
    ``omega`` and all servos at ``alpha``: ``tan alpha = kt / (l kf)`` cancels the drag yaw
    torque, ``3 kf omega^2 cos alpha = M g`` carries the weight (mass kg, g m/s^2, arm m,
    kf N/(rad/s)^2, kt N m/(rad/s)^2; ``l kf > 0``). The one trim of the companion's model and
    the plant's."""
    alpha = math.atan2(kt, arm * kf)
    omega = math.sqrt(mass * g / (3.0 * kf * math.cos(alpha)))
    return omega, alpha


def hover_speed(params: dict[str, Any]) -> tuple[float, float]:
    """:func:`trirotor_hover_trim` of a tri-rotor file's parameters ``(omega, alpha)``."""
    return trirotor_hover_trim(
        params["mass"], params["g"], params["arm"], params["kf"], params["kt"]
    )


#: Largest hover motor speed accepted, as a fraction of the motor limit (control headroom).
HOVER_FRACTION_MAX = 0.9


def _check_hover(params: dict[str, Any], source: str) -> None:
    omega, alpha = hover_speed(params)
    limit = params["motor_speed_max"]
    if omega > HOVER_FRACTION_MAX * limit:
        rpm = 60.0 / (2.0 * math.pi)
        raise VehicleFileError(
            f"{source}: cannot hover within the motor limit: hover needs {omega * rpm:.0f} RPM "
            f"({omega:.1f} rad/s) per motor, more than {100 * HOVER_FRACTION_MAX:.0f} % of "
            f"motors.speed_max_rpm = {limit * rpm:.0f} RPM (raise the limit or the thrust "
            "coefficient, or lower the mass)"
        )
    if not alpha < params["servo_angle_max"]:
        raise VehicleFileError(
            f"{source}: the hover tilt {alpha:.3f} rad exceeds servos.angle_max_rad"
        )


def load(path: str | Path) -> VehicleFile:
    """Read and check the vehicle file at ``path``.

    Raises:
        VehicleFileError: unreadable file, or any problem :func:`parse` reports.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise VehicleFileError(f"{p}: cannot read the vehicle file: {exc.strerror}") from None
    return parse(text, str(p), p.stem)


def bundled_names() -> tuple[str, ...]:
    """Names of the bundled vehicle files (the paper's vehicles)."""
    folder = resources.files("vehicle_defs") / "bundled"
    return tuple(
        sorted(f.name[: -len(".toml")] for f in folder.iterdir() if f.name.endswith(".toml"))
    )


def bundled_text(name: str) -> str:
    """The text of bundled file ``name`` (ValueError for an unknown name)."""
    if name not in bundled_names():
        raise VehicleFileError(
            f"unknown bundled vehicle {name!r} (one of {', '.join(bundled_names())})"
        )
    return (resources.files("vehicle_defs") / "bundled" / f"{name}.toml").read_text("utf-8")


_BUNDLED: dict[str, VehicleFile] = {}


def bundled(name: str) -> VehicleFile:
    """The bundled vehicle ``name`` (read once per process)."""
    if name not in _BUNDLED:
        _BUNDLED[name] = parse(bundled_text(name), f"bundled:{name}", name)
    return _BUNDLED[name]


def resolve(vehicle: str | None, vehicle_file: str | Path | None) -> VehicleFile:
    """The vehicle of ``--vehicle NAME`` or ``--vehicle-file FILE`` (the file wins when both
    are given and its family must then match ``NAME``'s)."""
    if vehicle_file is None:
        return bundled(vehicle or "trirotor")
    vf = load(vehicle_file)
    if vehicle is not None and vehicle in FAMILIES and vf.family != vehicle:
        raise VehicleFileError(
            f"{vehicle_file}: family {vf.family!r} does not match --vehicle {vehicle}"
        )
    return vf
