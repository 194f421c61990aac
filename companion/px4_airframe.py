"""PX4 airframes of the project's vehicles, from the vehicle file and its output map.

``ffb export px4-airframe --vehicle NAME`` writes a PX4 airframe script (a file for
``ROMFS/px4fmu_common/init.d-posix/airframes/`` in SITL, ``init.d/airframes/`` on a
flight controller, named ``<SYS_AUTOSTART>_<name>``) holding:

* **Geometry** for PX4's control allocation (its own modes and failsafes fly the
  vehicle with it; the companion's direct actuator setpoints bypass it). Frames: PX4's
  body FRD; the models' FLU positions are converted (``y -> -y``).

  - Tri-rotor: ``CA_AIRFRAME 8`` (multirotor with tilt), three rotors at the arm length
    (motor 1 forward, motors 2 and 3 at 120 and 240 deg counter-clockwise seen from
    above), thrust coefficient ``CA_ROTORn_CT = kf w_max^2`` (N at full speed), moment
    coefficient ``CA_ROTORn_KM = kt / kf`` (all rotors turn the same way; the model's
    drag torque is that of a counter-clockwise rotor, positive in PX4), and three tilt
    servos (``CA_SV_TL*``), each tilting its rotor about the arm, tangentially,
    counter-clockwise seen from above at the servo's maximum (``CA_SV_TLn_TD``, deg
    clockwise from forward), over ``+-servos.angle_max_rad``, used for yaw.
  - Trainer: ``CA_AIRFRAME 0``, four reversible rotors (``CA_R_REV``) in the plus
    layout of the model (1 forward, 2 right, 3 back, 4 left; 1 and 3 counter-clockwise),
    ``CA_ROTORn_CT = kf V_max`` (N at full voltage; the model's thrust is linear in the
    voltage, PX4's allocation assumes it quadratic: a hover-free vehicle never uses it
    for lift), ``CA_ROTORn_KM = +-kt / kf``.

* **Outputs**, from the output map (:mod:`vehicle_defs.outputs`): output ``channel``
  gets function Motor ``px4_index`` (101 + index - 1) or Servo ``px4_index`` (201 + ...)
  in ``PWM_MAIN_FUNC{channel}``; an output whose ``pwm_min_us > pwm_max_us`` is
  reversed (``PWM_MAIN_REV``). This is the relation the plant as PX4's simulator reads
  back (HIL_ACTUATOR_CONTROLS entry ``channel - 1``). With ``target="hardware"`` the PWM
  limits of each output follow (``PWM_MAIN_MINn``/``MAXn``, disarmed and failsafe
  values: motors at their bottom, servos and reversible motors at the centre); PX4's
  SITL build has no such parameters (its simulated outputs are normalised).

* **Checks**: no RC on this vehicle (``COM_RC_IN_MODE 4``, offboard keeps flying on RC
  loss: ``COM_RCL_EXCEPT`` offboard bit, and no RC-loss action: ``NAV_RCL_ACT 0``; with
  the default Return, measured on PX4 SITL, PX4 left OFFBOARD for Return 3.5 s after
  entering it although the offboard exception was set), the offboard signal lost after
  ``COM_OF_LOSS_T``, then Land (``COM_OBL_RC_ACT 4``: with the default, Position mode,
  which needs RC, PX4 took no action at all; measured in the air on PX4 SITL: still in
  OFFBOARD 5.2 s after the last offboard signal, Land 1.1 s after it with this setting). The
  hinged trainer cannot translate or take off, so what PX4 would
  decide from flight phases is switched off: auto-disarm before take-off and after a
  landing (``COM_DISARM_PRFLT``, ``COM_DISARM_LAND`` -1) and the attitude failure
  detector (``FD_FAIL_R``, ``FD_FAIL_P`` 0). Its estimator needs nothing else: the plant
  reports the pivot as a GPS position at rest, so EKF2 converges on a fixed point.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from vehicle_defs import VehicleFile, resolve
from vehicle_defs.outputs import Output

#: The ``SYS_AUTOSTART`` of each family's airframe (a range PX4's own airframes leave free).
AUTOSTART = {"trirotor": 24001, "quadrotor": 24002}
#: PX4's output functions: Motor1 = 101 ... Motor12 = 112, Servo1 = 201 ... Servo8 = 208.
FUNCTION_BASE = {"motor": 100, "servo": 200}
#: MAV_TYPE: tricopter, quadrotor.
MAV_TYPE = {"trirotor": 15, "quadrotor": 2}
#: PX4 tilt servos (``CA_SV_TL_COUNT`` at most 4); tilt angle limits, deg.
MAX_TILTS = 4
TILT_LIMIT_DEG = 90.0
TARGETS = ("sitl", "hardware")


class AirframeError(ValueError):
    """A vehicle that PX4's airframe parameters cannot describe (names what and why)."""


@dataclass(frozen=True)
class Param:
    """One ``param set-default NAME VALUE`` line and its comment."""

    name: str
    value: float | int
    comment: str = ""

    def lines(self) -> list[str]:
        """The comment (its own line: NuttX's shell takes no trailing comments) and the command."""
        v = self.value
        text = str(v) if isinstance(v, int) else _float(v + 0.0)  # + 0.0: no "-0.0"
        head = [f"# {self.comment}"] if self.comment else []
        return [*head, f"param set-default {self.name} {text}"]


def _float(v: float) -> str:
    if not math.isfinite(v):
        raise AirframeError(f"parameter value {v} is not finite")
    text = f"{v:.6g}"
    return text if any(c in text for c in ".e") else f"{text}.0"


def airframe_name(vehicle: VehicleFile) -> str:
    """The airframe's file name: ``<SYS_AUTOSTART>_ffb_<vehicle name>``."""
    safe = "".join(c if c.isalnum() else "_" for c in vehicle.name.lower())
    return f"{AUTOSTART[vehicle.family]}_ffb_{safe}"


def _by_name(outputs: tuple[Output, ...]) -> dict[str, Output]:
    return {o.actuator: o for o in outputs}


def trirotor_geometry(vehicle: VehicleFile) -> list[Param]:
    """Control-allocation parameters of a tri-rotor (see the module docstring)."""
    p = vehicle.params
    out = _by_name(vehicle.outputs)
    ct = p["kf"] * p["motor_speed_max"] ** 2
    km = p["kt"] / p["kf"]
    angle_deg = math.degrees(p["servo_angle_max"])
    if angle_deg > TILT_LIMIT_DEG + 1e-9:
        raise AirframeError(
            f"{vehicle.source}: servos.angle_max_rad {p['servo_angle_max']:.4f} rad is beyond "
            f"PX4's tilt range of +-{TILT_LIMIT_DEG:.0f} deg"
        )
    angle_deg = min(angle_deg, TILT_LIMIT_DEG)
    params = [
        Param("CA_AIRFRAME", 8, "multirotor with tilt"),
        Param("CA_ROTOR_COUNT", 3),
        Param("CA_SV_TL_COUNT", 3, "the three tilt servos"),
    ]
    for i in range(3):
        motor, servo = out[f"motor{i + 1}"], out[f"servo{i + 1}"]
        if motor.px4_group != "motor" or servo.px4_group != "servo":
            raise AirframeError(
                f"{vehicle.source}: motor{i + 1} must be a PX4 motor and servo{i + 1} a PX4 "
                f"servo (px4_group), got {motor.px4_group!r} and {servo.px4_group!r}"
            )
        if servo.px4_index > MAX_TILTS:
            raise AirframeError(
                f"{vehicle.source}: servo{i + 1} is PX4 servo {servo.px4_index}; PX4's tilt "
                f"servos are servos 1..{MAX_TILTS}"
            )
        theta = 2.0 * math.pi * i / 3.0  # FLU, counter-clockwise from forward
        r = motor.px4_index - 1
        t = servo.px4_index - 1
        # tangential tilt direction, counter-clockwise seen from above: (-sin, cos) in FLU,
        # (-sin, -cos) in FRD; as a heading, deg clockwise from forward
        td = math.degrees(math.atan2(-math.cos(theta), -math.sin(theta))) % 360.0
        params += [
            Param(f"CA_ROTOR{r}_PX", p["arm"] * math.cos(theta), f"motor{i + 1}, m forward"),
            Param(f"CA_ROTOR{r}_PY", -p["arm"] * math.sin(theta), "m right"),
            Param(f"CA_ROTOR{r}_CT", ct, "N at full speed: kf w_max^2"),
            Param(f"CA_ROTOR{r}_KM", km, "kt/kf, counter-clockwise"),
            Param(f"CA_ROTOR{r}_TILT", t + 1, f"tilted by servo{i + 1}"),
            Param(f"CA_SV_TL{t}_CT", 1, "used for yaw"),
            Param(f"CA_SV_TL{t}_MINA", -angle_deg, "deg at -1"),
            Param(f"CA_SV_TL{t}_MAXA", angle_deg, "deg at +1"),
            Param(f"CA_SV_TL{t}_TD", round(td) % 360, "tilts towards, deg clockwise from forward"),
        ]
    return params


def trainer_geometry(vehicle: VehicleFile) -> list[Param]:
    """Control-allocation parameters of the hinged trainer (see the module docstring)."""
    p = vehicle.params
    out = _by_name(vehicle.outputs)
    ct = p["kf"] * p["voltage_max"]
    km = p["kt"] / p["kf"]
    # plus layout, FRD: 1 forward, 2 right, 3 back, 4 left; 1 and 3 counter-clockwise
    layout = ((1.0, 0.0, 1.0), (0.0, 1.0, -1.0), (-1.0, 0.0, 1.0), (0.0, -1.0, -1.0))
    params = [Param("CA_AIRFRAME", 0, "multirotor"), Param("CA_ROTOR_COUNT", 4)]
    rev = 0
    for i, (x, y, spin) in enumerate(layout):
        rotor = out[f"rotor{i + 1}"]
        if rotor.px4_group != "motor":
            raise AirframeError(
                f"{vehicle.source}: rotor{i + 1} must be a PX4 motor (px4_group), got "
                f"{rotor.px4_group!r}"
            )
        r = rotor.px4_index - 1
        rev |= 1 << r
        params += [
            Param(f"CA_ROTOR{r}_PX", p["arm"] * x, f"rotor{i + 1}, m forward"),
            Param(f"CA_ROTOR{r}_PY", p["arm"] * y, "m right"),
            Param(f"CA_ROTOR{r}_CT", ct, "N at full voltage: kf V_max"),
            Param(f"CA_ROTOR{r}_KM", spin * km, "kt/kf, + counter-clockwise"),
        ]
    params.append(Param("CA_R_REV", rev, "reversible rotors (voltage in [-1, 1])"))
    return params


def output_params(outputs: tuple[Output, ...], target: str) -> list[Param]:
    """``PWM_MAIN_FUNCn`` and ``PWM_MAIN_REV`` of the output map; with ``target`` hardware
    also the PWM limits of each output."""
    params: list[Param] = []
    rev = 0
    for o in sorted(outputs, key=lambda o: o.channel):
        params.append(
            Param(
                f"PWM_MAIN_FUNC{o.channel}",
                FUNCTION_BASE[o.px4_group] + o.px4_index,
                f"{o.actuator}: PX4 {o.px4_group} {o.px4_index}",
            )
        )
        if o.pwm_min_us > o.pwm_max_us:
            rev |= 1 << (o.channel - 1)
    if rev:
        params.append(
            Param("PWM_MAIN_REV", rev, "outputs wired reversed (pwm_min_us > pwm_max_us)")
        )
    if target == "hardware":
        for o in sorted(outputs, key=lambda o: o.channel):
            lo, hi = sorted((o.pwm_min_us, o.pwm_max_us))
            centre = o.norm_min < 0.0
            rest = (lo + hi) // 2 if centre else lo
            n = o.channel
            params += [
                Param(f"PWM_MAIN_MIN{n}", lo, f"{o.actuator}, us"),
                Param(f"PWM_MAIN_MAX{n}", hi),
                Param(f"PWM_MAIN_DIS{n}", rest, "disarmed: centre" if centre else "disarmed: off"),
                Param(f"PWM_MAIN_FAIL{n}", rest),
            ]
    return params


def check_params(family: str) -> list[Param]:
    """Arming and failsafe checks (see the module docstring)."""
    params = [
        Param("COM_RC_IN_MODE", 4, "no RC on this vehicle"),
        Param("COM_RCL_EXCEPT", 4, "RC loss: offboard keeps going"),
        Param(
            "NAV_RCL_ACT", 0, "no RC, so no RC-loss action (PX4 left OFFBOARD for Return without)"
        ),
        Param("COM_OF_LOSS_T", 1.0, "s without the offboard signal before the failsafe"),
        Param(
            "COM_OBL_RC_ACT",
            4,
            "offboard lost: Land (the default, Position mode, needs RC: PX4 then stayed in "
            "OFFBOARD in the air without a signal)",
        ),
    ]
    # Direct actuators bypass PX4's controllers, whose thrust setpoint its land detector
    # reads: it never sees a take-off (measured: the tri-rotor disarmed in the air by the
    # pre-take-off auto-disarm, 10 s of PX4 time after arming, while flying the helix).
    params += [
        Param("COM_DISARM_PRFLT", -1.0, "no auto-disarm before a take-off PX4 cannot see"),
        Param("COM_DISARM_LAND", -1.0, "no auto-disarm after a landing PX4 cannot see"),
    ]
    if family == "quadrotor":
        params += [
            Param("FD_FAIL_R", 0, "hinged: no attitude failure detection"),
            Param("FD_FAIL_P", 0),
        ]
    return params


def airframe_params(vehicle: VehicleFile, target: str = "sitl") -> list[Param]:
    """Every parameter the airframe sets, in its order.

    Raises:
        AirframeError: an unknown target, or a vehicle PX4's parameters cannot describe.
    """
    if target not in TARGETS:
        raise AirframeError(f"unknown target {target!r} (one of {', '.join(TARGETS)})")
    geometry = trirotor_geometry if vehicle.family == "trirotor" else trainer_geometry
    return [
        Param("MAV_TYPE", MAV_TYPE[vehicle.family]),
        *geometry(vehicle),
        *output_params(vehicle.outputs, target),
        *check_params(vehicle.family),
    ]


def render_airframe(vehicle: VehicleFile, target: str = "sitl") -> str:
    """The airframe script of ``vehicle`` (see the module docstring).

    Raises:
        AirframeError: as :func:`airframe_params`.
    """
    params = airframe_params(vehicle, target)
    kind = "Tri-rotor with tilt servos" if vehicle.family == "trirotor" else "Hinged quadrotor"
    lines = [
        "#!/bin/sh",
        "#",
        f"# @name ffb {vehicle.name} ({target})",
        "#",
        f"# @type {kind}",
        "#",
        f"# Written by `ffb export px4-airframe` from {vehicle.source}",
        f"# (vehicle file sha256 {vehicle.sha256[:16]}); SYS_AUTOSTART {AUTOSTART[vehicle.family]}.",
        "#",
        "",
        ". ${R}etc/init.d/rc.mc_defaults",
        "",
        *(line for prm in params for line in prm.lines()),
        "",
    ]
    return "\n".join(lines)


# ---- ffb export px4-airframe ---------------------------------------------------------------


def _run(args: argparse.Namespace) -> int:
    try:
        vehicle = resolve(args.vehicle, args.vehicle_file)
        text = render_airframe(vehicle, args.target)
    except ValueError as exc:  # VehicleFileError, OutputMapError, AirframeError
        print(f"ffb export: error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"PX4 airframe {airframe_name(vehicle)} written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def register(what: argparse._SubParsersAction) -> None:
    """Add ``px4-airframe`` to ``ffb export``'s subcommands."""
    p = what.add_parser(
        "px4-airframe",
        help="the PX4 airframe (geometry, output functions, checks) of a vehicle file",
        description="Write a PX4 airframe script for the vehicle: control-allocation geometry, "
        "PWM_MAIN_FUNCn from the vehicle file's output map, the checks a direct-actuator "
        "vehicle needs. Install it as ROMFS/px4fmu_common/init.d-posix/airframes/"
        "<SYS_AUTOSTART>_<name> (SITL) and start PX4 with PX4_SYS_AUTOSTART=<SYS_AUTOSTART>. "
        "docs/autopilot.md.",
    )
    p.add_argument(
        "--vehicle",
        choices=tuple(AUTOSTART),
        default=None,
        help="bundled vehicle (default trirotor; with --vehicle-file: the file's family)",
    )
    p.add_argument("--vehicle-file", metavar="FILE.toml", default=None, help="a vehicle file")
    p.add_argument(
        "--target",
        choices=TARGETS,
        default="sitl",
        help="sitl (default): PX4 SITL with simulated outputs; hardware: adds each output's "
        "PWM limits (PWM_MAIN_MIN/MAX/DIS/FAILn)",
    )
    p.add_argument("--out", metavar="FILE", help="write here (default: stdout)")
    p.set_defaults(func=_run)


__all__ = [
    "AUTOSTART",
    "AirframeError",
    "Param",
    "airframe_name",
    "airframe_params",
    "register",
    "render_airframe",
]
