"""The PX4 Zenoh session (pure): discovery, arming, mode, acks, PX4 leaving and coming back."""

from __future__ import annotations

import pytest

from companion.runtime.px4_zenoh_session import (
    DISCOVERY_GRACE_S,
    NAV_STATE_OFFBOARD,
    ROUTE_TOPICS,
    Px4ZenohSession,
    nav_state_name,
)
from px4_msgs import definition, type_hash
from px4_msgs.keys import SUBSCRIBER

NODE = "px4_aabbcc00000000000000000000000000"


def tokens(skip: str | None = None, bad_hash: str | None = None) -> list[str]:
    out = []
    for need in ROUTE_TOPICS.values():
        if need.topic == skip:
            continue
        h = "RIHS01_" + "1" * 64 if need.topic == bad_hash else type_hash(definition(need.message))
        t = need.topic.replace("/", "%")
        out.append(
            f"@ros2_lv/0/z/0/1/{need.px4_kind}/%/%/{NODE}/%{t}/"
            f"px4_msgs::msg::dds_::{need.message}_/{h}/q"
        )
    return out


def status(armed: bool, nav: int, failsafe: bool = False, took_over: bool = False) -> dict:
    return {
        "arming_state": 2 if armed else 1,
        "nav_state": nav,
        "system_type": 2,
        "failsafe": failsafe,
        "failsafe_and_user_took_over": took_over,
    }


def make(**kw):
    sent = []
    s = Px4ZenohSession(lambda c, p, conf: sent.append((c, p, conf)), **kw)
    return s, sent


def discovered(**kw):
    s, sent = make(**kw)
    for t in tokens():
        s.on_token(t, True, 0.0)
    s.tick(0.0)
    assert s.identified
    return s, sent


def test_keys_are_resolved_as_soon_as_all_topics_are_declared():
    s, _ = discovered()
    assert s.key("actuator_motors").startswith("0/fmu/in/actuator_motors/")
    assert s.hashes_matching()
    assert "message definitions of PX4" in s.describe()
    assert [e.kind for e in s.take_events()] == ["vehicle_heard", "autopilot_identified"]


def test_a_missing_topic_is_reported_after_the_grace_time():
    s, _ = make()
    for t in tokens(skip="fmu/in/actuator_servos"):
        s.on_token(t, True, 10.0)
    s.tick(10.0 + DISCOVERY_GRACE_S / 2)
    assert s.error is None and not s.identified  # tokens may still come
    s.tick(10.0 + DISCOVERY_GRACE_S + 0.01)
    assert s.error is not None and "fmu/in/actuator_servos" in s.error


def test_a_hash_mismatch_is_an_error_unless_accepted():
    s, _ = make()
    for t in tokens(bad_hash="fmu/out/vehicle_status"):
        s.on_token(t, True, 0.0)
    s.tick(DISCOVERY_GRACE_S + 1)
    assert "fmu/out/vehicle_status" in s.error and "RIHS01_" + "1" * 64 in s.error
    s, _ = make(accept_hash_mismatch=True)
    for t in tokens(bad_hash="fmu/out/vehicle_status"):
        s.on_token(t, True, 0.0)
    s.tick(0.0)
    assert s.identified and not s.hashes_matching()
    assert "hash_mismatch" in [e.kind for e in s.take_events()]


def test_engaged_only_armed_and_in_offboard():
    s, _ = discovered()
    assert "VehicleStatus" in s.waiting_for()
    s.on_status(status(False, 4), 1.0)
    assert not s.may_send_actuators and "armed" in s.waiting_for()
    s.on_status(status(True, 2), 2.0)
    assert s.may_send_actuators and not s.engaged
    assert "POSCTL" in s.waiting_for() and "OffboardControlMode" in s.waiting_for()
    s.on_status(status(True, NAV_STATE_OFFBOARD), 3.0)
    assert s.engaged and s.waiting_for() == ""
    kinds = [e.kind for e in s.take_events()]
    assert kinds[-5:] == [
        "vehicle_status",
        "vehicle_armed",
        "vehicle_mode",
        "vehicle_mode",
        "engaged",
    ]
    s.on_status(status(False, 4), 4.0)
    assert not s.engaged and "vehicle_disarmed" in [e.kind for e in s.take_events()]


def test_bench_sends_while_disarmed():
    s, _ = discovered(bench=True)
    s.on_status(status(False, 4), 1.0)
    assert s.may_send_actuators and s.engaged


def test_commands_are_matched_with_their_acks():
    s, sent = discovered()
    s.tracker.submit(176, (1, 4, 3), "DO_SET_MODE Hold", 0.0)
    assert sent[-1][0] == 176 and sent[-1][1][:3] == (1.0, 4.0, 3.0)
    s.on_ack({"command": 176, "result": 0}, 0.1)
    assert s.tracker.accepted == ["DO_SET_MODE Hold"]
    s.tracker.submit(176, (1, 6), "DO_SET_MODE offboard", 1.0)
    s.on_ack({"command": 176, "result": 2}, 1.1)  # DENIED
    assert "command_refused" in [e.kind for e in s.take_events()]


def test_px4_leaving_and_coming_back():
    s, _ = discovered()
    s.on_status(status(True, NAV_STATE_OFFBOARD), 1.0)
    for t in tokens():
        s.on_token(t, False, 2.0)
    assert not s.identified and not s.engaged and s.losses == 1
    assert "vehicle_lost" in [e.kind for e in s.take_events()]
    assert "waiting for PX4" in s.waiting_for()
    for t in tokens():
        s.on_token(t, True, 5.0)
    s.tick(5.0)
    assert s.identified and s.nav_state is None  # waits for a fresh VehicleStatus


@pytest.mark.parametrize(
    "nav, name", [(14, "OFFBOARD"), (2, "POSCTL"), (4, "AUTO_LOITER"), (99, "nav_state 99")]
)
def test_nav_state_names_come_from_the_definition(nav, name):
    assert nav_state_name(nav) == name


def test_route_needs_px4_to_subscribe_to_the_command_topics():
    assert {n.px4_kind for k, n in ROUTE_TOPICS.items() if n.topic.startswith("fmu/in")} == {
        SUBSCRIBER
    }


def test_nothing_is_streamed_to_a_vehicle_in_a_failsafe_until_the_operator_clears_it():
    """PX4 would go back to OFFBOARD by itself once the stream resumes after its
    offboard-loss failsafe (Return, nav_state 5): the companion does not stream then."""
    s, _ = discovered()
    s.on_status(status(True, 5, failsafe=True), 1.0)  # a new companion beside PX4 in Return
    assert not s.may_send_actuators and not s.engaged
    assert "failsafe" in s.waiting_for() and "AUTO_RTL" in s.waiting_for()
    events = s.take_events()
    assert any("failsafe" in e.detail for e in events if e.kind == "vehicle_mode")
    s.on_status(status(True, 5, failsafe=True, took_over=True), 2.0)  # the operator took over
    assert s.may_send_actuators
    s.on_status(status(True, 4), 3.0)  # Hold: failsafe over
    assert s.may_send_actuators and not s.failsafe
    assert "cleared" in " ".join(e.detail for e in s.take_events())
    s.on_status(status(True, NAV_STATE_OFFBOARD), 4.0)
    assert s.engaged
    s.on_status(status(True, 5, failsafe=True), 5.0)  # a failsafe in flight: stop streaming
    assert not s.may_send_actuators


def test_bench_streams_in_a_failsafe():
    s, _ = discovered(bench=True)
    s.on_status(status(False, 5, failsafe=True), 1.0)
    assert s.may_send_actuators
