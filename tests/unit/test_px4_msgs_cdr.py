"""The PX4 message codecs against an independent CDR implementation (rosbags).

rosbags registers the same ``.msg`` files (its own parser) and serialises with its
own CDR code; every bundled message must give the same bytes both ways on
hypothesis-drawn values, and the RIHS01 hashes must agree with rosbags' too.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from px4_msgs import BUNDLED, CdrError, codec, definition, type_hash
from px4_msgs.cdr import CDR_LE_HEADER
from px4_msgs.definitions import (
    MessageDefinitionError,
    bundled_text,
    parse_msg,
)

_INT_RANGES = {
    "int8": (-(2**7), 2**7 - 1),
    "uint8": (0, 2**8 - 1),
    "byte": (0, 2**8 - 1),
    "char": (0, 2**8 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}
_NUMPY = {
    "bool": np.bool_,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


@pytest.fixture(scope="module")
def store():
    ts = get_typestore(Stores.EMPTY)
    types = {}
    for name in BUNDLED:
        types.update(get_types_from_msg(bundled_text(name), f"px4_msgs/msg/{name}"))
    ts.register(types)
    return ts


def _scalar(type_: str) -> st.SearchStrategy:
    if type_ == "bool":
        return st.booleans()
    if type_ == "float32":
        # every float32 (NaN excluded: NaN != NaN would hide nothing but complicates equality)
        return st.floats(width=32, allow_nan=False)
    if type_ == "float64":
        return st.floats(allow_nan=False)
    lo, hi = _INT_RANGES[type_]
    return st.integers(lo, hi)


def _values(name: str) -> st.SearchStrategy[dict]:
    parts = {}
    for f in definition(name).fields:
        s = _scalar(f.type)
        parts[f.name] = s if f.length is None else st.tuples(*([s] * f.length))
    return st.fixed_dictionaries(parts)


def _rosbags_message(store, name: str, values: dict):
    cls = store.types[f"px4_msgs/msg/{name}"]
    kwargs = {}
    for f in definition(name).fields:
        v = values[f.name]
        kwargs[f.name] = np.array(v, dtype=_NUMPY[f.type]) if f.length is not None else v
    return cls(**kwargs)


@pytest.mark.parametrize("name", BUNDLED)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_encode_equals_rosbags_byte_for_byte(store, name, data):
    values = data.draw(_values(name))
    ours = codec(name).encode(values)
    theirs = bytes(
        store.serialize_cdr(_rosbags_message(store, name, values), f"px4_msgs/msg/{name}")
    )
    assert ours == theirs


@pytest.mark.parametrize("name", BUNDLED)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_decode_of_rosbags_bytes_gives_the_values(store, name, data):
    values = data.draw(_values(name))
    theirs = bytes(
        store.serialize_cdr(_rosbags_message(store, name, values), f"px4_msgs/msg/{name}")
    )
    decoded = codec(name).decode(theirs)
    back = store.deserialize_cdr(theirs, f"px4_msgs/msg/{name}")
    for f in definition(name).fields:
        got = decoded[f.name]
        ref = getattr(back, f.name)
        if f.length is not None:
            assert list(got) == np.asarray(ref).tolist(), f.name
        else:
            assert got == (ref.item() if hasattr(ref, "item") else ref), f.name
        # and the values drawn (float32 exactly representable by construction)
        assert (list(got) if f.length else got) == (
            list(values[f.name]) if f.length else values[f.name]
        )


@pytest.mark.parametrize("name", BUNDLED)
def test_decode_tolerates_trailing_padding(name):
    c = codec(name)
    sample = c.encode({})
    assert c.decode(sample + b"\x00" * 37) == c.decode(sample)


@pytest.mark.parametrize("name", BUNDLED)
def test_rihs01_equals_rosbags(store, name):
    assert type_hash(definition(name)) == store.hash_rihs01(f"px4_msgs/msg/{name}")


@pytest.mark.parametrize(
    "name", ("ActuatorMotors", "ActuatorServos", "OffboardControlMode", "VehicleCommand")
)
def test_messages_sent_to_px4_fit_its_struct_plus_header(name):
    """PX4 refuses a sample longer than its uORB struct + 4 bytes."""
    c = codec(name)
    assert len(c.encode({})) <= c.uorb_size + 4


def test_layout_alignment_of_a_known_message():
    """VehicleCommand by hand: param5 (float64) after four float32 lands at 24 (already
    aligned); source_component (uint16) after three uint8 at 48..50 is padded to 52."""
    c = codec("VehicleCommand")
    sample = c.encode(param5=1.5, source_component=0xBEEF, target_system=7, from_external=True)
    body = sample[4:]
    assert struct.unpack_from("<d", body, 24)[0] == 1.5
    assert body[48] == 7
    assert struct.unpack_from("<H", body, 52)[0] == 0xBEEF
    assert body[55] == 1
    assert len(body) == 56


def test_nan_commands_survive():
    c = codec("ActuatorMotors")
    out = c.decode(c.encode(control=[math.nan] * 12))
    assert all(math.isnan(v) for v in out["control"])


def test_bad_payloads_are_named():
    c = codec("VehicleAttitude")
    with pytest.raises(CdrError, match="not a little-endian CDR sample.*00 00 01 00"):
        c.decode(b"\x00\x00\x01\x00" + bytes(60))
    with pytest.raises(CdrError, match="shorter than the type's 49 bytes"):
        c.decode(CDR_LE_HEADER + bytes(10))
    with pytest.raises(CdrError, match="not a little-endian"):
        c.decode(b"")


def test_bad_values_are_named():
    c = codec("ActuatorMotors")
    with pytest.raises(CdrError, match="unknown field 'thrust'"):
        c.encode(thrust=1.0)
    with pytest.raises(CdrError, match=r"control: expected 12 values .* got 3"):
        c.encode(control=[0.0, 0.0, 0.0])
    with pytest.raises(CdrError, match="reversible_flags: 70000 is not a uint16"):
        c.encode(reversible_flags=70000)
    with pytest.raises(CdrError, match="control: expected 12 values"):
        c.encode(control=0.5)


def test_parser_reads_fields_arrays_and_constants():
    d = parse_msg(
        "# c\nuint8 A = 3 # x\nint8 B=-1\nfloat32[3] v # [m]\nbool flag\nfloat64 C = 1.5\n",
        "T",
    )
    assert [(f.name, f.type, f.length) for f in d.fields] == [
        ("v", "float32", 3),
        ("flag", "bool", None),
    ]
    assert [(c.name, c.value) for c in d.constants] == [("A", 3), ("B", -1), ("C", 1.5)]
    assert definition("VehicleStatus").constant("NAVIGATION_STATE_OFFBOARD") == 14
    assert definition("ActuatorMotors").field("control").length == 12


@pytest.mark.parametrize(
    "text, match",
    [
        ("float32[] v\n", "sequences are not supported"),
        ("float32[<=3] v\n", "sequences are not supported"),
        ("string s\n", "strings are not supported"),
        ("geometry_msgs/Point p\n", "not a primitive type"),
        ("uint8 a\nuint8 a\n", "defined twice"),
        ("uint8\n", "expected '<type> <name>'"),
        ("uint8 X = abc\nuint8 a\n", "constant value 'abc' is not a uint8"),
        ("# nothing\n", "has no fields"),
        ("float32[0] v\n", "at least 1"),
    ],
)
def test_parser_refuses_what_it_cannot_lay_out(text, match):
    with pytest.raises(MessageDefinitionError, match=match):
        parse_msg(text, "T", "T.msg")


def test_unknown_bundled_message_is_named():
    with pytest.raises(KeyError, match="no bundled PX4 message 'Nope'"):
        definition("Nope")
