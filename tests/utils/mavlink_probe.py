"""One fixed set of MAVLink exchanges a companion has with an autopilot, recorded for comparison.

:func:`probe` runs them over a :class:`tests.utils.arducopter.GroundLink` (as system 1
component 191, the companion's ids) against whatever sends to its port: the real
ArduCopter SITL or PX4 SITL, or the plant's ``--autopilot`` emulation of them;
:func:`early_arm` (first, right after boot) and :func:`px4_exchanges` (after
:func:`probe`) add the exchanges compared with PX4. Each result is a plain dict, so two
of them can be compared field by field.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from companion.runtime.plant_process import sitl_command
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
    # a ground station compares the booted vehicle: a real autopilot still starting up
    # (a loaded machine slows it) says MAV_STATE_BOOT with its start-up flags first
    gcs.pump(
        30.0,
        lambda: int(_vehicle(gcs, "HEARTBEAT")[-1].system_status) != M.MAV_STATE_BOOT,
    )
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


def _last_heartbeat(gcs: GroundLink) -> dict[str, int] | None:
    hbs = _vehicle(gcs, "HEARTBEAT")
    if not hbs:
        return None
    hb = hbs[-1]
    return {
        "base_mode": int(hb.base_mode),
        "custom_mode": int(hb.custom_mode),
        "system_status": int(hb.system_status),
    }


def _command(gcs: GroundLink, command: int, *params: float, settle_s: float = 0.0) -> int | None:
    """COMMAND_LONG to 1/1; the first ACK's result (None when none came within 3 s)."""
    p = list(params) + [0.0] * (7 - len(params))
    t = time.monotonic()
    gcs.conn.mav.command_long_send(1, 1, command, 0, *p)
    gcs.pump(3.0, lambda: _ack(gcs, command, t) is not None)
    ack = _ack(gcs, command, t)
    if settle_s:
        gcs.pump(settle_s)
    return None if ack is None else ack["result"]


def early_arm(gcs: GroundLink) -> dict[str, Any]:
    """Arm as soon as the first HEARTBEAT is heard (then disarm): the ACK, the STATUSTEXTs
    of the next 3 s, HEARTBEAT.system_status then, and the time (s) until it says STANDBY
    (waited for up to 30 s: a loaded machine slows a real autopilot's checks)."""
    if not gcs.pump(30.0, lambda: bool(_vehicle(gcs, "HEARTBEAT"))):
        return {"heard": False}
    status_first = int(_vehicle(gcs, "HEARTBEAT")[-1].system_status)
    t = time.monotonic()
    result = _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    gcs.pump(3.0)
    texts = [m.text for m in _vehicle(gcs, "STATUSTEXT", t)]
    standby = gcs.pump(
        27.0, lambda: int(_vehicle(gcs, "HEARTBEAT")[-1].system_status) == M.MAV_STATE_STANDBY
    )
    return {
        "result": result,
        "texts": texts,
        "system_status_first": status_first,
        "standby_after_s": time.monotonic() - t if standby else None,
    }


def px4_exchanges(gcs: GroundLink) -> dict[str, Any]:
    """The rest of the exchanges compared with PX4, after :func:`probe` (disarmed, ATTITUDE
    at the probe's rate): REQUEST_MESSAGE of stream and absent messages, SET_MESSAGE_INTERVAL
    edge cases (an unknown message, -5, -1, 0 = back to the default, its rate measured),
    DO_SET_MODE (POSCTL, Hold, an unknown main mode) with the HEARTBEAT after each, arming
    with the armed HEARTBEAT, disarming, DO_SET_ACTUATOR, NAV_TAKEOFF, an unknown command."""
    out: dict[str, Any] = {"request": {}, "interval": {}, "mode": {}}
    for name, msg_id in (
        ("ATTITUDE", M.MAVLINK_MSG_ID_ATTITUDE),
        ("LOCAL_POSITION_NED", M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
        ("WIND_COV", M.MAVLINK_MSG_ID_WIND_COV),
        ("FFB_47000", 47000),
    ):
        out["request"][name] = _command(gcs, M.MAV_CMD_REQUEST_MESSAGE, msg_id)
        if name in ("ATTITUDE", "LOCAL_POSITION_NED"):
            # PX4 answers DENIED while it has no new sample of the message: ask again, up to
            # 5 more times 50 ms apart, until an answer is not DENIED
            answers = [out["request"][name]]
            while answers[-1] == M.MAV_RESULT_DENIED and len(answers) < 6:
                gcs.pump(0.05)
                answers.append(_command(gcs, M.MAV_CMD_REQUEST_MESSAGE, msg_id))
            out["request"][f"{name}_answers"] = answers
    out["interval"]["unknown_message"] = _command(gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 2e4)
    for label, interval in (("-5", -5.0), ("-1", -1.0), ("0", 0.0)):
        out["interval"][label] = _command(
            gcs, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, interval, settle_s=0.5
        )
        t = time.monotonic()
        gcs.pump(1.0)
        out["interval"][f"{label}_attitude_hz"] = len(_vehicle(gcs, "ATTITUDE", t)) / 1.0
    for label, main, sub in (("posctl", 3, 0), ("hold", 4, 3), ("unknown_99", 99, 0)):
        t = time.monotonic()
        result = _command(gcs, M.MAV_CMD_DO_SET_MODE, 1, main, sub)
        acked = time.monotonic()
        gcs.pump(1.2, lambda: bool(_vehicle(gcs, "HEARTBEAT", acked)))
        gcs.pump(0.2)  # a STATUSTEXT the change brings
        out["mode"][label] = {
            "result": result,
            "heartbeat": _last_heartbeat(gcs),
            "texts": [m.text for m in _vehicle(gcs, "STATUSTEXT", t)],
        }
    out["arm"] = _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    acked = time.monotonic()
    gcs.pump(1.2, lambda: bool(_vehicle(gcs, "HEARTBEAT", acked)))
    out["armed_heartbeat"] = _last_heartbeat(gcs)
    out["arm_again"] = _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    out["disarm"] = _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    out["disarm_again"] = _command(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    out["do_set_actuator"] = _command(gcs, M.MAV_CMD_DO_SET_ACTUATOR, 0.5)
    out["nav_takeoff"] = _command(gcs, M.MAV_CMD_NAV_TAKEOFF)
    out["unknown_command"] = _command(gcs, 31999)
    return out


@contextmanager
def emulation(port: int, autopilot: str, vehicle: str = "quadrotor") -> Iterator[None]:
    """``ffb-sitl --autopilot AUTOPILOT --mavlink udpout:127.0.0.1:PORT`` in its own process
    group, stopped by that group (SIGTERM, SIGKILL after 10 s), also on failure."""
    cmd = sitl_command() + [
        "--vehicle", vehicle, "--autopilot", autopilot,
        "--mavlink", f"udpout:127.0.0.1:{port}",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        yield
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
