"""The autopilot session without sockets: commands and acks, retries, identification, arming, reboots, stalls.

Messages are built with the generated dialect; the clock is the test's.
"""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from companion.runtime.autopilot_session import AutopilotSession
from companion.runtime.commands_ack import CommandTracker
from companion.runtime.identity import (
    AutopilotIdentity,
    decode_sw_version,
    encode_sw_version,
    route_verdict,
)
from mavlink_defs import load_dialect

D = load_dialect()
M = mavutil.mavlink


class Sent(list):
    def __call__(self, command, params, confirmation):
        self.append((command, params, confirmation))


def test_accepted_command_is_sent_once():
    sent = Sent()
    tr = CommandTracker(sent)
    tr.submit(M.MAV_CMD_SET_MESSAGE_INTERVAL, (30, 4000.0), "interval", 0.0)
    assert tr.on_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED, 0.1) == []
    assert tr.tick(5.0) == [] and len(sent) == 1 and tr.accepted == ["interval"]
    assert sent[0] == (511, (30.0, 4000.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0)


def test_refused_command_is_retried_with_doubling_backoff_then_given_up_and_reported():
    sent = Sent()
    tr = CommandTracker(sent, ack_timeout_s=0.5, max_attempts=3, backoff_s=0.25)
    tr.submit(M.MAV_CMD_SET_MESSAGE_INTERVAL, (30, 4000.0), "interval", 0.0)
    ev = tr.on_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED, 0.1)
    assert ev[0].kind == "command_refused" and "MAV_RESULT_DENIED" in ev[0].detail
    assert tr.tick(0.3) == [] and len(sent) == 1  # resend at 0.1 + 0.25
    tr.tick(0.36)
    assert len(sent) == 2 and sent[1][2] == 1  # confirmation counts the resend
    ev = tr.tick(0.36 + 0.5)  # unanswered: timeout, next wait 0.5 s
    assert ev[0].kind == "command_refused" and "no COMMAND_ACK" in ev[0].detail
    tr.tick(0.86 + 0.49)
    assert len(sent) == 2
    tr.tick(0.86 + 0.51)
    assert len(sent) == 3 and sent[2][2] == 2
    ev = tr.on_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_UNSUPPORTED, 1.5)
    assert ev[0].kind == "command_failed" and "after 3 attempts" in ev[0].detail
    assert "MAV_RESULT_UNSUPPORTED" in ev[0].detail and tr.failed == ["interval"]
    assert tr.tick(10.0) == [] and len(sent) == 3


def test_in_progress_extends_the_wait_and_a_late_success_is_reported():
    sent = Sent()
    tr = CommandTracker(sent, ack_timeout_s=0.5)
    tr.submit(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), "arm", 0.0)
    tr.on_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_IN_PROGRESS, 0.4)
    assert tr.tick(0.8) == []  # deadline moved to 0.9
    tr.tick(0.95)
    tr.tick(1.3)  # resend after 0.25 s backoff
    assert len(sent) == 2
    ev = tr.on_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, 1.4)
    assert ev[0].kind == "command_accepted" and "attempt 2" in ev[0].detail


def test_versions_and_route_verdicts():
    assert decode_sw_version(encode_sw_version(1, 15, 4)) == (1, 15, 4, 255)
    assert decode_sw_version(0x010D03FF) == (1, 13, 3, 255)
    px4 = AutopilotIdentity(M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR, (1, 15, 4))
    v = route_verdict(px4, "set_actuator_control_target")
    assert v.honoured is False and "20837" in v.reason
    assert route_verdict(
        AutopilotIdentity(12, 2, (1, 13, 3)), "set_actuator_control_target"
    ).honoured
    assert (
        route_verdict(AutopilotIdentity(12, 2, None), "set_actuator_control_target").honoured
        is None
    )
    ap = AutopilotIdentity(M.MAV_AUTOPILOT_ARDUPILOTMEGA, 2, (4, 6, 2))
    assert route_verdict(ap, "ardupilot_lua").honoured
    assert route_verdict(ap, "do_set_actuator").honoured is False
    assert "PX4 1.15.4 (MAV_TYPE_QUADROTOR)" == px4.describe()


def _hb(armed=False, autopilot=M.MAV_AUTOPILOT_PX4, custom_mode=3 << 16):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return D.MAVLink_heartbeat_message(2, autopilot, base, custom_mode, 3, 3)


def _att(ms):
    return D.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0)


def test_streams_are_requested_on_the_first_heartbeat_only_then_again_on_reboot():
    sent = Sent()
    s = AutopilotSession(sent, 250.0)
    s.on_message(_att(1000), 0.0)
    assert sent == []  # nothing before a HEARTBEAT
    s.on_message(_hb(), 0.0)
    assert [c for c, p, _ in sent] == [511, 511, 512]
    assert {p[0] for c, p, _ in sent if c == 511} == {30.0, 32.0}
    assert all(p[1] == 4000.0 for c, p, _ in sent if c == 511)
    s.on_message(_hb(), 1.0)
    assert len(sent) == 3
    for ms in (5000, 5004, 5008):
        s.on_message(_att(ms), 1.0)
    s.on_message(_att(200), 1.1)  # time_boot_ms back by 4.8 s: rebooted
    assert s.reboots == 1 and len(sent) == 6
    s.on_message(_hb(), 5.0)  # back after 4 s of silence: rebooted too
    assert s.reboots == 2 and len(sent) == 9
    kinds = [e.kind for e in s.take_events()]
    assert kinds.count("vehicle_reboot") == 2 and kinds.count("streams_requested") == 3


def test_a_heartbeat_seconds_apart_while_the_streams_flow_is_no_reboot():
    """A simulator slower than real time sends its 1 Hz HEARTBEAT seconds of wall time apart
    while its streams keep coming (ArduCopter SITL at 0.2x: 5-7 s): not a reboot."""
    sent = Sent()
    s = AutopilotSession(sent, 250.0)
    s.on_message(_hb(), 0.0)
    for k in range(1, 201):  # 5 s at 40 Hz of wall time, the vehicle's clock moving on
        s.on_message(_att(1000 + 5 * k), k / 40)
    s.on_message(_hb(), 5.0)
    assert s.reboots == 0 and len(sent) == 3
    for k in range(1, 41):  # the streams stop, then a HEARTBEAT after the silence: rebooted
        s.on_message(_att(2000 + 5 * k), 5.0 + k / 40)
    s.on_message(_hb(), 9.5)
    assert s.reboots == 1 and len(sent) == 6


def test_a_stall_below_half_the_rate_for_a_second_re_requests():
    sent = Sent()
    s = AutopilotSession(sent, 100.0, streams=("ATTITUDE",))
    s.on_message(_hb(), 0.0)
    for k in range(int(3.0 / 0.01)):  # 3 s at the requested 100 Hz
        s.on_message(_att(10 * k), k * 0.01)
        s.tick(k * 0.01)
    assert s.stream_requests == 1
    t = 3.0
    while t < 6.0:  # then 30 Hz: below half the request
        s.on_message(_att(int(t * 1000)), t)
        s.tick(t)
        t += 1 / 30
    assert s.stream_requests >= 2
    assert any(e.kind == "stream_stall" for e in s.take_events())


def _version(major, minor, patch):
    sw = encode_sw_version(major, minor, patch)
    return D.MAVLink_autopilot_version_message(0, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


def test_arming_gates_actuators_and_px4_needs_offboard_to_engage():
    s = AutopilotSession(Sent(), 250.0)
    s.on_message(_hb(armed=True, custom_mode=6 << 16), 0.0)
    assert s.may_send_actuators and not s.engaged  # not identified yet: no trajectory
    assert s.waiting_for() == "waiting for AUTOPILOT_VERSION"
    s.on_message(_version(1, 13, 3), 0.1)
    assert s.engaged
    s.on_message(_hb(armed=False), 0.2)
    assert not s.may_send_actuators and not s.engaged
    s.on_message(_hb(armed=True), 0.5)
    assert s.may_send_actuators and not s.engaged  # armed in POSCTL: stream, do not fly yet
    s.on_message(_hb(armed=True, custom_mode=6 << 16), 1.0)
    assert s.engaged and s.mode_name == "OFFBOARD"
    s.on_message(_hb(armed=False, custom_mode=6 << 16), 1.5)
    assert not s.may_send_actuators
    ev = s.take_events()
    assert [e.kind for e in ev if e.kind.startswith("vehicle_")][-1] == "vehicle_disarmed"
    assert "actuator commands stopped" in ev[-1].detail or any(
        "actuator commands stopped" in e.detail for e in ev
    )
    bench = AutopilotSession(Sent(), 250.0, bench=True)
    bench.on_message(_hb(armed=False), 0.0)
    bench.on_message(_version(1, 13, 3), 0.1)
    assert bench.may_send_actuators and bench.engaged
    ardu = AutopilotSession(Sent(), 250.0, output="ardupilot_lua")
    ardu.on_message(_hb(armed=True, autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=0), 0.0)
    ack = D.MAVLink_command_ack_message(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED)
    ardu.on_message(ack, 0.1)  # answered (the message itself may come later): identified
    assert ardu.engaged


def test_bad_session_arguments():
    with pytest.raises(ValueError, match="stream rate"):
        AutopilotSession(Sent(), 0.0)
    with pytest.raises(ValueError, match="unknown streams"):
        AutopilotSession(Sent(), 10.0, streams=("GPS_RAW_INT",))


def test_waiting_says_why_and_that_an_ignored_route_has_no_effect():
    s = AutopilotSession(Sent(), 250.0, output="set_actuator_control_target")
    assert "HEARTBEAT" in s.waiting_for()
    s.on_message(_hb(armed=False), 0.0)
    assert s.waiting_for() == "waiting for AUTOPILOT_VERSION"
    s.on_message(_version(1, 15, 4), 0.1)
    assert "armed" in s.waiting_for() and "nothing is sent" in s.waiting_for()
    s.on_message(_hb(armed=True), 0.5)
    why = s.waiting_for()
    assert "waiting for OFFBOARD" in why and "the commands have no effect" in why and "20837" in why
    assert s.identity.version == (1, 15, 4)
