"""A state frame in one datagram, taken whole, gives what its three messages give one by one.

:meth:`MavlinkLink._whole_frame` decodes a datagram that is exactly one state
frame from the vehicle straight into a :class:`StateFrame`. The reference is the
same link with that path switched off (every message through pymavlink's
message objects and ``_handle``), fed the same datagrams over 127.0.0.1: the
frames (every number, bit for bit), the counters and pymavlink's byte and packet
totals must be equal, for frames the path takes and for those it must leave to
the message path (foreign sender, own echo, inconsistent stamps, extra or
missing messages, a bad CRC). Datagrams are packed by pymavlink itself.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import time

import numpy as np
import pytest

from companion.runtime import wire_kernel
from companion.runtime.config import LinkConfig
from companion.runtime.link import MavlinkLink, StateFrame
from companion.runtime.plant_process import free_udp_port
from mavlink_defs import load_dialect

pytestmark = pytest.mark.timeout(30)

D = load_dialect()


def _messages(
    t_us: int, att_ms: int | None = None, count: int = 6, yawspeed: float = -4.5, flags: int = 3
) -> list:
    """One state frame; ``yawspeed`` 0.0 or ``flags`` 0 make a payload that MAVLink 2 truncates."""
    ms = t_us // 1000 if att_ms is None else att_ms
    return [
        D.MAVLink_attitude_message(ms, 0.1, -0.2, 3.0, -0.0, 1e-30, yawspeed),
        D.MAVLink_local_position_ned_message(t_us // 1000, 1.5, -2.5, -1.0, 0.25, 0.0, -0.125),
        D.MAVLink_ffb_actuator_state_message(
            t_us, [400.5, 401.0, 399.0, 0.1, -0.1, 0.0, 7.0, 8.0], 1, count, flags
        ),
    ]


def _datagram(msgs: list, sysid: int = 1, compid: int = 1) -> bytes:
    mav = D.MAVLink(None, sysid, compid)
    return b"".join(m.pack(mav) for m in msgs)


def _mixed(msgs: list, senders: list[tuple[int, int]]) -> bytes:
    """The messages packed by one sender each (system, component), in one datagram."""
    return b"".join(m.pack(D.MAVLink(None, *ids)) for m, ids in zip(msgs, senders))


def _cases() -> list[bytes]:
    frame = _messages(8000)
    bad_crc = bytearray(_datagram(_messages(28000)))
    bad_crc[-1] ^= 0xFF
    return [
        _datagram(_messages(4000)),  # taken whole
        _datagram(frame, sysid=2),  # foreign
        _datagram(frame, compid=191),  # our own echo
        _datagram(_messages(12000, att_ms=11)),  # inconsistent stamps
        _datagram(_messages(16000, count=12)),  # count beyond the array: clipped
        _datagram(_messages(20000, count=0)),  # no actuators
        _datagram(_messages(24000)[:2]),  # no FFB_ACTUATOR_STATE: no frame yet
        _datagram(_messages(24000)[2:]),  # ... which closes the frame with the last two
        bytes(bad_crc),
        _datagram([*_messages(32000), D.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)]),
        _datagram(_messages(36000)),  # taken whole again
        _datagram(_messages(40000, yawspeed=0.0)),  # truncated ATTITUDE: taken
        _datagram(_messages(44000, flags=0)),  # truncated FFB_ACTUATOR_STATE: taken
        _datagram(_messages(48000, yawspeed=0.0), compid=191),  # truncated, our own echo
        _datagram(_messages(52000, att_ms=51, flags=0)),  # truncated, inconsistent stamps
        _mixed(_messages(56000), [(1, 1), (1, 2), (1, 1)]),  # one from another component
        _mixed(_messages(60000), [(1, 1), (1, 1), (2, 1)]),  # the last one foreign
        _mixed(_messages(64000), [(1, 191), (1, 1), (1, 1)]),  # the first one our own echo
    ]


def _run(whole_frames: bool, datagrams: list[bytes]) -> tuple[list[StateFrame], MavlinkLink]:
    port = free_udp_port()
    link = MavlinkLink(LinkConfig(connection=f"udpin:127.0.0.1:{port}"))
    link.open()
    if not whole_frames:
        link._frame_ids = None
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames: list[StateFrame] = []
    try:
        for d in datagrams:
            tx.sendto(d, ("127.0.0.1", port))
            time.sleep(0.002)
            frames += link.poll(0.02)  # the datagram is queued already
        frames += link.poll(0.05)
    finally:
        tx.close()
        link.close()
    return frames, link


def _numbers(f: StateFrame) -> list:
    parts = [f.attitude, f.rates, f.position, f.velocity]
    if f.actuators is not None:
        parts.append(f.actuators)
    return [f.time_usec, [p.tobytes() for p in parts], [p.dtype for p in parts]]


def test_whole_frame_path_equals_the_message_path() -> None:
    datagrams = _cases()
    fast, fast_link = _run(True, datagrams)
    slow, slow_link = _run(False, datagrams)
    assert [_numbers(f) for f in fast] == [_numbers(f) for f in slow]
    assert dataclasses.asdict(fast_link.counters) == dataclasses.asdict(slow_link.counters)
    assert fast_link._mav.total_bytes_received == slow_link._mav.total_bytes_received
    assert fast_link._mav.total_packets_received == slow_link._mav.total_packets_received
    # independent check of the conversion (NED/FRD -> NWU/FLU) of the first frame
    f = fast[0]
    assert f.time_usec == 4000
    f32 = np.float32  # MAVLink carries float32: the values the wire holds
    np.testing.assert_array_equal(f.attitude, [f32(0.1), f32(0.2), -3.0])
    np.testing.assert_array_equal(f.position, [1.5, 2.5, 1.0])
    assert f.actuators is not None and len(f.actuators) == 6
    assert math.isclose(f.actuators[0], 400.5)
    # the echoed ATTITUDE of the last case is dropped: its other two messages close a frame
    # on the ATTITUDE before (its stamp another: inconsistent), on both paths
    assert fast_link.counters.frames == 12 and fast_link.counters.frames_inconsistent == 4


def test_whole_frame_path_is_taken_for_plain_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    taken = []
    original = MavlinkLink._whole_frame

    def spy(self, fast, data, clock):
        out = original(self, fast, data, clock)
        taken.append(out is not None)
        return out

    fixed = []
    original_parse = wire_kernel.parse_state_frame

    def spy_parse(data, *args):
        out = original_parse(data, *args)
        if out[0] != wire_kernel.NOT_THE_LAYOUT:
            fixed.append(len(taken))  # the case being read
        return out

    monkeypatch.setattr(MavlinkLink, "_whole_frame", spy)
    monkeypatch.setattr(wire_kernel, "parse_state_frame", spy_parse)
    _run(True, _cases())
    assert taken == [True, False, False, False, True, True, False, False, False, False, True] + [
        True,
        True,
        False,
        False,
        False,  # the three messages' senders: one each from another component,
        False,  # another system
        False,  # and our own echo
    ]
    # the compiled parse reads every datagram of exactly three whole frames, truncated
    # payloads too (foreign, echo and inconsistent ones as well, then refuses them); the
    # others (a message missing or extra, a bad CRC) go through FastDecoder
    assert fixed == [0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15, 16, 17]


def test_random_frames_parse_as_pymavlink_decodes_them() -> None:
    """Random float32 fields (subnormals, signed zeros, NaN, infinities), stamps, counts and
    flags, packed by pymavlink: the compiled parse gives the message path's frames bit for
    bit, and its counters."""
    rng = np.random.default_rng(11)
    special = [math.nan, math.inf, -math.inf, -0.0, 1e-45, 3e-39]
    datagrams = []
    for k in range(40):
        v = (rng.standard_normal(20) * 10.0 ** rng.integers(-30, 30, 20)).astype(np.float32)
        v[k % 20] = special[k % len(special)]
        if k % 3 == 0:  # trailing zeros: MAVLink 2 truncates the payloads
            v[5], v[11], v[18:20] = 0.0, 0.0, 0.0
        f = [float(a) for a in v]
        t_us = int(rng.integers(0, 2**40))
        ms = (t_us // 1000) & 0xFFFFFFFF
        msgs = [
            D.MAVLink_attitude_message(ms, *f[0:6]),
            D.MAVLink_local_position_ned_message(ms, *f[6:12]),
            D.MAVLink_ffb_actuator_state_message(
                t_us,
                f[12:20],
                1,
                int(rng.integers(0, 12)),
                0 if k % 3 == 0 else int(rng.integers(1, 256)),
            ),
        ]
        datagrams.append(_datagram(msgs))
    fast, fast_link = _run(True, datagrams)
    slow, slow_link = _run(False, datagrams)
    assert sum(len(d) < wire_kernel.STATE_FRAME_SIZE for d in datagrams) >= 13  # truncated
    assert len(fast) == len(slow) > 30
    assert [_numbers(f) for f in fast] == [_numbers(f) for f in slow]
    assert dataclasses.asdict(fast_link.counters) == dataclasses.asdict(slow_link.counters)
