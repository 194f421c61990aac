"""The emulated autopilots' MAVLink surface, without sockets (messages from the generated dialect)."""

from __future__ import annotations

import math

import pytest

from mavlink_defs import load_dialect
from sitl_plant.autopilots import AUTOPILOT_NAMES, make_autopilot
from sitl_plant.autopilots.px4 import OFFBOARD_LOSS_S

D = load_dialect()


def _cmd(command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    msg = D.MAVLink_command_long_message(1, 1, command, 0, *p)
    msg._header = D.MAVLink_header(
        msg.id, srcSystem=1, srcComponent=191
    )  # as if from the companion
    return msg


def _due(ap, seconds, period_us=4000):
    counts = {"ATTITUDE": 0, "LOCAL_POSITION_NED": 0}
    for k in range(int(seconds * 1e6 / period_us)):
        for name in ap.due_streams(k * period_us, lockstep=False):
            counts[name] += 1
    return counts


@pytest.mark.parametrize(
    "name, default_hz",
    [("px4-1.13", (100, 30)), ("px4-1.15", (100, 30)), ("ardupilot-4.6", (0, 0))],
)
def test_default_rates_until_asked_then_the_interval_with_an_ack(name, default_hz):
    ap = make_autopilot(name, D)
    counts = _due(ap, 2.0)
    assert counts == {"ATTITUDE": 2 * default_hz[0], "LOCAL_POSITION_NED": 2 * default_hz[1]}
    ack, *rest = ap.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 4000.0), 0.0)
    assert ack.get_type() == "COMMAND_ACK" and ack.result == D.MAV_RESULT_ACCEPTED and rest == []
    assert ack.command == 511 and ack.target_system == 1 and ack.target_component == 191
    ap2 = make_autopilot(name, D)
    ap2.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 4000.0), 0.0)
    assert _due(ap2, 2.0)["ATTITUDE"] == 500
    (ack,) = ap2.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 24, 4000.0), 0.0)  # GPS_RAW_INT
    # a message the emulation cannot stream: PX4 answers FAILED, ArduPilot's emulation UNSUPPORTED
    want = D.MAV_RESULT_FAILED if name.startswith("px4") else D.MAV_RESULT_UNSUPPORTED
    assert ack.result == want


@pytest.mark.parametrize("name", AUTOPILOT_NAMES)
def test_heartbeat_version_and_arming(name):
    ap = make_autopilot(name, D)
    hb = ap.heartbeat(D.MAV_TYPE_QUADROTOR, emergency=False)
    family = D.MAV_AUTOPILOT_PX4 if name.startswith("px4") else D.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.autopilot == family and not hb.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED
    ack, version = ap.handle(_cmd(D.MAV_CMD_REQUEST_MESSAGE, 148), 0.0)
    assert ack.result == D.MAV_RESULT_ACCEPTED
    want = tuple(int(v) for v in name.split("-")[1].split("."))
    got = (version.flight_sw_version >> 24, (version.flight_sw_version >> 16) & 0xFF)
    assert got == want
    (ack,) = ap.handle(_cmd(D.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    assert ack.result == D.MAV_RESULT_ACCEPTED and ap.armed
    assert ap.heartbeat(2, False).base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED


def test_px4_1_13_applies_actuator_controls_only_armed_in_offboard_and_drops_out_after_the_loss_timeout():
    ap = make_autopilot("px4-1.13", D)
    ap.arm(True, 0.0)
    (ack,) = ap.handle(_cmd(D.MAV_CMD_DO_SET_MODE, 1, 6), 0.0)
    assert ack.result == D.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoint stream yet
    assert not ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 0.1)  # armed, POSCTL: ignored
    (ack,) = ap.handle(_cmd(D.MAV_CMD_DO_SET_MODE, 1, 6), 0.2)
    assert ack.result == D.MAV_RESULT_ACCEPTED and ap.offboard
    assert ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 0.3)
    assert not ap.note_command("HIL_ACTUATOR_CONTROLS", 0.3)
    assert ap.tick(0.3 + OFFBOARD_LOSS_S - 0.01) == [] and ap.offboard
    texts = ap.tick(0.3 + OFFBOARD_LOSS_S + 0.01)
    assert not ap.offboard and texts == ["Failsafe: no offboard signal, Hold"]
    assert not ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 1.5)


def test_px4_1_15_ignores_actuator_controls_and_never_enters_offboard_on_them():
    ap = make_autopilot("px4-1.15", D, pilot_arm_s=0.0)
    ap.tick(0.0)
    assert ap.armed
    for k in range(100):
        assert not ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 0.01 * k)
        ap.tick(0.01 * k)
    assert not ap.offboard and ap.commands_ignored == 100


def test_ardupilot_applies_only_the_script_route_while_armed():
    ap = make_autopilot("ardupilot-4.6", D)
    assert not ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 0.0)  # disarmed
    ap.arm(True, 0.0)
    assert ap.note_command("SET_ACTUATOR_CONTROL_TARGET", 0.1)
    assert not ap.note_command("HIL_ACTUATOR_CONTROLS", 0.1)
    (ack,) = ap.handle(_cmd(D.MAV_CMD_DO_SET_ACTUATOR, 0.5, math.nan), 0.1)
    assert ack.result == D.MAV_RESULT_UNSUPPORTED


def test_ardupilot_heartbeat_base_mode_is_arducopter_s_in_stabilize():
    ap = make_autopilot("ardupilot-4.6", D)
    hb = ap.heartbeat(D.MAV_TYPE_QUADROTOR, False)
    assert (hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (3, 81, 0, 3)
    ap.arm(True, 0.0)
    hb = ap.heartbeat(D.MAV_TYPE_QUADROTOR, False)
    assert (hb.base_mode, hb.system_status) == (209, D.MAV_STATE_ACTIVE)
    (ack, version) = ap.handle(
        _cmd(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0.0
    )
    assert version.flight_sw_version == 0x040603FF  # 4.6.3 official, as the real SITL build


def test_unknown_autopilot_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown autopilot 'px4-2.0'"):
        make_autopilot("px4-2.0", D)


def _from(msg, system, component):
    msg._header = D.MAVLink_header(msg.id, srcSystem=system, srcComponent=component)
    return msg


def test_each_peer_has_its_own_streams_and_a_forgotten_peer_starts_again_at_the_defaults():
    ap = make_autopilot("px4-1.15", D)
    gcs = ("127.0.0.1", 40000)
    ack, *_ = ap.handle(
        _from(D.MAVLink_command_long_message(1, 1, 511, 0, 30, 20000.0, 0, 0, 0, 0, 0), 245, 190),
        0.0,
        gcs,
    )
    assert ack.result == D.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (
        245,
        190,
    )
    counts = {"companion": 0, "gcs": 0}
    for k in range(500):  # 2 s at 250 Hz
        counts["companion"] += "ATTITUDE" in ap.due_streams(k * 4000, False)
        counts["gcs"] += "ATTITUDE" in ap.due_streams(k * 4000, False, gcs)
    assert counts == {"companion": 200, "gcs": 100}  # 100 Hz default, 50 Hz asked
    ap.forget(gcs)
    assert (
        sum("ATTITUDE" in ap.due_streams(2_000_000 + k * 4000, False, gcs) for k in range(250))
        == 100
    )


def test_px4_request_message_sends_a_stream_message_once_and_denies_what_it_has_not():
    ap = make_autopilot("px4-1.15", D)
    ap.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1), 0.0)  # LOCAL_POSITION_NED off
    assert ap.handle(_cmd(D.MAV_CMD_REQUEST_MESSAGE, 32), 0.0)[0].result == D.MAV_RESULT_ACCEPTED
    got = [("LOCAL_POSITION_NED" in ap.due_streams(k * 4000, False)) for k in range(10)]
    assert got == [True] + [False] * 9
    for msg_id in (242, 231, 47000):  # HOME_POSITION (not emulated), WIND_COV, an ffb message
        assert ap.handle(_cmd(D.MAV_CMD_REQUEST_MESSAGE, msg_id), 0.0)[0].result == (
            D.MAV_RESULT_DENIED
        )


def test_px4_heartbeat_flags_follow_the_mode_and_an_unknown_mode_is_acknowledged_unchanged():
    ap = make_autopilot("px4-1.15", D)
    hb = ap.heartbeat(D.MAV_TYPE_QUADROTOR, False)
    # Hold (AUTO LOITER) at start: custom | auto | guided | stabilize, as the real PX4 1.18
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (29, 0x03040000, 3)
    (ack,) = ap.handle(_cmd(D.MAV_CMD_DO_SET_MODE, 1, 3), 0.0)  # POSCTL
    assert ack.result == D.MAV_RESULT_ACCEPTED
    assert ap.heartbeat(2, False).base_mode == 81  # custom | manual input | stabilize
    (ack,) = ap.handle(_cmd(D.MAV_CMD_DO_SET_MODE, 1, 99), 0.0)
    assert ack.result == D.MAV_RESULT_ACCEPTED and ap.heartbeat(2, False).custom_mode == 0x30000
    assert ap.tick(0.0) == ["Unsupported main mode"] and ap.tick(0.1) == []
    ap.arm(True, 0.0)
    hb = ap.heartbeat(2, False)
    assert (hb.base_mode, hb.system_status) == (81 | 128, D.MAV_STATE_ACTIVE)
    assert make_autopilot("px4-1.13", D).heartbeat(2, False).custom_mode == 0x30000  # POSCTL


@pytest.mark.parametrize("interval, rate", [(-1, 0), (-5, 0), (0, 100)])
def test_px4_negative_intervals_stop_a_stream_and_zero_restores_the_default(interval, rate):
    ap = make_autopilot("px4-1.15", D)
    ap.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 4000.0), 0.0)
    (ack,) = ap.handle(_cmd(D.MAV_CMD_SET_MESSAGE_INTERVAL, 30, interval), 0.0)
    assert ack.result == D.MAV_RESULT_ACCEPTED
    assert _due(ap, 1.0)["ATTITUDE"] == rate
