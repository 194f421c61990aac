"""The one-struct layout of whole MAVLink 2 frames reads and writes what pymavlink does.

:class:`mavlink_defs.fixedframes.FixedFrames` packs a datagram of fixed message
types with one struct and unpacks it with one struct plus the CRC checks. The
reference is pymavlink: packed bytes must equal ``msg.pack(mav)`` frame after frame
(sequence numbers wrapping), unpacked values must be the payloads pymavlink
decodes, and every datagram that is not exactly those frames, whole and
unsigned (a truncated payload, another type, a changed byte, a signed frame,
trailing bytes) must be refused, so that the caller's general path reads it.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_defs import load_dialect
from mavlink_defs.fixedframes import FixedFrames

D = load_dialect()
STATE = ("ATTITUDE", "LOCAL_POSITION_NED", "FFB_ACTUATOR_STATE")
F32 = st.floats(width=32, allow_nan=False)


def _state_messages(ms: int, att: list[float], pos: list[float], acts: list[float], flags: int):
    return [
        D.MAVLink_attitude_message(ms, *att),
        D.MAVLink_local_position_ned_message(ms, *pos),
        D.MAVLink_ffb_actuator_state_message(ms * 1000 + 7, acts, 1, 6, flags),
    ]


def _pymavlink_bytes(msgs: list, seq: int, system: int = 1, component: int = 1) -> bytes:
    mav = D.MAVLink(None, system, component)
    mav.seq = seq
    out = b""
    for m in msgs:
        out += m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
    return out


def _wire_payloads(msgs: list) -> list[tuple]:
    """Each message's payload values in wire order, as its own struct unpacks them."""
    out = []
    for m in msgs:
        raw = m._payload if hasattr(m, "_payload") else None
        assert raw is not None
        size = type(m).unpacker.size
        out.append(type(m).unpacker.unpack(bytes(raw) + bytes(size - len(raw))))
    return out


@settings(max_examples=80, deadline=None)
@given(
    att=st.lists(F32, min_size=6, max_size=6),
    pos=st.lists(F32, min_size=6, max_size=6),
    acts=st.lists(F32, min_size=8, max_size=8),
    ms=st.integers(0, 2**32 - 1),
    seq=st.integers(0, 255),
    flags=st.integers(0, 255),
)
def test_pack_and_unpack_agree_with_pymavlink(
    att: list[float], pos: list[float], acts: list[float], ms: int, seq: int, flags: int
) -> None:
    layout = FixedFrames(D, STATE)
    msgs = _state_messages(ms, att, pos, acts, flags)
    expected = _pymavlink_bytes(msgs, seq)
    payloads = _wire_payloads(msgs)
    packed = layout.pack(seq, 1, 1, payloads)
    truncated = len(expected) != layout.size  # MAVLink 2 dropped a payload's zero tail
    if truncated:
        assert packed is None and layout.unpack(expected) is None
        return
    assert packed == expected
    v = layout.unpack(expected)
    assert v is not None
    for k, payload in enumerate(payloads):
        at = layout.payload_at[k]
        assert v[at : at + layout.payload_fields[k]] == payload
        assert v[layout.sender_at[k] : layout.sender_at[k] + 2] == (1, 1)
        assert v[layout.sender_at[k] - 1] == (seq + k) % 256


def _one_frame() -> bytes:
    msgs = _state_messages(1234, [0.1] * 6, [1.0] * 6, [2.0] * 8, 3)
    return _pymavlink_bytes(msgs, 254, system=3, component=7)


def test_senders_and_sequence_numbers_are_read() -> None:
    layout = FixedFrames(D, STATE)
    v = layout.unpack(_one_frame())
    assert v is not None
    assert [v[i : i + 2] for i in layout.sender_at] == [(3, 7)] * 3
    assert [v[i - 1] for i in layout.sender_at] == [254, 255, 0]


def test_every_changed_byte_is_refused() -> None:
    layout = FixedFrames(D, STATE)
    data = _one_frame()
    assert layout.unpack(data) is not None
    for i in range(len(data)):
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(data)
            bad[i] ^= flip
            assert layout.unpack(bytes(bad)) is None, (i, flip)


def test_other_datagrams_are_refused() -> None:
    layout = FixedFrames(D, STATE)
    data = _one_frame()
    assert layout.unpack(data + b"\x00") is None  # trailing byte
    assert layout.unpack(data[:-1]) is None  # short
    assert layout.unpack(b"") is None
    msgs = _state_messages(1234, [0.1] * 6, [1.0] * 6, [2.0] * 8, 3)
    swapped = _pymavlink_bytes([msgs[1], msgs[0], msgs[2]], 0)
    assert len(swapped) == layout.size and layout.unpack(swapped) is None  # another order
    signing_mav = D.MAVLink(None, 1, 1)
    signing_mav.signing.secret_key = bytes(32)
    signing_mav.signing.sign_outgoing = True
    signed = b"".join(m.pack(signing_mav) for m in msgs)
    assert layout.unpack(signed) is None
    two = FixedFrames(D, STATE[:2])  # MAVLink 1 ids are one byte: FFB_ACTUATOR_STATE has none
    assert two.unpack(_pymavlink_bytes(msgs[:2], 0)) is not None
    v1 = D.MAVLink(None, 1, 1)
    v1_bytes = b"".join(m.pack(v1, force_mavlink1=True) for m in msgs[:2])
    assert two.unpack(v1_bytes + bytes(two.size - len(v1_bytes))) is None


def test_one_message_layout() -> None:
    layout = FixedFrames(D, ("HIL_ACTUATOR_CONTROLS",))
    msg = D.MAVLink_hil_actuator_controls_message(4000, [0.5] * 16, 128, 9)
    data = _pymavlink_bytes([msg], 17, 1, 191)
    v = layout.unpack(data)
    assert v is not None
    at = layout.payload_at[0]
    assert v[at : at + 2] == (4000, 9) and v[at + 2 : at + 18] == (0.5,) * 16 and v[at + 18] == 128
    assert layout.pack(17, 1, 191, [v[at : at + 19]]) == data


def test_refused_messages() -> None:
    with pytest.raises(ValueError, match="no message NOPE"):
        FixedFrames(D, ("NOPE",))
    with pytest.raises(ValueError, match="STATUSTEXT has char fields"):
        FixedFrames(D, ("STATUSTEXT",))


def test_layout_size_is_headers_payloads_and_crcs() -> None:
    layout = FixedFrames(D, STATE)
    sizes = [getattr(D, f"MAVLink_{n.lower()}_message").unpacker.size for n in STATE]
    assert layout.size == sum(12 + s for s in sizes)
    assert struct.calcsize(layout.struct.format) == layout.size


def test_pack_needs_one_payload_per_message() -> None:
    layout = FixedFrames(D, STATE)
    msgs = _state_messages(1234, [0.1] * 6, [1.0] * 6, [2.0] * 8, 3)
    _pymavlink_bytes(msgs, 0)  # packing gives each message its payload bytes
    payloads = _wire_payloads(msgs)
    with pytest.raises(ValueError, match="2 payloads for the 3 messages"):
        layout.pack(0, 1, 1, payloads[:2])
    with pytest.raises(struct.error):
        layout.pack(0, 1, 1, [payloads[0][:-1], payloads[1], payloads[2]])


def test_senders_have_their_own_headers() -> None:
    layout = FixedFrames(D, STATE)
    msgs = _state_messages(1234, [0.1] * 6, [1.0] * 6, [2.0] * 8, 3)
    _pymavlink_bytes(msgs, 0)
    payloads = _wire_payloads(msgs)
    for system, component in ((1, 1), (3, 7), (1, 1)):
        assert layout.pack(255, system, component, payloads) == _pymavlink_bytes(
            msgs, 255, system, component
        )
