"""PX4 message definitions (``.msg`` files): parsed into fields and constants.

A ``.msg`` file lists, one a line, fields (``float32[4] q``) and constants
(``uint8 ARMING_STATE_ARMED = 2``) with ``#`` comments. This module reads the
subset PX4's flat uORB messages use: primitive types and fixed-size arrays of them.
Sequences (``T[]``, ``T[<=N]``), strings and nested message types are refused with
an error naming the file, the line and the construct, never skipped.

The parsed :class:`MessageDefinition` is the single source of every layout
(:mod:`px4_msgs.cdr`) and type hash (:mod:`px4_msgs.rihs01`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from importlib import resources

#: Primitive ``.msg`` types: (struct format character, size in bytes).
PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}

#: The ROS 2 package PX4's messages belong to (``px4_msgs/msg/<Name>``).
PACKAGE = "px4_msgs"

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_CONSTANT = re.compile(r"^([^\s=]+)\s+([^\s=]+)\s*=(.*)$")
_TYPE = re.compile(r"^(?P<base>[A-Za-z][A-Za-z0-9_/]*)(?:\[(?P<len>[^\]]*)\])?$")


class MessageDefinitionError(ValueError):
    """A ``.msg`` text that cannot be used (the message names the source, line and problem)."""


@dataclass(frozen=True)
class Field:
    """One field: ``name``, primitive ``type`` and ``length`` (``None``: a scalar; n: ``type[n]``)."""

    name: str
    type: str
    length: int | None = None

    @property
    def count(self) -> int:
        """Number of values: 1 for a scalar, the length of an array."""
        return 1 if self.length is None else self.length


@dataclass(frozen=True)
class Constant:
    """One constant: ``name``, primitive ``type`` and ``value``."""

    name: str
    type: str
    value: int | float | bool


@dataclass(frozen=True)
class MessageDefinition:
    """A parsed message: its name (``VehicleAttitude``), fields in order, constants."""

    name: str
    fields: tuple[Field, ...]
    constants: tuple[Constant, ...]

    @property
    def type_name(self) -> str:
        """The ROS 2 type name, ``px4_msgs/msg/<name>``."""
        return f"{PACKAGE}/msg/{self.name}"

    @property
    def dds_type_name(self) -> str:
        """The DDS type name in rmw_zenoh keys, ``px4_msgs::msg::dds_::<name>_``."""
        return f"{PACKAGE}::msg::dds_::{self.name}_"

    def constant(self, name: str) -> int | float | bool:
        """The value of constant ``name`` (KeyError naming it and the message)."""
        for c in self.constants:
            if c.name == name:
                return c.value
        raise KeyError(f"{self.name} has no constant {name!r}")

    def field(self, name: str) -> Field:
        """The field ``name`` (KeyError naming it and the message)."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.name} has no field {name!r}")


def _constant_value(type_: str, text: str, where: str) -> int | float | bool:
    text = text.strip()
    try:
        if type_ == "bool":
            if text.lower() in ("true", "1"):
                return True
            if text.lower() in ("false", "0"):
                return False
            raise ValueError(text)
        if type_.startswith("float"):
            return float(text)
        return int(text, 0)
    except ValueError:
        raise MessageDefinitionError(f"{where}: constant value {text!r} is not a {type_}") from None


def _strip_comment(line: str) -> str:
    return line.split("#", 1)[0].strip()


def parse_msg(text: str, name: str, source: str | None = None) -> MessageDefinition:
    """Parse the text of one ``.msg`` file into a :class:`MessageDefinition` named ``name``.

    Raises:
        MessageDefinitionError: naming ``source`` (default ``name``), the line number and
            the construct: an unknown or unsupported type, a sequence, a bad array
            length, a malformed line, a duplicate name, a message without fields.
    """
    src = source or name
    fields: list[Field] = []
    constants: list[Constant] = []
    seen: set[str] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw)
        if not line:
            continue
        where = f"{src}, line {number}"
        value: str | None = None
        const = _CONSTANT.match(line)
        if const is not None:
            line, value = f"{const.group(1)} {const.group(2)}", const.group(3)
        parts = line.split()
        if len(parts) != 2:
            raise MessageDefinitionError(f"{where}: expected '<type> <name>', got {raw.strip()!r}")
        type_text, field_name = parts
        m = _TYPE.match(type_text)
        if m is None:
            raise MessageDefinitionError(f"{where}: malformed type {type_text!r}")
        base, length_text = m.group("base"), m.group("len")
        if base in ("string", "wstring"):
            raise MessageDefinitionError(f"{where}: strings are not supported ({type_text})")
        if base not in PRIMITIVES:
            raise MessageDefinitionError(
                f"{where}: type {base!r} is not a primitive type (nested messages are not "
                f"supported; primitives: {', '.join(PRIMITIVES)})"
            )
        if not _NAME.match(field_name):
            raise MessageDefinitionError(f"{where}: malformed name {field_name!r}")
        if field_name in seen:
            raise MessageDefinitionError(f"{where}: {field_name!r} is defined twice")
        seen.add(field_name)
        if value is not None:
            if length_text is not None:
                raise MessageDefinitionError(f"{where}: an array cannot be a constant")
            constants.append(Constant(field_name, base, _constant_value(base, value, where)))
            continue
        length: int | None = None
        if length_text is not None:
            if not length_text.isdigit():
                raise MessageDefinitionError(
                    f"{where}: sequences are not supported ({type_text}); only fixed arrays T[n]"
                )
            length = int(length_text)
            if length < 1:
                raise MessageDefinitionError(f"{where}: array length must be at least 1")
        fields.append(Field(field_name, base, length))
    if not fields:
        raise MessageDefinitionError(f"{src}: the message has no fields")
    return MessageDefinition(name, tuple(fields), tuple(constants))


#: The messages of the PX4 Zenoh route, bundled as package data (``px4_msgs/msg/``).
BUNDLED = (
    "ActuatorMotors",
    "ActuatorServos",
    "OffboardControlMode",
    "VehicleAttitude",
    "VehicleCommand",
    "VehicleCommandAck",
    "VehicleLocalPosition",
    "VehicleStatus",
)


def bundled_text(name: str) -> str:
    """The text of the bundled ``<name>.msg`` (KeyError for a message not bundled)."""
    if name not in BUNDLED:
        raise KeyError(f"no bundled PX4 message {name!r} (bundled: {', '.join(BUNDLED)})")
    return resources.files("px4_msgs").joinpath("msg", f"{name}.msg").read_text(encoding="utf-8")


@cache
def definition(name: str) -> MessageDefinition:
    """The parsed bundled message ``name`` (cached)."""
    return parse_msg(bundled_text(name), name, f"px4_msgs/msg/{name}.msg")


#: Where the bundled definitions come from (their hashes identify a PX4 built from them).
DEFINITIONS_FROM = "PX4 main 92fa89d (after v1.17.0; reports 1.18.0 dev)"
