"""Fast packing of unsigned MAVLink 2 frames, byte-identical to pymavlink's ``msg.pack(mav)``.

pymavlink builds a message object, a header object and a CRC object per frame;
the plant sends three frames per control step. :func:`pack_v2` makes the same
bytes from a payload: trailing zero bytes dropped (MAVLink 2 truncation, at
least one byte kept), the header with the sender's sequence number and ids,
the CRC-16/MCRF4XX over header and payload plus the message's CRC extra.
Signed frames are not made here (the caller uses pymavlink for them).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from types import ModuleType

from fastcrc import crc16

#: MAVLink 2 header: magic, payload length, incompat flags, compat flags, seq,
#: system, component, message id (low 16 bits, high 8 bits).
V2_HEADER = struct.Struct("<BBBBBBBHB")
MAGIC_V2 = 0xFD
_crc = crc16.mcrf4xx


@dataclass(frozen=True)
class MessageCodec:
    """What packing one message type needs: id, CRC extra byte, payload struct (wire order)."""

    msg_id: int
    crc_extra: bytes
    payload: struct.Struct

    @classmethod
    def of(cls, dialect: ModuleType, name: str) -> MessageCodec:
        """The codec of message ``name`` (e.g. ``"ATTITUDE"``) in ``dialect``."""
        mcls = getattr(dialect, f"MAVLink_{name.lower()}_message", None)
        if mcls is None:
            raise ValueError(f"no message {name} in the dialect")
        return cls(mcls.id, bytes((mcls.crc_extra,)), mcls.unpacker)


def pack_v2(codec: MessageCodec, payload: bytes, seq: int, system: int, component: int) -> bytes:
    """One unsigned MAVLink 2 frame of ``payload`` (``codec.payload.pack(...)``, wire order)."""
    body = payload.rstrip(b"\x00") or payload[:1]
    msg_id = codec.msg_id
    head = V2_HEADER.pack(
        MAGIC_V2, len(body), 0, 0, seq, system, component, msg_id & 0xFFFF, msg_id >> 16
    )
    frame = head + body
    crc = _crc(codec.crc_extra, _crc(frame[1:]))
    return frame + crc.to_bytes(2, "little")


__all__ = ["MAGIC_V2", "V2_HEADER", "MessageCodec", "pack_v2"]
