"""The rates got, said at start-up: the autopilot session's report and its refusal, and ``--check``.

Real ArduCopter 4.6.3 answers SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED with ACCEPTED and
then sends none without a position estimate; the session must say the rate it got.
"""

from __future__ import annotations

import logging

from pymavlink import mavutil

from companion.runtime.autopilot_session import RATE_REPORT_AFTER_S, AutopilotSession
from companion.runtime.check import CheckReport, _script_report
from mavlink_defs import load_dialect

D = load_dialect()
M = mavutil.mavlink


def _hb():
    return D.MAVLink_heartbeat_message(
        2, M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 3, 3
    )


def _feed(s: AutopilotSession, seconds: float, att_hz: float, pos_hz: float) -> None:
    """ATTITUDE and LOCAL_POSITION_NED at the given rates (0: none), ticking at 250 Hz."""
    t, k = 0.0, 0
    next_att, next_pos = 0.0, 0.0
    while t <= seconds:
        if att_hz and t >= next_att:
            s.on_message(D.MAVLink_attitude_message(int(t * 1e3), 0, 0, 0, 0, 0, 0), t)
            next_att += 1.0 / att_hz
        if pos_hz and t >= next_pos:
            s.on_message(D.MAVLink_local_position_ned_message(int(t * 1e3), 0, 0, 0, 0, 0, 0), t)
            next_pos += 1.0 / pos_hz
        s.tick(t)
        k += 1
        t = k / 1000.0


def _session(required=("ATTITUDE",)) -> AutopilotSession:
    s = AutopilotSession(lambda *a: None, 250.0, required=required)
    s.on_message(_hb(), 0.0)
    for command in (511, 511, 512):  # the requests answered
        s.on_message(
            D.MAVLink_command_ack_message(command, M.MAV_RESULT_ACCEPTED, 0, 0, 0, 0), 0.01
        )
    return s


def _rate_events(s: AutopilotSession):
    return [e for e in s.take_events() if e.kind == "stream_rates"]


def test_full_rates_are_reported_once_as_got():
    s = _session()
    _feed(s, RATE_REPORT_AFTER_S + 0.5, 250.0, 250.0)
    (ev,) = _rate_events(s)
    assert ev.detail == "streams at ATTITUDE 250 Hz, LOCAL_POSITION_NED 250 Hz (asked 250 Hz)"
    assert s.rate_refusal() is None


def test_a_missing_position_is_said_with_the_rate_got_and_refused_when_the_state_needs_it(
    caplog,
):
    s = _session(required=("ATTITUDE", "LOCAL_POSITION_NED"))
    with caplog.at_level(logging.WARNING):
        _feed(s, RATE_REPORT_AFTER_S + 0.5, 250.0, 0.0)
    (ev,) = _rate_events(s)
    assert "streams at ATTITUDE 250 Hz, LOCAL_POSITION_NED 0 Hz, asked 250 Hz" in ev.detail
    assert "LOCAL_POSITION_NED below the loop rate; refusing:" in ev.detail
    assert "LOCAL_POSITION_NED does not arrive (0 Hz, asked 250 Hz)" in s.rate_refusal()
    assert any("LOCAL_POSITION_NED 0 Hz" in r.message for r in caplog.records)


def test_a_slow_position_runs_at_what_arrives_when_the_state_does_not_need_it():
    s = _session()
    _feed(s, RATE_REPORT_AFTER_S + 0.5, 250.0, 50.0)
    (ev,) = _rate_events(s)
    assert "LOCAL_POSITION_NED 50 Hz" in ev.detail and "running at what arrives" in ev.detail
    assert s.rate_refusal() is None
    s = _session(required=("ATTITUDE", "LOCAL_POSITION_NED"))
    _feed(s, RATE_REPORT_AFTER_S + 0.5, 250.0, 50.0)
    assert s.rate_refusal() is None  # slow but there: the newest position is used


def test_no_frames_at_all_is_not_a_rate_refusal():
    s = _session(required=("ATTITUDE", "LOCAL_POSITION_NED"))
    _feed(s, RATE_REPORT_AFTER_S + 0.5, 0.0, 0.0)
    assert s.rate_refusal() is None  # the first-state timeout says so instead


def test_the_check_prints_the_rates_got_and_what_the_script_reports():
    named = {
        "ffb_upd": [(10.0, 1000.0), (11.0, 1190.0)],
        "ffb_acc": [(10.0, 0.0), (11.0, 0.0)],
        "ffb_rej": [(11.0, 2.0)],
        "ffb_full": [(11.0, 0.0)],
        "ffb_app": [(11.0, 0.0)],
    }
    script = _script_report(named)
    assert script["updates_per_s"] == 190.0
    report = CheckReport(
        heard=True,
        autopilot="ArduPilot 4.6.3",
        version=(4, 6, 3),
        output="ardupilot_lua",
        requested_hz=250.0,
        rates_hz={"ATTITUDE": 250.0, "LOCAL_POSITION_NED": 0.0},
        rate_report="streams at ATTITUDE 250 Hz, LOCAL_POSITION_NED 0 Hz, asked 250 Hz",
        script=script,
        script_texts=["ffb: actuator script running"],
    )
    lines = report.lines()
    assert "version: 4.6.3" in lines
    assert "stream LOCAL_POSITION_NED: 0.0 Hz (requested 250 Hz)" in lines
    assert "rates got: streams at ATTITUDE 250 Hz, LOCAL_POSITION_NED 0 Hz, asked 250 Hz" in lines
    assert (
        "Lua script: running (190 updates/s, accepted 0, rejected 2, queue full 0, writes 0)"
        in lines
    )
    assert "script says: ffb: actuator script running" in lines
    silent = CheckReport(heard=True, output="ardupilot_lua").lines()
    assert any(line.startswith("Lua script: no report heard") for line in silent)
