"""Emulated autopilots: the MAVLink surface of PX4 1.13, PX4 1.15 and ArduPilot 4.6 around the plant.

``ffb-sitl --autopilot NAME`` keeps the physics and the receive path and
behaves on the wire as that firmware does for a companion computer: HEARTBEAT
and AUTOPILOT_VERSION, default stream rates until asked, ``SET_MESSAGE_INTERVAL``
acknowledged, arming by ``MAV_CMD_COMPONENT_ARM_DISARM`` from any system (a ground
station beside the companion), and only the actuator route the firmware honours, from
the companion only (docs/autopilot.md).
"""

from __future__ import annotations

from types import ModuleType

from sitl_plant.autopilots.ardupilot import ArduPilotEmulation
from sitl_plant.autopilots.base import AutopilotEmulation, Firmware
from sitl_plant.autopilots.px4 import ONBOARD_RATES_HZ, Px4Emulation, Px4Emulation115

#: MAV_AUTOPILOT values (common.xml), kept here so the table needs no dialect.
_PX4, _ARDUPILOT = 12, 3

FIRMWARES: dict[str, tuple[type[AutopilotEmulation], Firmware]] = {
    "px4-1.13": (
        Px4Emulation,
        Firmware("px4-1.13", _PX4, (1, 13, 3), ONBOARD_RATES_HZ),
    ),
    "px4-1.15": (
        Px4Emulation115,
        Firmware("px4-1.15", _PX4, (1, 15, 4), ONBOARD_RATES_HZ),
    ),
    "ardupilot-4.6": (
        ArduPilotEmulation,
        Firmware(
            "ardupilot-4.6", _ARDUPILOT, (4, 6, 3), {"ATTITUDE": 0.0, "LOCAL_POSITION_NED": 0.0}
        ),
    ),
}
AUTOPILOT_NAMES = tuple(FIRMWARES)


def make_autopilot(
    name: str, dialect: ModuleType, pilot_arm_s: float | None = None
) -> AutopilotEmulation:
    """The emulation called ``name`` (one of :data:`AUTOPILOT_NAMES`); ValueError otherwise."""
    try:
        cls, fw = FIRMWARES[name]
    except KeyError:
        raise ValueError(
            f"unknown autopilot {name!r} (one of {', '.join(AUTOPILOT_NAMES)})"
        ) from None
    return cls(dialect, fw, pilot_arm_s)


__all__ = ["AUTOPILOT_NAMES", "AutopilotEmulation", "Firmware", "make_autopilot"]
