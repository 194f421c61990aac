"""Flight mode names from HEARTBEAT.custom_mode, as PX4's and ArduCopter's ground stations name them."""

from __future__ import annotations

from pymavlink import mavutil

from companion.runtime.identity import mode_label

_M = mavutil.mavlink


def _px4(main: int, sub: int = 0) -> int:
    # px4_custom_mode.h: main mode in bits 16-23, sub mode in bits 24-31.
    return (sub << 24) | (main << 16)


def test_px4_hold_is_auto_hold_not_auto() -> None:
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(4, 3)) == "AUTO.HOLD"
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(4, 6)) == "AUTO.LAND"
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(4, 5)) == "AUTO.RTL"


def test_px4_main_modes_and_unknown_numbers() -> None:
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(6)) == "OFFBOARD"
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(3)) == "POSCTL"
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(12)) == "main mode 12"
    assert mode_label("px4", _M.MAV_TYPE_QUADROTOR, _px4(4, 77)) == "AUTO.sub mode 77"


def test_arducopter_modes_by_number() -> None:
    assert mode_label("ardupilot", _M.MAV_TYPE_QUADROTOR, 0) == "STABILIZE"
    assert mode_label("ardupilot", _M.MAV_TYPE_TRICOPTER, 4) == "GUIDED"
    assert mode_label("ardupilot", _M.MAV_TYPE_QUADROTOR, 20) == "GUIDED_NOGPS"
    assert mode_label("ardupilot", _M.MAV_TYPE_QUADROTOR, 99) == "custom mode 99"


def test_other_vehicles_and_firmware_by_number() -> None:
    # ArduPlane's numbers mean other modes: not named with ArduCopter's table.
    assert mode_label("ardupilot", _M.MAV_TYPE_FIXED_WING, 5) == "custom mode 5"
    assert mode_label("generic", _M.MAV_TYPE_QUADROTOR, 0) == "custom mode 0"
