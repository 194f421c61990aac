"""A datagram of whole, unsigned MAVLink 2 frames of fixed types, packed and parsed with one struct.

The lockstep link carries the same datagrams every control step: the plant's
state frame (ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE) and the
companion's HIL_ACTUATOR_CONTROLS. When no payload ends in a zero byte (so
MAVLink 2 truncates nothing), such a datagram has one fixed layout: header,
payload and CRC of each frame, one after the other. :class:`FixedFrames`
reads and writes that layout with a single :class:`struct.Struct` and checks
every frame (magic, length, flags, message id, CRC-16/MCRF4XX with the CRC
extra byte), which costs a fraction of decoding the frames one by one.

Anything else (another layout, a truncated payload, a signed or MAVLink 1
frame, a bad CRC, trailing bytes) is not this codec's: :meth:`FixedFrames.unpack`
returns ``None`` and :meth:`FixedFrames.pack` returns ``None``, and the caller
takes its general path (:class:`mavlink_defs.fastdecode.FastDecoder`,
:func:`mavlink_defs.fastencode.pack_v2`, pymavlink), which gives the same
messages and bytes.

The unpacked values are a flat tuple: for each frame its header (magic,
length, incompat flags, compat flags, sequence, system, component, message id
low 16 bits, high 8 bits), its payload in wire order (arrays flattened), its
CRC. :attr:`FixedFrames.payload_at` and :attr:`FixedFrames.sender_at` give where
each frame's payload and sender ids start in it.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Sequence
from types import ModuleType

from fastcrc import crc16

from mavlink_defs.fastencode import MAGIC_V2, V2_HEADER

_HEADER_FORMAT = V2_HEADER.format.lstrip("<")
_HEADER_LEN = V2_HEADER.size
_HEADER_FIELDS = 9
_crc = crc16.mcrf4xx
_CRC = struct.Struct("<H")


class FixedFrames:
    """The fixed layout of a datagram of unsigned MAVLink 2 frames of ``names``, in that order.

    Args:
        dialect: the pymavlink dialect module.
        names: message names (e.g. ``("ATTITUDE", "LOCAL_POSITION_NED")``); messages
            with char fields are refused (their payload is not a row of numbers).

    Raises:
        ValueError: a name not in the dialect, or a message with char fields.
    """

    def __init__(self, dialect: ModuleType, names: Sequence[str]) -> None:
        fmt = "<"
        index = 0
        self.names = tuple(names)
        self.payload_at: list[int] = []
        self.sender_at: list[int] = []
        self.payload_fields: list[int] = []
        check_at: list[int] = []  # magic, length, incompat, id low, id high of each frame
        expected: list[int] = []
        self._crc_plan: list[tuple[int, int, bytes, int]] = []  # (start, end, extra, value index)
        self._ids: list[int] = []
        self._sizes: list[int] = []
        #: per frame: its payload struct and CRC extra byte (packing)
        self._payload_plan: list[tuple[struct.Struct, bytes]] = []
        offset = 0
        for name in self.names:
            cls = getattr(dialect, f"MAVLink_{name.lower()}_message", None)
            if cls is None:
                raise ValueError(f"no message {name} in the dialect")
            payload = cls.unpacker.format.lstrip("<")
            if "s" in payload or "c" in payload:
                raise ValueError(f"{name} has char fields: not a fixed layout")
            size, nvalues = cls.unpacker.size, len(cls.unpacker.unpack(bytes(cls.unpacker.size)))
            fmt += _HEADER_FORMAT + payload + "H"
            self._ids.append(cls.id)
            self._sizes.append(size)
            check_at += [index, index + 1, index + 2, index + 7, index + 8]
            expected += [MAGIC_V2, size, 0, cls.id & 0xFFFF, cls.id >> 16]
            self.sender_at.append(index + 5)
            self.payload_at.append(index + _HEADER_FIELDS)
            self.payload_fields.append(nvalues)
            crc_value = index + _HEADER_FIELDS + nvalues
            end = offset + _HEADER_LEN + size
            extra = bytes((cls.crc_extra,))
            self._crc_plan.append((offset + 1, end, extra, crc_value))
            self._payload_plan.append((cls.unpacker, extra))
            index = crc_value + 1
            offset = end + 2
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self._checked = operator.itemgetter(*check_at)
        self._expected = tuple(expected)
        #: per frame and sequence number: the header bytes and their CRC, by (system, component)
        self._headers: dict[tuple[int, int], list[list[tuple[bytes, int]]]] = {}

    def unpack(self, data: bytes) -> tuple | None:
        """The values of ``data`` (layout in the module docstring), or ``None`` if ``data``
        is not exactly these frames, whole, unsigned, with correct CRCs."""
        if len(data) != self.size:
            return None
        v = self.struct.unpack(data)
        if self._checked(v) != self._expected:
            return None
        for start, end, extra, at in self._crc_plan:
            if _crc(extra, _crc(data[start:end])) != v[at]:
                return None
        return v

    def pack(
        self, seq: int, system: int, component: int, payloads: Sequence[Sequence[float | int]]
    ) -> bytes | None:
        """The datagram of one frame per payload (wire-order values), sequence numbers
        ``seq``, ``seq + 1``, ... (mod 256), or ``None`` if a payload would be truncated
        (it ends in a zero byte: :func:`mavlink_defs.fastencode.pack_v2` makes that frame).

        The bytes are those of :func:`~mavlink_defs.fastencode.pack_v2` frame by frame.

        Raises:
            ValueError: not one payload per message.
        """
        if len(payloads) != len(self.names):
            raise ValueError(
                f"{len(payloads)} payloads for the {len(self.names)} messages {self.names}"
            )
        headers = self._headers.get((system, component))
        if headers is None:
            headers = self._header_table(system, component)
        parts: list[bytes] = []
        k = seq
        for (payload_struct, extra), table, payload in zip(self._payload_plan, headers, payloads):
            body = payload_struct.pack(*payload)
            if not body[-1]:
                return None
            header, header_crc = table[k % 256]
            parts += (header, body, _CRC.pack(_crc(extra, _crc(body, header_crc))))
            k += 1
        return b"".join(parts)

    def _header_table(self, system: int, component: int) -> list[list[tuple[bytes, int]]]:
        """Each frame's header bytes for every sequence number, with the CRC of all but
        the magic byte (where a frame's CRC starts), for sender ``system``/``component``."""
        headers = self._headers[(system, component)] = []
        for msg_id, size in zip(self._ids, self._sizes):
            table = []
            for k in range(256):
                header = V2_HEADER.pack(
                    MAGIC_V2, size, 0, 0, k, system, component, msg_id & 0xFFFF, msg_id >> 16
                )
                table.append((header, _crc(header[1:])))
            headers.append(table)
        return headers


__all__ = ["FixedFrames"]
