"""Compiled (numba) byte work of the sitl link's two datagrams, in lockstep and real time.

Every control step on the sitl profile reads one state-frame datagram (ATTITUDE,
LOCAL_POSITION_NED, FFB_ACTUATOR_STATE: unsigned MAVLink 2, payloads whole or with
their trailing zeros dropped) and writes one HIL_ACTUATOR_CONTROLS. Both are plain
byte work: the frames' headers checked, the CRC-16/MCRF4XX (MAVLink's X.25 CRC, seeded
0xFFFF, with each message's CRC extra byte) computed, little-endian fields read and
written. :func:`parse_state_frame` and :func:`pack_actuator_controls` do it in one
call each, on ``numpy.uint8`` buffers; the link
(:class:`companion.runtime.link.MavlinkLink`) takes the general path (pymavlink,
:class:`mavlink_defs.fastdecode.FastDecoder`) for anything they refuse, which gives the
same messages and bytes.

Frame layout (MAVLink 2, unsigned): ``0xFD``, payload length, incompat flags (0),
compat flags, sequence, system, component, message id (24 bits, little-endian),
payload, CRC (little-endian) of every byte after the magic and then the CRC extra.

This module imports numba; ``cache=True`` keeps the compiled code in ``__pycache__``.
"""

from __future__ import annotations

import numba
import numpy as np

from mavlink_defs.framing import HEADER_LEN, MAGIC_V2, crc_byte, crc_mcrf4xx

#: The state frame's messages: ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE (ids, payload
#: lengths in bytes, CRC extras are the dialect's: :func:`frame_plan`).
STATE_FRAME_SIZE = (HEADER_LEN + 28 + 2) * 2 + HEADER_LEN + 43 + 2
#: HIL_ACTUATOR_CONTROLS: payload length, datagram length.
HIL_PAYLOAD_LEN = 81
HIL_FRAME_SIZE = HEADER_LEN + HIL_PAYLOAD_LEN + 2
#: ``mode`` of every command: MAV_MODE_FLAG_SAFETY_ARMED.
SAFETY_ARMED = 128
#: :func:`parse_state_frame`'s refusals (a count of actuator values >= 0 otherwise).
NOT_THE_LAYOUT, INCONSISTENT, NOT_THE_VEHICLE = -1, -2, -3
FLOAT32_MAX = float(np.finfo(np.float32).max)


@numba.njit(cache=True)
def _u32(data, i):  # pragma: no cover - compiled
    return (
        np.int64(data[i])
        | (np.int64(data[i + 1]) << 8)
        | (np.int64(data[i + 2]) << 16)
        | (np.int64(data[i + 3]) << 24)
    )


@numba.njit(cache=True)
def _payload_u32(data, start, length, j):  # pragma: no cover - compiled
    """The little-endian uint32 at byte ``j`` of the payload at ``data[start:start + length]``,
    whose bytes past ``length`` are zero (MAVLink 2 drops a payload's trailing zeros)."""
    if j + 4 <= length:
        return _u32(data, start + j)
    v = np.int64(0)
    for i in range(4):
        if j + i < length:
            v |= np.int64(data[start + j + i]) << (8 * i)
    return v


@numba.njit(cache=True)
def _payload_f32(data, start, length, j, bits, value):  # pragma: no cover - compiled
    """The little-endian float32 at byte ``j`` of a payload (as :func:`_payload_u32`) as a
    float64 (``bits`` a uint32 array of one element, ``value`` a float32 view of the same
    memory)."""
    bits[0] = np.uint32(_payload_u32(data, start, length, j))
    return np.float64(value[0])


@numba.njit(cache=True)
def _frame_ok(data, at, msg_id, length, extra):  # pragma: no cover - compiled
    """Whether ``data[at:]`` starts with a whole unsigned frame of ``msg_id`` and ``length``
    payload bytes with a correct CRC (``extra``: the message's CRC extra)."""
    if (
        data[at] != MAGIC_V2
        or data[at + 1] != length
        or data[at + 2] != 0
        or (np.int64(data[at + 7]) | (np.int64(data[at + 8]) << 8)) != (msg_id & 0xFFFF)
        or data[at + 9] != (msg_id >> 16)
    ):
        return False
    end = at + HEADER_LEN + length
    crc = crc_byte(extra, crc_mcrf4xx(data, at + 1, end, 0xFFFF))
    return crc == (np.int64(data[end]) | (np.int64(data[end + 1]) << 8))


@numba.njit(cache=True)
def parse_state_frame(data, plan, vehicle, bits, value, x):  # pragma: no cover - compiled
    """One state-frame datagram into the paper's frames (earth NWU, body FLU).

    ``data`` the datagram (uint8); ``plan`` (9, int64) the ids, payload lengths and CRC
    extras of ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE (:func:`frame_plan`);
    ``vehicle`` ``(system, component, our component)``: every frame must come from that
    system, from that component (0: any) and not from ours (an echo);
    ``bits``/``value`` a uint32 scratch and its float32 view. Written: ``x`` (20): roll,
    pitch, yaw (rad), body rates (rad/s), position (m), velocity (m/s), each ``(x, -y, -z)``
    of the NED/FRD fields (:func:`mavlink_defs.frames.flip_axes`), then the actuator values
    (FFB_ACTUATOR_STATE's ``values``, all 8).

    A payload MAVLink 2 truncated (its trailing zero bytes dropped, at least one byte
    left: a zero ``flags``, a zero ``yawspeed`` or ``vz``) is read with those bytes zero,
    as pymavlink reads it.

    Returns ``(count, time_usec)``: the actuator count clamped to 0..8 and the frame's
    time (us); or count :data:`NOT_THE_LAYOUT` (not exactly these three whole frames with
    correct CRCs), :data:`NOT_THE_VEHICLE` (a frame from another sender) or
    :data:`INCONSISTENT` (the three time stamps differ).
    """
    size = data.shape[0]
    if size < 3 * (HEADER_LEN + 3) or size > STATE_FRAME_SIZE:
        return NOT_THE_LAYOUT, 0
    starts = np.empty(3, np.int64)
    lengths = np.empty(3, np.int64)
    at = 0
    for k in range(3):
        if at + HEADER_LEN + 3 > size:
            return NOT_THE_LAYOUT, 0
        length = int(data[at + 1])
        if length < 1 or length > plan[3 + k] or at + HEADER_LEN + length + 2 > size:
            return NOT_THE_LAYOUT, 0
        if not _frame_ok(data, at, plan[k], length, plan[6 + k]):
            return NOT_THE_LAYOUT, 0
        starts[k] = at + HEADER_LEN
        lengths[k] = length
        at += HEADER_LEN + length + 2
    if at != size:
        return NOT_THE_LAYOUT, 0
    for k in range(3):
        head = starts[k] - HEADER_LEN
        system, component = np.int64(data[head + 5]), np.int64(data[head + 6])
        if (
            system != vehicle[0]
            or component == vehicle[2]
            or (vehicle[1] != 0 and component != vehicle[1])
        ):
            return NOT_THE_VEHICLE, 0
    a, a_len = starts[0], lengths[0]
    p, p_len = starts[1], lengths[1]
    s, s_len = starts[2], lengths[2]
    high = _payload_u32(data, s, s_len, 4)
    if high & 0x80000000:
        return NOT_THE_LAYOUT, 0  # beyond int64 us (never a plant's): the general path
    t_us = _payload_u32(data, s, s_len, 0) | (high << 32)
    t_ms = t_us // 1000
    if _payload_u32(data, a, a_len, 0) != t_ms or _payload_u32(data, p, p_len, 0) != t_ms:
        return INCONSISTENT, t_us
    for j in range(6):
        att = _payload_f32(data, a, a_len, 4 + 4 * j, bits, value)
        pos = _payload_f32(data, p, p_len, 4 + 4 * j, bits, value)
        x[j] = att if j % 3 == 0 else -att
        x[6 + j] = pos if j % 3 == 0 else -pos
    for j in range(8):
        x[12 + j] = _payload_f32(data, s, s_len, 8 + 4 * j, bits, value)
    count = _payload_u32(data, s, s_len, 8 + 32 + 1) & 0xFF
    return min(count, 8), t_us


@numba.njit(cache=True)
def pack_actuator_controls(buf, seq, system, component, msg_id, extra, time_usec, controls, bits, value):  # fmt: skip  # pragma: no cover - compiled
    """HIL_ACTUATOR_CONTROLS answering ``time_usec`` (us) into ``buf`` (uint8, at least
    :data:`HIL_FRAME_SIZE`): ``controls`` (at most 16, normalised; the rest 0), flags 0,
    mode :data:`SAFETY_ARMED`; sequence ``seq`` from ``system``/``component``.

    The bytes of pymavlink's ``hil_actuator_controls_send`` on an unsigned MAVLink 2 link
    (each control rounded to float32 to nearest; ``extra`` the message's CRC extra).
    Returns the frame's length, or 0 (nothing
    to use) when a control is too large for a float32 or there are more than 16.
    """
    n = controls.shape[0]
    if n > 16:
        return 0
    buf[0] = MAGIC_V2
    buf[1] = HIL_PAYLOAD_LEN
    buf[2] = 0
    buf[3] = 0
    buf[4] = seq
    buf[5] = system
    buf[6] = component
    buf[7] = msg_id & 0xFF
    buf[8] = (msg_id >> 8) & 0xFF
    buf[9] = msg_id >> 16
    for i in range(8):
        buf[HEADER_LEN + i] = (time_usec >> (8 * i)) & 0xFF
        buf[HEADER_LEN + 8 + i] = 0  # flags
    for j in range(16):
        c = controls[j] if j < n else 0.0
        value[0] = np.float32(c)
        if np.isinf(value[0]) and not np.isinf(c):
            return 0  # struct's "f" refuses it: the general path raises as it does
        b = np.int64(bits[0])
        at = HEADER_LEN + 16 + 4 * j
        for i in range(4):
            buf[at + i] = (b >> (8 * i)) & 0xFF
    end = HEADER_LEN + HIL_PAYLOAD_LEN
    buf[end - 1] = SAFETY_ARMED
    crc = crc_byte(extra, crc_mcrf4xx(buf, 1, end, 0xFFFF))
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return HIL_FRAME_SIZE


def scratch_float32() -> tuple[np.ndarray, np.ndarray]:
    """A uint32 scratch of one element and its float32 view (the kernels' bit casts)."""
    bits = np.zeros(1, dtype=np.uint32)
    return bits, bits.view(np.float32)


def frame_plan(dialect, names) -> np.ndarray:
    """The ids, payload lengths and CRC extras of the messages ``names`` (int64, in that
    order: ids, then lengths, then extras), from the pymavlink ``dialect`` module."""
    classes = [getattr(dialect, f"MAVLink_{name.lower()}_message") for name in names]
    return np.array(
        [c.id for c in classes]
        + [c.unpacker.size for c in classes]
        + [c.crc_extra for c in classes],
        dtype=np.int64,
    )
