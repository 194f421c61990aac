"""One fixed set of MAVLink exchanges a companion has with an autopilot, recorded for comparison.

:func:`probe` runs them over a :class:`tests.utils.arducopter.GroundLink` (as system 1
component 191, the companion's ids) against whatever sends to its port: the real
ArduCopter SITL or the plant's ``--autopilot ardupilot-4.6`` emulation. The result is a
plain dict, so two of them can be compared field by field.
"""

from __future__ import annotations

import time
from typing import Any

from tests.utils.arducopter import GroundLink, M

STREAMS = {
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
}


def _vehicle(gcs: GroundLink, mtype: str, since: float = 0.0) -> list[Any]:
    return [
        m
        for t, m in gcs.seen.get(mtype, [])
        if t >= since and m.get_srcSystem() == 1 and m.get_srcComponent() == 1
    ]


def _ack(gcs: GroundLink, command: int, since: float) -> dict[str, int] | None:
    acks = [m for m in _vehicle(gcs, "COMMAND_ACK", since) if m.command == command]
    if not acks:
        return None
    a = acks[0]
    return {
        "result": int(a.result),
        "target_system": int(a.target_system),
        "target_component": int(a.target_component),
    }


def probe(gcs: GroundLink, window_s: float = 2.0, rate_hz: float = 50.0) -> dict[str, Any]:
    """Heard HEARTBEAT, STATUSTEXT at start, stream rates before and after SET_MESSAGE_INTERVAL,
    the ACKs of SET_MESSAGE_INTERVAL, REQUEST_MESSAGE (AUTOPILOT_VERSION, ATTITUDE) and of
    arming and disarming (``MAV_CMD_COMPONENT_ARM_DISARM``, answered at once)."""
    out: dict[str, Any] = {}
    if not gcs.pump(30.0, lambda: bool(_vehicle(gcs, "HEARTBEAT"))):
        return {"heard": False}
    t0 = time.monotonic()
    gcs.pump(window_s)
    hb = _vehicle(gcs, "HEARTBEAT")[-1]
    out["heartbeat"] = {
        "type": int(hb.type),
        "autopilot": int(hb.autopilot),
        "base_mode": int(hb.base_mode),
        "custom_mode": int(hb.custom_mode),
        "system_status": int(hb.system_status),
        "mavlink_version": int(hb.mavlink_version),
    }
    out["heartbeat_hz"] = len(_vehicle(gcs, "HEARTBEAT", t0)) / window_s
    out["texts_at_start"] = [m.text for m in _vehicle(gcs, "STATUSTEXT")]
    out["rates_before_hz"] = {n: len(_vehicle(gcs, n, t0)) / window_s for n in STREAMS}
    out["set_interval_ack"] = {}
    for name, msg_id in STREAMS.items():
        t = time.monotonic()
        gcs.conn.mav.command_long_send(
            1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / rate_hz, 0, 0, 0, 0, 0
        )
        gcs.pump(1.0, lambda: _ack(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, t) is not None)
        out["set_interval_ack"][name] = _ack(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, t)
    gcs.pump(1.0)
    t1 = time.monotonic()
    gcs.pump(window_s)
    out["rates_after_hz"] = {n: len(_vehicle(gcs, n, t1)) / window_s for n in STREAMS}
    out["request_message"] = {}
    for name, msg_id in (
        ("AUTOPILOT_VERSION", M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        ("HOME_POSITION", M.MAVLINK_MSG_ID_HOME_POSITION),
    ):
        t = time.monotonic()
        gcs.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        gcs.pump(1.0)
        out["request_message"][name] = {
            "ack": _ack(gcs, M.MAV_CMD_REQUEST_MESSAGE, t),
            "answered": len(_vehicle(gcs, name, t)),
        }
    versions = _vehicle(gcs, "AUTOPILOT_VERSION")
    out["flight_sw_version"] = int(versions[-1].flight_sw_version) if versions else None
    for label, arm in (("arm", 1.0), ("disarm", 0.0)):
        t = time.monotonic()
        gcs.conn.mav.command_long_send(
            1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, 0, 0, 0, 0, 0, 0
        )
        gcs.pump(1.0, lambda: _ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, t) is not None)
        gcs.pump(0.3)
        out[f"{label}_ack"] = _ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, t)
        out[f"{label}_texts"] = [m.text for m in _vehicle(gcs, "STATUSTEXT", t)]
    return out
