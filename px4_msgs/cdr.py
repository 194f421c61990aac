"""One generic CDR codec (XCDR1, little-endian) for the flat PX4 messages.

Encoding of a sample (OMG DDS-XTypes XCDR version 1, as rmw_zenoh and PX4's
Zenoh bridge use it):

* a 4-byte encapsulation header ``00 01 00 00`` (CDR, little-endian, no options);
* the fields in ``.msg`` order, each primitive aligned to its own size (at most 8)
  counted from the first byte after the header; ``bool`` is one byte; a fixed
  array ``T[n]`` is ``n`` consecutive ``T`` aligned like one ``T``.

:class:`Codec` derives the layout (one :class:`struct.Struct` with explicit pad
bytes) from a :class:`~px4_msgs.definitions.MessageDefinition`, so each layout is
written once, by the definition. Decoding checks the header, trims what follows
the type's size (PX4 pads the samples it sends) and refuses a payload too short;
encoding writes no trailing padding, so a sample is never longer than PX4's uORB
struct plus the 4-byte header (:attr:`Codec.uorb_size`), the most PX4 accepts.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from functools import cache
from typing import Any

from px4_msgs.definitions import PRIMITIVES, MessageDefinition, definition

#: The encapsulation header of a little-endian CDR sample.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
HEADER_SIZE = len(CDR_LE_HEADER)


class CdrError(ValueError):
    """A sample that cannot be encoded or decoded (the message names the type and the problem)."""


def _align(offset: int, alignment: int) -> int:
    return (offset + alignment - 1) // alignment * alignment


def uorb_struct_size(defn: MessageDefinition) -> int:
    """The size (bytes) of PX4's generated C struct of ``defn``.

    PX4's uORB generator orders the fields by the size of their element type,
    largest first (stable), and pads the struct to its largest alignment.
    """
    fields = sorted(defn.fields, key=lambda f: PRIMITIVES[f.type][1], reverse=True)
    offset = 0
    widest = 1
    for f in fields:
        size = PRIMITIVES[f.type][1]
        widest = max(widest, size)
        offset = _align(offset, size) + size * f.count
    return _align(offset, widest)


class Codec:
    """Encoder and decoder of one message type; see the module docstring.

    Values are a mapping of field name to value: a number (``bool`` for bool
    fields) for a scalar, a sequence of ``n`` numbers for ``T[n]``. Missing fields
    encode as zero (``False``), as a zero-initialised uORB struct would.
    """

    def __init__(self, defn: MessageDefinition) -> None:
        self.definition = defn
        fmt = ["<"]
        offset = 0
        for f in defn.fields:
            code, size = PRIMITIVES[f.type]
            aligned = _align(offset, size)
            if aligned > offset:
                fmt.append(f"{aligned - offset}x")
            fmt.append(code * f.count)
            offset = aligned + size * f.count
        #: the sample's body (after the header) without trailing padding, bytes
        self.size = offset
        self.struct = struct.Struct("".join(fmt))
        assert self.struct.size == offset
        #: PX4's C struct size; PX4 refuses samples longer than this + the header
        self.uorb_size = uorb_struct_size(defn)
        self._names = tuple(f.name for f in defn.fields)
        self._fields = {f.name: f for f in defn.fields}
        self._zero = {
            f.name: (
                (False if f.type == "bool" else 0)
                if f.length is None
                else ((False if f.type == "bool" else 0),) * f.length
            )
            for f in defn.fields
        }

    @property
    def name(self) -> str:
        return self.definition.name

    # -- encode -----------------------------------------------------------------------------
    def encode(self, values: Mapping[str, Any] | None = None, **more: Any) -> bytes:
        """The CDR sample (header included) of ``values`` (and keyword values).

        Raises:
            CdrError: an unknown field, an array of the wrong length, a value of the
                wrong kind or out of the field type's range (the message names the field).
        """
        given = dict(values or {})
        given.update(more)
        unknown = [k for k in given if k not in self._fields]
        if unknown:
            raise CdrError(
                f"{self.name}: unknown field {unknown[0]!r} (fields: {', '.join(self._names)})"
            )
        flat: list[Any] = []
        for name in self._names:
            f = self._fields[name]
            v = given.get(name, self._zero[name])
            if f.length is None:
                flat.append(v)
                continue
            try:
                n = len(v)
            except TypeError:
                raise CdrError(
                    f"{self.name}.{name}: expected {f.length} values ({f.type}[{f.length}]), "
                    f"got {type(v).__name__}"
                ) from None
            if n != f.length:
                raise CdrError(
                    f"{self.name}.{name}: expected {f.length} values ({f.type}[{f.length}]), got {n}"
                )
            flat.extend(v)
        try:
            return CDR_LE_HEADER + self.struct.pack(*flat)
        except struct.error:
            raise CdrError(self._which_value_fails(given)) from None

    def _which_value_fails(self, given: Mapping[str, Any]) -> str:
        for name in self._names:
            f = self._fields[name]
            code = PRIMITIVES[f.type][0]
            v = given.get(name, self._zero[name])
            for item in v if f.length is not None else (v,):
                try:
                    struct.pack("<" + code, item)
                except struct.error as exc:
                    return f"{self.name}.{name}: {item!r} is not a {f.type} ({exc})"
        return f"{self.name}: values do not pack"  # pragma: no cover - struct agreed per field

    # -- decode -----------------------------------------------------------------------------
    def decode(self, payload: bytes | bytearray | memoryview) -> dict[str, Any]:
        """The field values of one CDR sample (arrays as tuples).

        Bytes after the type's size are padding and ignored.

        Raises:
            CdrError: a header other than little-endian CDR, or a payload shorter than
                the header plus the type's size (the message says by how much).
        """
        data = bytes(payload)
        if len(data) < HEADER_SIZE or data[:HEADER_SIZE] != CDR_LE_HEADER:
            head = data[:HEADER_SIZE].hex(" ") or "nothing"
            raise CdrError(
                f"{self.name}: not a little-endian CDR sample (header {head}, expected 00 01 00 00)"
            )
        body = len(data) - HEADER_SIZE
        if body < self.size:
            raise CdrError(
                f"{self.name}: sample of {body} bytes after the header is shorter than the "
                f"type's {self.size} bytes"
            )
        flat = self.struct.unpack_from(data, HEADER_SIZE)
        out: dict[str, Any] = {}
        i = 0
        for f in self.definition.fields:
            if f.length is None:
                out[f.name] = flat[i]
                i += 1
            else:
                out[f.name] = flat[i : i + f.length]
                i += f.length
        return out


@cache
def codec(name: str) -> Codec:
    """The :class:`Codec` of the bundled message ``name`` (cached)."""
    return Codec(definition(name))
