"""Fast decoding of the state-frame messages: the same message objects as pymavlink, cheaper.

pymavlink parses byte by byte through several layers (``parse_char``, the
legacy state machine, ``decode``); for the three small messages of a state
frame that costs more per control step than the control law's arithmetic.
:class:`FastDecoder` decodes the leading frames of a datagram directly when
each is an unsigned MAVLink 2 frame of one of the chosen types with a correct
CRC, and builds the message exactly as ``MAVLink.decode`` does (same class,
fields, ``_header``, ``_msgbuf``, ``_payload``, ``_crc``). It stops at the
first frame it does not take (another type, a signed or MAVLink 1 frame, bad
CRC, truncation, junk) and leaves the rest to pymavlink, so every byte it does
not decode goes the usual way and yields the usual messages or BAD_DATA.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from types import ModuleType
from typing import Any

from mavlink_defs.fastencode import MAGIC_V2, V2_HEADER

_HEADER_LEN = V2_HEADER.size
#: header + CRC: the smallest frame (an empty payload never occurs: MAVLink 2 keeps one byte).
_MIN_FRAME = _HEADER_LEN + 2


class FastDecoder:
    """Decodes unsigned MAVLink 2 frames of ``names`` (message names, e.g. ``"ATTITUDE"``).

    Only messages without char fields are accepted (their strings would need
    pymavlink's terminator handling); a name of another kind raises ValueError.
    """

    def __init__(self, dialect: ModuleType, names: Iterable[str]) -> None:
        from fastcrc import crc16  # pymavlink's own fast CRC (CRC-16/MCRF4XX)

        self._crc = crc16.mcrf4xx
        self._header_cls = dialect.MAVLink_header
        self._types: dict[int, tuple[Any, bytes, struct.Struct, list[tuple[int, int]] | None]] = {}
        for name in names:
            cls = getattr(dialect, f"MAVLink_{name.lower()}_message", None)
            if cls is None:
                raise ValueError(f"no message {name} in the dialect")
            if "s" in cls.unpacker.format or "c" in cls.unpacker.format:
                raise ValueError(f"{name} has char fields: decode it with pymavlink")
            lengths = list(cls.lengths)
            plan: list[tuple[int, int]] | None = None  # None: the wire order is the field order
            if list(cls.orders) != list(range(len(cls.orders))) or any(n != 1 for n in lengths):
                plan = [(sum(lengths[:order]), lengths[order]) for order in cls.orders]
            self._types[cls.id] = (cls, bytes((cls.crc_extra,)), cls.unpacker, plan)

    def _take(self, data: bytes, i: int, n: int) -> tuple | None:
        """The frame at ``data[i:]`` if this decoder takes it: ``(end, msg_id, incompat,
        compat, plen, seq, system, component, crc, cls, values)``, else ``None``.

        ``values`` are the payload's numbers in wire order (``cls.unpacker``).
        """
        if n - i < _MIN_FRAME or data[i] != MAGIC_V2:
            return None
        _, plen, incompat, compat, seq, sysid, compid, id_lo, id_hi = V2_HEADER.unpack_from(data, i)
        end = i + _HEADER_LEN + plen + 2
        msg_id = id_lo | id_hi << 16
        kind = self._types.get(msg_id)
        if incompat != 0 or end > n or kind is None:
            return None
        cls, crc_extra, unpacker, _plan = kind
        crc16 = self._crc
        body = data[i + 1 : end - 2]
        crc = crc16(crc_extra, crc16(body))
        if crc != data[end - 2] | data[end - 1] << 8:
            return None
        payload = body[_HEADER_LEN - 1 :]
        size = unpacker.size
        if plen < size:  # MAVLink 2 drops trailing zero bytes
            payload += bytes(size - plen)
        values = unpacker.unpack(payload[:size])
        return end, msg_id, incompat, compat, plen, seq, sysid, compid, crc, cls, values

    def _fields(self, msg_id: int, values: tuple) -> tuple | list:
        """Wire-order ``values`` in the message's field order (arrays as lists)."""
        plan = self._types[msg_id][3]
        if plan is None:
            return values
        return [values[tip] if k == 1 else list(values[tip : tip + k]) for tip, k in plan]

    def split(self, data: bytes) -> tuple[list[Any], int]:
        """The messages decoded from the start of ``data`` and the number of bytes they used.

        ``data[used:]`` is for pymavlink (empty when every frame was decoded here).
        """
        out: list[Any] = []
        i, n = 0, len(data)
        header_cls = self._header_cls
        while n - i >= _MIN_FRAME:
            got = self._take(data, i, n)
            if got is None:
                break
            end, msg_id, incompat, compat, plen, seq, sysid, compid, crc, cls, values = got
            msg = cls(*self._fields(msg_id, values))
            msgbuf = bytearray(data[i:end])
            msg._signed = False
            msg._msgbuf = msgbuf
            msg._payload = msgbuf[6:-2]  # as pymavlink's decode slices it
            msg._crc = crc
            msg._header = header_cls(msg_id, incompat, compat, plen, seq, sysid, compid)
            out.append(msg)
            i = end
        return out, i

    def fields(self, data: bytes) -> list[tuple[int, int, int, tuple | list]] | None:
        """``(msg_id, system, component, field values)`` of each frame of ``data``, or ``None``.

        ``None`` unless :meth:`split` would decode every byte of ``data``. The values
        are those of ``split``'s messages in their field order (arrays as lists); no
        message object is built.
        """
        out = []
        i, n = 0, len(data)
        while i < n:
            got = self._take(data, i, n)
            if got is None:
                return None
            i, msg_id = got[0], got[1]
            out.append((msg_id, got[6], got[7], self._fields(msg_id, got[10])))
        return out


__all__ = ["FastDecoder"]
