"""The plant's pure receive path and state-frame encoding: every bad-input case."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_defs import load_dialect
from sitl_plant.protocol import (
    IGNORED,
    MALFORMED,
    REJECTED,
    Command,
    PeerMessage,
    Rejected,
    RxPolicy,
    StampWindow,
    receive,
    state_frame,
    state_frame_bytes,
)

D = load_dialect()
TRI = RxPolicy(norm_min=(0.0,) * 3 + (-1.0,) * 3, norm_max=(1.0,) * 6, lockstep=True)
LOCK = StampWindow(awaited=4000, newest=4000)
REAL = StampWindow(awaited=None, newest=8000, last_accepted=4000)


def _packer(system: int = 1, component: int = 191):
    return D.MAVLink(None, system, component)


def _hil(controls, stamp=4000, system=1, component=191) -> bytes:
    c = list(controls) + [0.0] * (16 - len(controls))
    return D.MAVLink_hil_actuator_controls_message(stamp, c, 0, 0).pack(_packer(system, component))


def _sact(controls, stamp=4000, group=0, target=1) -> bytes:
    c = list(controls) + [0.0] * (8 - len(controls))
    return D.MAVLink_set_actuator_control_target_message(stamp, group, target, 1, c).pack(_packer())


def _one(data: bytes, window: StampWindow = LOCK, policy: RxPolicy = TRI):
    events = receive(data, policy, window, D)
    assert len(events) == 1, events
    return events[0]


def test_valid_hil_command() -> None:
    ev = _one(_hil([0.5, 0.5, 0.5, 0.125, -0.25, 0.0]))
    assert ev == Command(4000, (0.5, 0.5, 0.5, 0.125, -0.25, 0.0), False, "HIL_ACTUATOR_CONTROLS")


def test_valid_set_actuator_control_target() -> None:
    ev = _one(_sact([0.2] * 6))
    assert isinstance(ev, Command) and ev.source == "SET_ACTUATOR_CONTROL_TARGET"
    assert ev.controls == pytest.approx((0.2,) * 6)


@pytest.mark.parametrize("group,target,match", [(1, 1, "group"), (0, 2, "system")])
def test_set_actuator_control_target_wrong_group_or_target(
    group: int, target: int, match: str
) -> None:
    ev = _one(_sact([0.2] * 6, group=group, target=target))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED and match in ev.reason


def test_out_of_range_is_clamped_per_channel() -> None:
    ev = _one(_hil([1.5, -0.2, 0.5, 2.0, -3.0, 0.5]))
    assert isinstance(ev, Command) and ev.clamped
    assert ev.controls == pytest.approx((1.0, 0.0, 0.5, 1.0, -1.0, 0.5))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_is_rejected(bad: float) -> None:
    ev = _one(_hil([0.5, bad, 0.5, 0.0, 0.0, 0.0]))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED and "non-finite" in ev.reason


def test_non_finite_in_unused_channel_is_rejected_too() -> None:
    ev = _one(_hil([0.5] * 6 + [math.nan]))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED


def test_wrong_sender_is_rejected() -> None:
    ev = _one(_hil([0.5] * 6, system=2, component=191))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED and "2/191" in ev.reason
    ev = _one(_hil([0.5] * 6, system=1, component=190))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED


def test_lockstep_needs_the_awaited_stamp() -> None:
    ev = _one(_hil([0.5] * 6, stamp=0))
    assert isinstance(ev, Rejected) and ev.counter == REJECTED and "!= awaited" in ev.reason


def test_real_time_accepts_stamps_between_last_accepted_and_newest() -> None:
    assert isinstance(_one(_hil([0.5] * 6, stamp=8000), REAL), Command)
    assert isinstance(_one(_hil([0.5] * 6, stamp=4000), REAL), Command)
    for stamp in (0, 12000):  # stale, future
        ev = _one(_hil([0.5] * 6, stamp=stamp), REAL)
        assert isinstance(ev, Rejected) and ev.counter == REJECTED


def test_heartbeats() -> None:
    hb = D.MAVLink_heartbeat_message(D.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4, 3)
    assert _one(hb.pack(_packer())) == PeerMessage("HEARTBEAT")
    ev = _one(hb.pack(_packer(255, 190)))
    assert isinstance(ev, Rejected) and ev.counter == IGNORED


def test_ground_stations_are_heard_but_their_actuator_commands_stay_rejected() -> None:
    """An emulated autopilot's policy: another system's HEARTBEAT and COMMAND_LONG are peer
    messages (not the companion's), its actuator commands REJECTED as any stranger's."""
    gcs = RxPolicy(TRI.norm_min, TRI.norm_max, lockstep=True, ground_stations=True)
    hb = D.MAVLink_heartbeat_message(D.MAV_TYPE_GCS, 8, 0, 0, 4, 3).pack(_packer(245, 190))
    assert _one(hb, policy=gcs) == PeerMessage("HEARTBEAT", companion=False)
    arm = D.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ev = _one(arm.pack(_packer(245, 190)), policy=gcs)
    assert isinstance(ev, PeerMessage) and not ev.companion and ev.msg.command == 400
    elsewhere = D.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ev = _one(elsewhere.pack(_packer(245, 190)), policy=gcs)
    assert isinstance(ev, Rejected) and ev.counter == IGNORED and "system 7" in ev.reason
    for data in (
        _hil([0.5] * 6, system=245, component=190),
        D.MAVLink_set_actuator_control_target_message(4000, 0, 1, 1, [0.2] * 8).pack(
            _packer(245, 190)
        ),
    ):
        ev = _one(data, policy=gcs)
        assert isinstance(ev, Rejected) and ev.counter == REJECTED and "245/190" in ev.reason
    assert _one(hb, policy=TRI).counter == IGNORED  # the plain plant hears only the companion


def test_bad_crc_is_malformed() -> None:
    data = bytearray(_hil([0.5] * 6))
    data[-1] ^= 0xFF
    ev = _one(bytes(data))
    assert isinstance(ev, Rejected) and ev.counter == MALFORMED


def test_truncated_packet_is_malformed_and_does_not_eat_the_next_datagram() -> None:
    good = _hil([0.5] * 6)
    ev = _one(good[:20])
    assert isinstance(ev, Rejected) and ev.counter == MALFORMED and "truncated" in ev.reason
    assert isinstance(_one(good), Command)


def test_garbage_then_valid_in_one_datagram() -> None:
    events = receive(b"\x00\x01garbage" + _hil([0.5] * 6), TRI, LOCK, D)
    assert isinstance(events[0], Rejected) and events[0].counter == MALFORMED
    assert isinstance(events[-1], Command)


def test_unknown_message_id_is_malformed() -> None:
    # a MAVLink 2 frame with message id 12345 (unknown to every dialect): header, 1-byte payload, crc
    payload = b"\x01"
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 191, 12345 & 0xFFFF, 12345 >> 16
    )
    ev = _one(header + payload + b"\x00\x00")
    assert isinstance(ev, Rejected) and ev.counter == MALFORMED


def test_empty_datagram_is_counted_as_malformed() -> None:
    assert receive(b"", TRI, LOCK, D) == [Rejected(MALFORMED, "empty datagram")]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes_never_raise_or_yield_commands(data: bytes) -> None:
    for ev in receive(data, TRI, LOCK, D):
        assert isinstance(ev, (Rejected, PeerMessage, Command))
        if isinstance(
            ev, Command
        ):  # only possible by forging a valid CRC: then it must be within limits
            assert all(lo <= c <= hi for c, lo, hi in zip(ev.controls, TRI.norm_min, TRI.norm_max))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=16, max_size=16))
def test_fuzz_controls_are_rejected_or_within_limits(controls: list[float]) -> None:
    ev = _one(_hil(controls))
    if all(map(math.isfinite, controls)):
        assert isinstance(ev, Command)
        assert all(lo <= c <= hi for c, lo, hi in zip(ev.controls, TRI.norm_min, TRI.norm_max))
    else:
        assert isinstance(ev, Rejected) and ev.counter == REJECTED


def test_state_frame_converts_to_ned_once() -> None:
    y = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0, 2.0, 3.0, -1.0, -2.0, -3.0]
    att, pos, act = state_frame(D, 12_345_678, y, [1.0, 2.0, 3.0], D.FFB_VEHICLE_TRIROTOR, 5)
    assert att.get_type() == "ATTITUDE" and att.time_boot_ms == 12345
    assert (att.roll, att.pitch, att.yaw) == (0.1, -0.2, -0.3)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == (0.4, -0.5, -0.6)
    assert pos.get_type() == "LOCAL_POSITION_NED" and pos.time_boot_ms == 12345
    assert (pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz) == (1.0, -2.0, -3.0, -1.0, 2.0, 3.0)
    assert act.get_type() == "FFB_ACTUATOR_STATE" and act.time_usec == 12_345_678
    assert act.count == 3 and list(act.values) == [1.0, 2.0, 3.0] + [0.0] * 5 and act.flags == 5


@settings(max_examples=60, deadline=None)
@given(
    y=st.lists(st.floats(width=32, allow_nan=False), min_size=12, max_size=12),
    acts=st.lists(st.floats(width=32, allow_nan=False), min_size=0, max_size=8),
    t_us=st.integers(0, 2**50),
    seq=st.integers(0, 255),
    flags=st.integers(0, 15),
)
def test_state_frame_bytes_are_what_pymavlink_packs(
    y: list[float], acts: list[float], t_us: int, seq: int, flags: int
) -> None:
    """The plant's direct packing against pymavlink packing the three messages in turn
    (zero tails truncated, sequence numbers wrapping past 255)."""
    mav = D.MAVLink(None, 1, 1)
    mav.seq = seq
    direct = state_frame_bytes(D, mav, t_us, y, acts, D.FFB_VEHICLE_TRIROTOR, flags)
    expected = b""
    for m in state_frame(D, t_us, y, acts, D.FFB_VEHICLE_TRIROTOR, flags):
        expected += m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    assert direct == expected
