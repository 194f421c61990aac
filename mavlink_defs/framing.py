"""Unsigned MAVLink 2 frames packed and read by compiled code, from plans made of the dialect.

The lockstep plant packs three messages and reads one command every control
step. The byte work (payload encoding, MAVLink 2 truncation of trailing zero
bytes, the header, the CRC-16/MCRF4XX over header and payload plus the
message's CRC extra byte) is plain loops over bytes, which numba compiles
(``@numba.njit``, cached on disk); the same functions run interpreted with
``NUMBA_DISABLE_JIT=1``. What to pack or read is data, made once from
pymavlink's generated dialect (each message's id, CRC extra, payload struct in
wire order):

* :class:`FrameEncoder`: a datagram of several messages whose wire values are
  taken from one float64 *source* array (each value an entry of the source,
  optionally negated): :meth:`FrameEncoder.pack` gives the bytes pymavlink's
  ``msg.pack(mav)`` gives message after message.
* :class:`FrameReader`: a datagram of exactly one frame of one message from one
  sender, with every wire value within per-value bounds: :meth:`FrameReader.read`
  decodes its values (wire order, float64) or says why the datagram is not that.

Signed frames and MAVLink 1 are not made or read here (the callers take
pymavlink's path for them). Numbers on the wire: integers (``B b H h I i Q q``)
must be whole and in their type's range, floats (``f``) within float32's range
(as ``struct.pack`` demands); a value that is not is refused with the message and
field named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import ModuleType

import numba
import numpy as np

#: MAVLink 2 magic byte, header length (magic to message id) and CRC length.
MAGIC_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
#: struct format character -> (type code of the compiled functions, size in bytes).
WIRE_TYPES = {
    "B": (1, 1),
    "b": (2, 1),
    "H": (3, 2),
    "h": (4, 2),
    "I": (5, 4),
    "i": (6, 4),
    "Q": (7, 8),
    "q": (8, 8),
    "f": (9, 4),
    "d": (10, 8),
}
#: :meth:`FrameReader.read` outcomes: the frame read, its values within the bounds and its
#: sender the expected one; the frame read, but a value outside its bounds or another sender;
#: not one whole unsigned MAVLink 2 frame of the message with a correct CRC.
READ, OUT_OF_BOUNDS, NOT_THE_FRAME = 0, 1, 2
#: The largest finite float64: bounds of +-this accept any finite value (and no NaN or inf).
FINITE = float(np.finfo(np.float64).max)
_F32_MAX = float(np.finfo(np.float32).max)


def wire_values(cls: type) -> list[tuple[str, int, str]]:
    """The scalars of message class ``cls``'s payload in wire order: (field name, index in
    the field (0 for a scalar field), struct format character).

    Raises:
        ValueError: a message with char fields (not a row of numbers).
    """
    fmt = cls.unpacker.format.lstrip("<")  # type: ignore[attr-defined]
    chars: list[str] = []
    count = ""
    for c in fmt:
        if c.isdigit():
            count += c
            continue
        if c not in WIRE_TYPES:
            raise ValueError(f"{cls.msgname} has {c!r} fields: not a row of numbers")  # type: ignore[attr-defined]
        chars += [c] * int(count or "1")
        count = ""
    out: list[tuple[str, int, str]] = []
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):  # type: ignore[attr-defined]
        out += [(name, i, "") for i in range(max(length, 1))]
    if len(out) != len(chars):  # pragma: no cover - pymavlink's generated classes agree
        raise ValueError(f"{cls.msgname}: fields and payload struct disagree")  # type: ignore[attr-defined]
    return [(name, i, c) for (name, i, _), c in zip(out, chars)]


def _message_class(dialect: ModuleType, name: str) -> type:
    cls = getattr(dialect, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        raise ValueError(f"no message {name} in the dialect")
    return cls  # type: ignore[no-any-return]


class FrameEncoder:
    """Packs a datagram of unsigned MAVLink 2 frames of ``names``, in that order, from one
    float64 source array.

    Args:
        dialect: the pymavlink dialect module.
        names: message names, e.g. ``("ATTITUDE", "LOCAL_POSITION_NED")``.
        sources: per message name, per field name the source index of the field's value
            (an array field: a sequence, one index per element); a negative entry
            ``~i`` (``-i - 1``) takes ``-source[i]``.
        size: entries of the source array.
        system, component: the sender's ids in every frame's header.

    Raises:
        ValueError: an unknown message, a message with char fields, a field without a
            source, or a source index outside ``size``.
    """

    def __init__(
        self,
        dialect: ModuleType,
        names: Sequence[str],
        sources: Mapping[str, Mapping[str, int | Sequence[int]]],
        size: int,
        system: int,
        component: int,
    ) -> None:
        plan: list[int] = [len(names), system, component]
        self._fields: list[str] = []  # per wire value, for error messages
        self.max_bytes = 0
        for name in names:
            cls = _message_class(dialect, name)
            values = wire_values(cls)
            plan += [cls.id, cls.crc_extra, cls.unpacker.size, len(values)]  # type: ignore[attr-defined]
            self.max_bytes += HEADER_LEN + cls.unpacker.size + CRC_LEN  # type: ignore[attr-defined]
            fields = sources.get(name, {})
            for field, i, char in values:
                if field not in fields:
                    raise ValueError(f"no source for {name}.{field}")
                src = fields[field]
                at = src if isinstance(src, int) else src[i]
                index = ~at if at < 0 else at
                if not 0 <= index < size:
                    raise ValueError(f"source {index} of {name}.{field} outside 0..{size - 1}")
                plan += [WIRE_TYPES[char][0], index, 1 if at < 0 else 0]
                self._fields.append(f"{name}.{field}" + (f"[{i}]" if char and i else ""))
        self.plan = np.array(plan, dtype=np.int64)
        self.size = size
        self._out = np.zeros(self.max_bytes, dtype=np.uint8)

    def pack(self, source: np.ndarray, seq: int) -> bytes:
        """The datagram of the frames with sequence numbers ``seq``, ``seq + 1``, ... (mod
        256), values from ``source`` (float64, at least :attr:`size` entries).

        Raises:
            ValueError: a value that its wire type cannot carry (naming the field).
        """
        n = encode_frames(self._out, source, self.plan, seq)
        if n < 0:
            raise ValueError(
                f"{self._fields[~n]} = {float(source[self.plan_source(~n)])!r} does not fit its wire type"
            )
        return self._out[:n].tobytes()

    def plan_source(self, value: int) -> int:
        """The source index of wire value number ``value`` (counting over all messages)."""
        at, seen = 3, 0
        while True:
            count = int(self.plan[at + 3])
            if value < seen + count:
                return int(self.plan[at + 4 + 3 * (value - seen) + 1])
            seen += count
            at += 4 + 3 * count


class FrameReader:
    """Reads a datagram of exactly one unsigned MAVLink 2 frame of message ``name``.

    :attr:`lower` and :attr:`upper` are the bounds of each wire value (float64, wire
    order; default: any finite value); :attr:`values` gets the values read (integers
    exact below 2**53).

    Args:
        dialect: the pymavlink dialect module.
        name: the message name, e.g. ``"HIL_ACTUATOR_CONTROLS"``.
        system, component: the sender whose frames are within bounds.

    Raises:
        ValueError: an unknown message, or a message with char fields.
    """

    def __init__(self, dialect: ModuleType, name: str, system: int, component: int) -> None:
        cls = _message_class(dialect, name)
        values = wire_values(cls)
        self.name = name
        self.fields = [(field, i) for field, i, _ in values]
        self.plan = np.array(
            [cls.id, cls.crc_extra, cls.unpacker.size, len(values), system, component, 0, 0]  # type: ignore[attr-defined]
            + [WIRE_TYPES[c][0] for _, _, c in values],
            dtype=np.int64,
        )
        n = len(values)
        #: rows: the lower bounds, the upper bounds, the values read and after them the
        #: frame's sequence number, system and component, the scales of :meth:`scale_into`
        self.work = np.zeros((4, n + 3))
        self.work[0, :] = -FINITE
        self.work[1, :] = FINITE
        self.lower, self.upper = self.work[0, :n], self.work[1, :n]
        self.values = self.work[2, :n]
        #: the frame read: sequence number, system, component
        self.header = self.work[2, n:]
        self._out = np.zeros(0)

    def scale_into(self, field: str, scale: Sequence[float], out: np.ndarray) -> None:
        """On every :data:`READ`, also write the values of array field ``field`` times
        ``scale`` (one factor per element, float64) into ``out`` (float64, as many
        entries as ``scale``, from the field's first element on)."""
        first = self.index(field)
        if len(out) != len(scale) or out.dtype != np.float64:
            raise ValueError(f"scale_into needs a float64 out of {len(scale)} entries")
        self.work[3, first : first + len(scale)] = scale
        self.plan[6], self.plan[7] = first, len(scale)
        self._out = out

    def index(self, field: str, i: int = 0) -> int:
        """Where value ``field[i]`` sits in :attr:`values` (and the bounds)."""
        return self.fields.index((field, i))

    def read(self, data: bytes) -> int:
        """:data:`READ` (values in :attr:`values`), :data:`OUT_OF_BOUNDS` (a value outside
        its bounds, NaN included, or another sender than the reader's; values and
        :attr:`header` read) or :data:`NOT_THE_FRAME` (anything else: another message, a
        signed frame, a bad CRC, a frame cut short, trailing bytes). A payload truncated
        by MAVLink 2 (trailing zero bytes dropped) reads as the whole one."""
        return decode_frame(data, self.plan, self.work, self._out)  # type: ignore[no-any-return]


@numba.njit(cache=True)
def crc_byte(b: int, crc: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 accumulation) of one more byte ``b`` after ``crc``
    (a message's CRC extra is the last byte of its frame's CRC)."""
    tmp = (int(b) ^ (crc & 0xFF)) & 0xFF  # an int: no uint8 wrap-around interpreted
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@numba.njit(cache=True)
def crc_mcrf4xx(buf: np.ndarray | bytes, start: int, end: int, crc: int) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 accumulation) of ``buf[start:end]`` from ``crc``."""
    for i in range(start, end):
        crc = crc_byte(buf[i], crc)
    return crc


@numba.njit(cache=True)
def _type_size(code: int) -> int:
    if code <= 2:
        return 1
    if code <= 4:
        return 2
    if code <= 6 or code == 9:
        return 4
    return 8


@numba.njit(cache=True)
def _int_range(code: int) -> tuple[float, float]:
    """The range ``[low, high)`` of integer type ``code`` as float64 (exact: powers of two)."""
    bits = 8.0 * _type_size(code)
    if code % 2 == 1:  # unsigned
        return 0.0, 2.0**bits
    return -(2.0 ** (bits - 1.0)), 2.0 ** (bits - 1.0)


@numba.njit(cache=True)
def encode_frames(out: np.ndarray, source: np.ndarray, plan: np.ndarray, seq: int) -> int:
    """Pack the frames of ``plan`` (:class:`FrameEncoder`) into ``out`` (uint8, large
    enough for every frame whole); returns the bytes written, or ``-1 - v`` when wire
    value ``v`` does not fit its type (nothing else is meaningful in ``out`` then)."""
    f32 = np.zeros(1, dtype=np.float32)
    f32_bits = f32.view(np.uint32)
    f64 = np.zeros(1, dtype=np.float64)
    f64_bits = f64.view(np.uint64)
    n_messages, system, component = plan[0], plan[1], plan[2]
    at = 3
    pos = 0
    value = 0
    for m in range(n_messages):
        msg_id, crc_extra, size, count = plan[at], plan[at + 1], plan[at + 2], plan[at + 3]
        at += 4
        p = pos + HEADER_LEN  # the payload, written whole, then truncated
        for _k in range(count):
            code, index, negate = plan[at], plan[at + 1], plan[at + 2]
            at += 3
            v = source[index]
            if negate:
                v = -v
            width = _type_size(code)
            if code == 9:
                if math.isfinite(v) and abs(v) > _F32_MAX and np.isinf(np.float32(v)):
                    return -1 - value
                f32[0] = v
                bits = np.uint64(f32_bits[0])
                for b in range(4):
                    out[p + b] = (bits >> np.uint64(8 * b)) & np.uint64(0xFF)
            elif code == 10:
                f64[0] = v
                bits = f64_bits[0]
                for b in range(8):
                    out[p + b] = (bits >> np.uint64(8 * b)) & np.uint64(0xFF)
            else:
                lo, hi = _int_range(code)
                if not (lo <= v < hi) or math.floor(v) != v:
                    return -1 - value
                if code == 7 and v >= 9223372036854775808.0:
                    u = np.uint64(v)
                else:
                    u = np.uint64(np.int64(v))  # two's complement of a negative value
                for b in range(width):
                    out[p + b] = (u >> np.uint64(8 * b)) & np.uint64(0xFF)
            p += width
            value += 1
        plen = size
        while plen > 1 and out[pos + HEADER_LEN + plen - 1] == 0:  # MAVLink 2 truncation
            plen -= 1
        out[pos] = MAGIC_V2
        out[pos + 1] = plen
        out[pos + 2] = 0
        out[pos + 3] = 0
        out[pos + 4] = (seq + m) % 256
        out[pos + 5] = system
        out[pos + 6] = component
        out[pos + 7] = msg_id & 0xFF
        out[pos + 8] = (msg_id >> 8) & 0xFF
        out[pos + 9] = (msg_id >> 16) & 0xFF
        end = pos + HEADER_LEN + plen
        crc = crc_byte(crc_extra, crc_mcrf4xx(out, pos + 1, end, 0xFFFF))
        out[end] = crc & 0xFF
        out[end + 1] = crc >> 8
        pos = end + CRC_LEN
    return pos


@numba.njit(cache=True)
def decode_frame(data: bytes, plan: np.ndarray, work: np.ndarray, out: np.ndarray) -> int:
    """Read ``data`` as one frame of ``plan``'s message (:class:`FrameReader`): its wire
    values into ``work[2]``, after them its sequence number, system and component, and on
    :data:`READ` the scaled values of :meth:`FrameReader.scale_into` into ``out``;
    returns :data:`READ`, :data:`OUT_OF_BOUNDS` or :data:`NOT_THE_FRAME`."""
    n = len(data)
    msg_id, crc_extra, size, count = plan[0], plan[1], plan[2], plan[3]
    system, component = plan[4], plan[5]
    lower, upper, values = work[0], work[1], work[2]
    if n < HEADER_LEN + 1 + CRC_LEN or data[0] != MAGIC_V2 or data[2] != 0:
        return NOT_THE_FRAME
    plen = np.int64(data[1])
    if plen > size or n != HEADER_LEN + plen + CRC_LEN:
        return NOT_THE_FRAME
    if np.int64(data[7]) | np.int64(data[8]) << 8 | np.int64(data[9]) << 16 != msg_id:
        return NOT_THE_FRAME
    crc = crc_byte(crc_extra, crc_mcrf4xx(data, 1, int(HEADER_LEN + plen), 0xFFFF))
    if crc != (np.int64(data[n - 2]) | np.int64(data[n - 1]) << 8):
        return NOT_THE_FRAME
    values[count], values[count + 1], values[count + 2] = data[4], data[5], data[6]
    f32 = np.zeros(1, dtype=np.float32)
    f32_bits = f32.view(np.uint32)
    f64 = np.zeros(1, dtype=np.float64)
    f64_bits = f64.view(np.uint64)
    inside = data[5] == system and data[6] == component
    p = 0
    for k in range(count):
        code = plan[8 + k]
        width = _type_size(code)
        u = np.uint64(0)
        for b in range(width):  # the truncated tail reads as zeros
            if p + b < plen:
                u |= np.uint64(data[HEADER_LEN + p + b]) << np.uint64(8 * b)
        p += width
        if code == 9:
            f32_bits[0] = np.uint32(u)
            v = np.float64(f32[0])
        elif code == 10:
            f64_bits[0] = u
            v = f64[0]
        elif code == 1 or code == 3 or code == 5 or code == 7:
            v = np.float64(u)
        else:  # signed: sign-extend
            bits = 8 * width
            s = np.int64(u)
            if bits < 64 and s >= np.int64(1) << np.int64(bits - 1):
                s -= np.int64(1) << np.int64(bits)
            v = np.float64(s)
        values[k] = v
        inside = inside and lower[k] <= v <= upper[k]
    if not inside:
        return OUT_OF_BOUNDS
    first = plan[6]
    for k in range(plan[7]):
        out[k] = values[first + k] * work[3, first + k]
    return READ


__all__ = [
    "FINITE",
    "NOT_THE_FRAME",
    "OUT_OF_BOUNDS",
    "READ",
    "FrameEncoder",
    "FrameReader",
    "crc_byte",
    "crc_mcrf4xx",
    "decode_frame",
    "encode_frames",
    "wire_values",
]
