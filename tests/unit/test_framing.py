"""The compiled MAVLink 2 framing against pymavlink (an independent implementation).

:class:`mavlink_defs.framing.FrameEncoder` must pack the bytes pymavlink's
``msg.pack(mav)`` packs, message after message (zero tails truncated, sequence
numbers wrapping, every integer and float type of the wire), and pymavlink must
parse them back to the values given; :class:`~mavlink_defs.framing.FrameReader`
must read pymavlink's frames to pymavlink's values and refuse anything that is
not one whole unsigned frame of its message with a correct CRC. The functions
run interpreted (``py_func``) to the same bytes as compiled.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_defs import framing, load_dialect
from mavlink_defs.framing import (
    NOT_THE_FRAME,
    OUT_OF_BOUNDS,
    READ,
    FrameEncoder,
    FrameReader,
    wire_values,
)

D = load_dialect()


def _plain(f):
    """The function's Python source, interpreted (``f`` itself under NUMBA_DISABLE_JIT=1)."""
    return getattr(f, "py_func", f)


#: messages covering every numeric wire type: u8/u16/u32/u64, i8 (none in these: see
#: below), i16, i32, float; with array fields
NAMES = ("GLOBAL_POSITION_INT", "SYS_STATUS", "HIL_ACTUATOR_CONTROLS", "SCALED_PRESSURE")

_RANGES = {
    "B": (0, 255),
    "b": (-128, 127),
    "H": (0, 65535),
    "h": (-32768, 32767),
    "I": (0, 2**32 - 1),
    "i": (-(2**31), 2**31 - 1),
    "Q": (0, 2**53),
    "q": (-(2**53), 2**53),
}


def _cls(name: str):
    return getattr(D, f"MAVLink_{name.lower()}_message")


def _identity_encoder(names, system=7, component=9) -> FrameEncoder:
    """An encoder whose source is the wire values of ``names`` in turn."""
    sources: dict[str, dict[str, object]] = {}
    k = 0
    for name in names:
        fields: dict[str, object] = {}
        for field, i, _ in wire_values(_cls(name)):
            if i == 0 and field in fields:  # pragma: no cover - names are unique
                raise AssertionError(field)
            if i == 0:
                length = dict(zip(_cls(name).ordered_fieldnames, _cls(name).array_lengths))[field]
                fields[field] = list(range(k, k + length)) if length else k
            k += 1
        sources[name] = fields
    return FrameEncoder(D, names, sources, k, system, component)  # type: ignore[arg-type]


def _value(char: str):
    if char == "f":
        return st.floats(width=32, allow_nan=False)
    if char == "d":
        return st.floats(allow_nan=False)
    lo, hi = _RANGES[char]
    return st.integers(lo, hi)


def _message_values(name: str):
    """Wire values of ``name`` (a list per wire scalar), often all zero (truncation)."""
    chars = [c for _, _, c in wire_values(_cls(name))]
    some = st.tuples(*[_value(c) for c in chars]).map(list)
    return st.one_of(
        some, st.just([0] * len(chars)), some.map(lambda v: v[:1] + [0] * (len(v) - 1))
    )


def _pymavlink(name: str, wire: list, mav) -> bytes:
    """pymavlink's frame of ``name`` with these wire values (given in its field order)."""
    cls = _cls(name)
    by_name: dict[str, list] = {}
    for (field, _i, _c), v in zip(wire_values(cls), wire):
        by_name.setdefault(field, []).append(v)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args = [by_name[f] if lengths[f] else by_name[f][0] for f in cls.fieldnames]
    return cls(*args).pack(mav)


@settings(max_examples=120, deadline=None)
@given(
    values=st.tuples(*[_message_values(n) for n in NAMES]),
    seq=st.integers(0, 255),
)
def test_encoder_packs_what_pymavlink_packs(values: tuple, seq: int) -> None:
    encoder = _identity_encoder(NAMES)
    source = np.array([float(v) for vs in values for v in vs])
    got = encoder.pack(source, seq)
    mav = D.MAVLink(None, 7, 9)
    mav.seq = seq
    expected = b""
    for name, wire in zip(NAMES, values):
        expected += _pymavlink(name, wire, mav)
        mav.seq = (mav.seq + 1) % 256
    assert got == expected
    parser = D.MAVLink(None, 0, 0)
    msgs = parser.parse_buffer(got)
    assert [m.get_type() for m in msgs] == list(NAMES)
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) for m in msgs] == [
        (7, 9, (seq + k) % 256) for k in range(len(NAMES))
    ]


def test_encoder_interpreted_gives_the_compiled_bytes() -> None:
    encoder = _identity_encoder(NAMES)
    rng = np.random.default_rng(3)
    for _ in range(20):
        source = np.zeros(encoder.size)
        k = 0
        for name in NAMES:
            for _f, _i, c in wire_values(_cls(name)):
                lo, hi = _RANGES.get(c, (-1e6, 1e6))
                source[k] = rng.uniform(-1e3, 1e3) if c in "fd" else float(rng.integers(lo, hi))
                k += 1
        compiled = np.zeros(encoder.max_bytes, np.uint8)
        plain = np.zeros(encoder.max_bytes, np.uint8)
        n = framing.encode_frames(compiled, source, encoder.plan, 200)
        assert _plain(framing.encode_frames)(plain, source, encoder.plan, 200) == n
        assert compiled[:n].tobytes() == plain[:n].tobytes()


def test_encoder_negates_and_refuses_what_the_wire_cannot_carry() -> None:
    sources = {"ATTITUDE": {"time_boot_ms": 0, "roll": 1, "pitch": ~2, "yaw": ~3,
                            "rollspeed": 4, "pitchspeed": 5, "yawspeed": 6}}  # fmt: skip
    enc = FrameEncoder(D, ("ATTITUDE",), sources, 7, 1, 1)
    mav = D.MAVLink(None, 1, 1)
    src = np.array([1000.0, 0.5, 0.25, -0.0, 1.0, 2.0, 3.0])
    assert enc.pack(src, 0) == D.MAVLink_attitude_message(1000, 0.5, -0.25, 0.0, 1, 2, 3).pack(mav)
    for bad, field in ((2.0**32, "time_boot_ms"), (-1.0, "time_boot_ms"), (0.5, "time_boot_ms")):
        with pytest.raises(ValueError, match=f"ATTITUDE.{field} = .* does not fit its wire type"):
            enc.pack(np.array([bad, 0, 0, 0, 0, 0, 0.0]), 0)
    with pytest.raises(ValueError, match="ATTITUDE.yawspeed = 1e[+]39 does not fit"):
        enc.pack(np.array([0, 0, 0, 0, 0, 0, 1e39]), 0)
    with pytest.raises(ValueError, match="no source for ATTITUDE.roll"):
        FrameEncoder(D, ("ATTITUDE",), {"ATTITUDE": {"time_boot_ms": 0}}, 7, 1, 1)
    with pytest.raises(ValueError, match="no message NOPE"):
        FrameEncoder(D, ("NOPE",), {}, 1, 1, 1)
    with pytest.raises(ValueError, match="not a row of numbers"):
        FrameReader(D, "STATUSTEXT", 1, 1)


def _hil(controls, stamp=4000, system=1, component=191, mode=128) -> bytes:
    c = list(controls) + [0.0] * (16 - len(controls))
    return D.MAVLink_hil_actuator_controls_message(stamp, c, mode, 5).pack(
        D.MAVLink(None, system, component)
    )


@settings(max_examples=150, deadline=None)
@given(
    controls=st.lists(
        st.floats(width=32, allow_nan=False, allow_infinity=False), min_size=16, max_size=16
    ),
    stamp=st.integers(0, 2**53),
    mode=st.sampled_from([0, 1, 128]),
)
def test_reader_reads_pymavlink_values(controls: list[float], stamp: int, mode: int) -> None:
    data = _hil(controls, stamp, mode=mode)
    reader = FrameReader(D, "HIL_ACTUATOR_CONTROLS", 1, 191)
    assert reader.read(data) == READ
    (msg,) = D.MAVLink(None, 0, 0).parse_buffer(data)
    at = reader.index("controls")
    assert reader.values[reader.index("time_usec")] == msg.time_usec
    assert reader.values[reader.index("flags")] == msg.flags == 5
    assert reader.values[reader.index("mode")] == msg.mode
    assert reader.values[at : at + 16].tolist() == list(msg.controls)
    assert reader.header.tolist() == [msg.get_seq(), 1, 191]
    assert _plain(framing.decode_frame)(data, reader.plan, reader.work.copy(), np.zeros(0)) == READ


def test_reader_bounds_and_refusals() -> None:
    reader = FrameReader(D, "HIL_ACTUATOR_CONTROLS", 1, 191)
    at = reader.index("controls")
    reader.lower[at], reader.upper[at] = 0.0, 1.0
    good = _hil([0.5])
    assert reader.read(good) == READ
    assert reader.read(_hil([1.5])) == OUT_OF_BOUNDS
    assert reader.read(_hil([math.nan])) == OUT_OF_BOUNDS
    assert reader.read(_hil([0.5, math.inf])) == OUT_OF_BOUNDS  # any finite by default
    assert reader.read(_hil([0.5], system=2)) == OUT_OF_BOUNDS
    assert reader.read(_hil([0.5], component=1)) == OUT_OF_BOUNDS
    bad_crc = good[:-1] + bytes([good[-1] ^ 1])
    heartbeat = D.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(D.MAVLink(None, 1, 191))
    signed = bytes([good[0], good[1], 1]) + good[3:]
    for data in (b"", good[:-1], good + b"\x00", good + good, bad_crc, heartbeat, signed,
                 bytes([0xFE]) + good[1:]):  # fmt: skip
        assert reader.read(data) == NOT_THE_FRAME, data


def test_reader_scales_a_field_into_an_array_on_read_only() -> None:
    reader = FrameReader(D, "HIL_ACTUATOR_CONTROLS", 1, 191)
    at = reader.index("controls")
    reader.upper[at] = 1.0
    out = np.full(3, -7.0)
    reader.scale_into("controls", [2.0, 0.1, -3.0], out)
    controls = [0.5, 0.3, 0.25]
    assert reader.read(_hil(controls)) == READ
    wire = [np.float32(c).item() for c in controls]  # float32 on the wire
    assert out.tolist() == [c * s for c, s in zip(wire, [2.0, 0.1, -3.0])]
    assert out.tolist() == [v * s for v, s in zip(reader.values[at : at + 3], [2.0, 0.1, -3.0])]
    assert reader.read(_hil([1.5, 9.0, 9.0])) == OUT_OF_BOUNDS  # then out is left alone
    assert out.tolist() == [1.0, 0.1 * np.float32(0.3).item(), -0.75]
    with pytest.raises(ValueError, match="float64 out of 3 entries"):
        reader.scale_into("controls", [1.0] * 3, np.zeros(2))
