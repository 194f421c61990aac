"""Who the vehicle is: firmware family and version, and which output routes it honours.

Pure functions over HEARTBEAT and AUTOPILOT_VERSION fields. The route table is
what the firmware releases document (December 2026):

* PX4 handles ``SET_ACTUATOR_CONTROL_TARGET`` in offboard mode up to v1.13 and
  ignores it from v1.14, where the ``actuator_controls`` interface was removed
  (PX4 pull request 20837). ``MAV_CMD_DO_SET_ACTUATOR`` was not accepted as an
  external command in v1.14; from v1.15 it drives only outputs configured as
  "Peripheral via Actuator Set 1..6", never the flight motors.
* ArduPilot implements neither message. It honours the companion's
  ``SET_ACTUATOR_CONTROL_TARGET`` only through the bundled Lua script
  (``ffb export ardupilot-lua``; output ``ardupilot_lua``).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil

_M = mavutil.mavlink

#: PX4 custom_mode main modes (``px4_custom_mode.h``): bits 16-23 of HEARTBEAT.custom_mode.
PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_AUTO = 4

#: PX4 AUTO sub modes (``px4_custom_mode.h``): bits 24-31 of HEARTBEAT.custom_mode, named as
#: QGroundControl shows them (sub mode 3, LOITER, is PX4's Hold).
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "HOLD",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
    10: "VTOL_TAKEOFF",
}

#: ArduCopter's flight modes (``ArduCopter/mode.h``): HEARTBEAT.custom_mode of a multirotor.
ARDUCOPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}

#: MAV_TYPE values ArduCopter reports (its frame classes).
_ARDUCOPTER_TYPES = frozenset(
    (
        _M.MAV_TYPE_QUADROTOR,
        _M.MAV_TYPE_HEXAROTOR,
        _M.MAV_TYPE_OCTOROTOR,
        _M.MAV_TYPE_TRICOPTER,
        _M.MAV_TYPE_COAXIAL,
        _M.MAV_TYPE_HELICOPTER,
        _M.MAV_TYPE_DODECAROTOR,
        _M.MAV_TYPE_DECAROTOR,
    )
)


def px4_main_mode(custom_mode: int) -> int:
    """PX4's main mode number from HEARTBEAT.custom_mode."""
    return (int(custom_mode) >> 16) & 0xFF


def px4_sub_mode(custom_mode: int) -> int:
    """PX4's sub mode number (of AUTO) from HEARTBEAT.custom_mode."""
    return (int(custom_mode) >> 24) & 0xFF


def mode_label(family: str, mav_type: int | None, custom_mode: int) -> str:
    """The vehicle's flight mode as its ground station names it, from HEARTBEAT.custom_mode.

    PX4: the main mode, and for AUTO its sub mode (``AUTO.HOLD``, ``AUTO.LAND``);
    ArduCopter (an ArduPilot multirotor): its mode name. Anything not in the tables is
    given by number (``main mode 9``, ``custom mode 42``).
    """
    if family == "px4":
        main = px4_main_mode(custom_mode)
        name = PX4_MAIN_MODES.get(main, f"main mode {main}")
        if main == PX4_MAIN_MODE_AUTO:
            sub = px4_sub_mode(custom_mode)
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'sub mode {sub}')}"
        return name
    if family == "ardupilot" and mav_type in _ARDUCOPTER_TYPES:
        return ARDUCOPTER_MODES.get(int(custom_mode), f"custom mode {custom_mode}")
    return f"custom mode {custom_mode}"


def decode_sw_version(flight_sw_version: int) -> tuple[int, int, int, int]:
    """``(major, minor, patch, release_type)`` of AUTOPILOT_VERSION.flight_sw_version.

    Both PX4 and ArduPilot pack it as ``major << 24 | minor << 16 | patch << 8 | type``
    (type 255 = official release, 0 = development).
    """
    v = int(flight_sw_version)
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


def encode_sw_version(major: int, minor: int, patch: int, release_type: int = 255) -> int:
    """Inverse of :func:`decode_sw_version`."""
    return (major << 24) | (minor << 16) | (patch << 8) | release_type


@dataclass
class AutopilotIdentity:
    """What the vehicle said about itself.

    Attributes:
        autopilot: HEARTBEAT.autopilot (``MAV_AUTOPILOT``), ``None`` before the first HEARTBEAT.
        mav_type: HEARTBEAT.type (``MAV_TYPE``).
        version: (major, minor, patch) from AUTOPILOT_VERSION, ``None`` until it arrives.
    """

    autopilot: int | None = None
    mav_type: int | None = None
    version: tuple[int, int, int] | None = None

    @property
    def family(self) -> str:
        """``px4``, ``ardupilot``, ``generic`` (e.g. the bundled plant) or ``unknown``."""
        if self.autopilot == _M.MAV_AUTOPILOT_PX4:
            return "px4"
        if self.autopilot == _M.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return "ardupilot"
        if self.autopilot == _M.MAV_AUTOPILOT_GENERIC:
            return "generic"
        return "unknown"

    def describe(self) -> str:
        """``PX4 1.15.0 (MAV_TYPE_QUADROTOR)``-style summary."""
        name = {"px4": "PX4", "ardupilot": "ArduPilot", "generic": "generic MAVLink"}.get(
            self.family, "unknown autopilot"
        )
        ver = ".".join(map(str, self.version)) if self.version else "version unknown"
        kind = _M.enums["MAV_TYPE"][self.mav_type].name if self.mav_type is not None else "?"
        return f"{name} {ver} ({kind})"


@dataclass(frozen=True)
class RouteVerdict:
    """Whether a firmware honours an output route.

    Attributes:
        honoured: True (documented to work), False (known to be ignored), ``None`` (not known).
        reason: one sentence for the operator.
    """

    honoured: bool | None
    reason: str


def route_verdict(identity: AutopilotIdentity, output: str) -> RouteVerdict:
    """Does the identified firmware honour ``output`` (a :data:`LinkConfig.output` name)?"""
    fam, ver = identity.family, identity.version
    if fam == "px4":
        if ver is None:
            return RouteVerdict(None, "PX4 of unknown version: AUTOPILOT_VERSION did not arrive")
        if output == "set_actuator_control_target" and ver[:2] >= (1, 14):
            return RouteVerdict(
                False,
                f"PX4 {ver[0]}.{ver[1]} ignores SET_ACTUATOR_CONTROL_TARGET: the actuator_controls "
                "interface was removed in v1.14 (PX4 pull request 20837)",
            )
        if output == "do_set_actuator" and ver[:2] >= (1, 14):
            return RouteVerdict(
                False,
                f"PX4 {ver[0]}.{ver[1]} applies MAV_CMD_DO_SET_ACTUATOR to peripheral outputs only "
                "(not accepted at all in v1.14), never to the flight motors",
            )
        if output == "ardupilot_lua":
            return RouteVerdict(False, "the ardupilot_lua route needs ArduPilot's scripting")
        return RouteVerdict(True, f"PX4 {ver[0]}.{ver[1]} honours {output} (offboard mode)")
    if fam == "ardupilot":
        if output == "ardupilot_lua":
            return RouteVerdict(
                True, "ArduPilot honours the setpoints through the ffb Lua script (if installed)"
            )
        return RouteVerdict(
            False,
            f"ArduPilot does not implement {output}; use --output ardupilot_lua with the "
            "script from `ffb export ardupilot-lua`",
        )
    if fam == "generic":
        return RouteVerdict(None, "generic autopilot: the route cannot be checked")
    return RouteVerdict(None, "autopilot not identified")
