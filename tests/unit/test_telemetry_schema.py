"""The telemetry schema: keys, payload round trip, validation, JSON Schema, docs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgpack
import pytest
import zenoh

from companion.telemetry import schema
from companion.telemetry.gaps import GapTracker, SeqTrack

# One hand-written example per topic (tri-rotor, near hover).
EXAMPLES = {
    "state": dict(
        attitude=[0.01, -0.02, 0.3],
        rates=[0.1, 0.0, -0.1],
        position=[1.0, -2.0, 3.0],
        velocity=[0.5, 0.0, 0.0],
        actuator_state=[522.6, 522.6, 522.6, 0.0639, 0.0639, 0.0639],
    ),
    "reference": dict(
        channels=["x", "y", "z", "roll", "pitch", "yaw"], r=[1.0, 2.0, 3.0, 0.0, 0.0, 0.5]
    ),
    "error": dict(
        channels=["roll", "pitch", "yaw"], e=[1e-3, -2e-3, 0.0], model_match=[1e-4, 0.0, -1e-4]
    ),
    "actuators": dict(
        names=["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"],
        command=[600.0, 500.0, 1047.2, 0.1, -0.1, 1.5707963],
        normalised=[0.573, 0.477, 1.0, 0.0637, -0.0637, 1.0],
        saturated=[False, False, True, False, False, True],
        saturated_steps=12,
    ),
    "loop": dict(
        steps=1000,
        step_us=85.5,
        period_us=2001.0,
        jitter_us=12.0,
        deadline_misses=0,
        rx_messages=3000,
        rx_rejected=1,
        rx_foreign=1,
        rx_other_target=0,
        rx_rejected_signing=0,
        bad_data=0,
        tx_messages=1000,
        failsafe=False,
    ),
    "vehicle": dict(
        time_usec=12_000_000,
        commands_accepted=2990,
        commands_rejected=3,
        commands_clamped=0,
        packets_malformed=1,
        failsafe_entries=0,
        flags=0,
    ),
    "events": dict(kind="failsafe_enter", detail="link lost for 0.5 s", count=1),
}


def test_examples_cover_every_topic() -> None:
    assert (
        set(EXAMPLES)
        == set(schema.TOPICS)
        == {"state", "reference", "error", "actuators", "loop", "vehicle", "events"}
    )
    for name, fields in EXAMPLES.items():
        assert set(fields) == set(schema.TOPICS[name].field_names)


@pytest.mark.parametrize("topic", sorted(EXAMPLES))
def test_payload_round_trip_and_validation(topic: str) -> None:
    payload = schema.make_payload(41, 12.5, 1.7e9, EXAMPLES[topic])
    data = schema.encode(payload)
    # It is plain MessagePack: any msgpack library reads it.
    assert msgpack.unpackb(data, raw=False) == payload
    back = schema.decode(data)
    assert back == {"schema": 2, "seq": 41, "t": 12.5, "wall": 1.7e9, **EXAMPLES[topic]}
    assert schema.validate(topic, back) == []


def test_the_publisher_thread_s_encoder_gives_encode_s_bytes() -> None:
    """payload_encoder() (one packer kept across calls) makes exactly encode(make_payload()),
    call after call, each result its own bytes."""
    encode = schema.payload_encoder()
    made = []
    for k, topic in enumerate(sorted(EXAMPLES) * 3):
        data = encode(k, 0.004 * k, 1.7e9 + k, EXAMPLES[topic])
        assert data == schema.encode(schema.make_payload(k, 0.004 * k, 1.7e9 + k, EXAMPLES[topic]))
        made.append((data, topic, k))
    for data, topic, k in made:  # none was overwritten by a later call
        assert schema.decode(data) == {
            "schema": 2,
            "seq": k,
            "t": 0.004 * k,
            "wall": 1.7e9 + k,
            **EXAMPLES[topic],
        }


def test_validate_names_missing_and_mistyped_fields() -> None:
    payload = schema.make_payload(0, 0.0, 0.0, dict(EXAMPLES["loop"]))
    del payload["jitter_us"]
    payload["failsafe"] = 1  # int, not bool
    payload["steps"] = True  # bool is not an int here
    problems = schema.validate("loop", payload)
    assert any("jitter_us" in p and "missing" in p for p in problems)
    assert any("failsafe" in p for p in problems)
    assert any("steps" in p for p in problems)
    assert len(problems) == 3
    assert schema.validate("nope", payload) == ["unknown topic 'nope'"]


def test_validate_rejects_unknown_event_kind() -> None:
    good = schema.make_payload(0, 0.0, 0.0, {"kind": "link_lost", "detail": "", "count": 1})
    assert schema.validate("events", good) == []
    bad = dict(good, kind="link_gone")
    assert schema.validate("events", bad) == ["events: unknown kind 'link_gone'"]


def test_every_event_kind_the_companion_publishes_is_known() -> None:
    """The ``kind="..."`` and failsafe ``Transition("...")`` literals in the sources are all known."""
    import re
    from pathlib import Path

    import companion

    root = Path(companion.__file__).parent
    found = set()
    for path in root.rglob("*.py"):
        if "design" in path.relative_to(root).parts:
            continue  # pure math, no I/O: publishes nothing (numpy's sort kind="..." is not an event)
        text = path.read_text()
        found |= set(re.findall(r'kind="([a-z_]+)"', text))
        found |= set(re.findall(r'Transition\("([a-z_]+)"', text))
        found |= set(re.findall(r'(?:say|LinkEvent)\(\s*"([a-z_]+)"', text))
    assert {"failsafe_enter", "failsafe_leave", "link_lost"} <= found
    assert found <= set(schema.EVENT_KINDS)


def test_decode_rejects_non_maps_and_garbage() -> None:
    with pytest.raises(ValueError, match="map"):
        schema.decode(msgpack.packb([1, 2, 3]))
    with pytest.raises(ValueError, match="MessagePack"):
        schema.decode(b"\xc1")  # 0xc1 is never used in MessagePack


def test_keys() -> None:
    assert schema.key("trirotor-1", "state") == "ffb/trirotor-1/state"
    assert schema.key("trirotor-1", "design") == "ffb/trirotor-1/design"
    assert schema.parse_key("ffb/trirotor-1/loop") == ("trirotor-1", "loop")
    assert schema.subscription_key() == "ffb/*/*"
    assert schema.subscription_key("v2", "design") == "ffb/v2/design"
    with pytest.raises(ValueError, match="unknown telemetry topic"):
        schema.key("v", "status")
    for bad in ("", "a/b", "a*", "a b", "$x", "q?"):
        with pytest.raises(ValueError, match="vehicle_id"):
            schema.validate_vehicle_id(bad)
    for bad in ("ffb/x", "other/x/state", "ffb//state", "ffb/x/state/more"):
        with pytest.raises(ValueError, match="not a telemetry key"):
            schema.parse_key(bad)


def test_zenoh_encoding_metadata() -> None:
    enc = zenoh.Encoding(schema.ENCODING)
    assert str(enc) == "application/msgpack;ffb-telemetry-2"
    assert str(zenoh.Encoding(schema.DESIGN_ENCODING)) == str(zenoh.Encoding.APPLICATION_JSON)


def test_every_field_documents_unit_and_frame() -> None:
    for spec in schema.TOPICS.values():
        for f in schema.HEADER_FIELDS + spec.fields:
            assert f.unit and f.frame and f.doc, (spec.name, f.name)
            assert f.kind.removesuffix("[]") in ("float", "int", "bool", "str")
    frames = {f.name: f.frame for f in schema.TOPICS["state"].fields}
    assert (
        frames["position"] == "earth NWU"
        and frames["velocity"] == "earth NWU"
        and frames["rates"] == "body FLU"
    )


def test_json_schema_per_topic() -> None:
    s = schema.json_schema("actuators")
    assert s["type"] == "object"
    assert s["required"] == [
        "schema",
        "seq",
        "t",
        "wall",
        "names",
        "command",
        "normalised",
        "saturated",
        "saturated_steps",
    ]
    assert s["properties"]["saturated"] == {
        "type": "array",
        "items": {"type": "boolean"},
        "description": s["properties"]["saturated"]["description"],
    }
    assert "unit: rad/s, rad, V" in s["properties"]["command"]["description"]
    json.dumps(s)  # serialisable
    with pytest.raises(ValueError):
        schema.json_schema("design")


def test_strict_json_replaces_non_finite() -> None:
    out = json.loads(schema.to_json_bytes({"a": [1.0, math.nan, math.inf], "b": "x"}))
    assert out == {"a": [1.0, None, None], "b": "x"}
    assert schema.decode_design(schema.encode_design({"gamma": math.inf, "mode": "ffb"})) == {
        "gamma": None,
        "mode": "ffb",
    }


def test_docs_table_matches_schema() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "telemetry.md").read_text()
    assert schema.markdown_table() in doc


def test_seq_track_exact_gaps() -> None:
    tr = SeqTrack()
    for s in [5, 6, 7, 10, 11, 15, 11, 16]:
        tr.add(s)
    assert tr.first == 5 and tr.last == 16
    assert tr.gaps == [(8, 9), (12, 14)]
    assert tr.missing == 5
    assert tr.out_of_order == 1
    assert tr.count == 8
    assert tr.describe_gaps() == "5 missing: 8-9, 12-14"
    g = GapTracker()
    g.add("a", "state", 0)
    g.add("a", "state", 2)
    g.add("b", "state", 0)
    assert g.vehicles() == ["a", "b"] and g.total == 3 and g.total_missing == 1
    assert "1 missing: 1" in g.report()


def test_flush_request_and_reply_round_trip() -> None:
    data = schema.encode_flush_request({"state": 24999, "loop": 499}, wait_s=1.5)
    assert schema.decode_flush_request(data) == ({"state": 24999, "loop": 499}, 1.5)
    reply = schema.decode_flush_reply(schema.encode_flush_reply(False, 1234))
    assert reply == {"complete": False, "received": 1234}
    assert schema.key("tri-1", schema.FLUSH_TOPIC) == "ffb/tri-1/flush"


@pytest.mark.parametrize(
    "data, problem",
    [
        (b"", "not a flush request"),
        (b'{"last": {"state": 3}}', "not a flush request"),
        (b'{"last": [1, 2], "wait_s": 1}', "not a flush request"),
        (b'{"last": {"state": "x"}, "wait_s": 1}', "not a flush request"),
        (b'{"last": {}, "wait_s": -1}', "wait_s must be finite and >= 0"),
        (b'{"last": {}, "wait_s": NaN}', "wait_s must be finite and >= 0"),
    ],
)
def test_bad_flush_request_is_named(data: bytes, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        schema.decode_flush_request(data)


def test_bad_flush_reply_is_named() -> None:
    with pytest.raises(ValueError, match="not a flush reply"):
        schema.decode_flush_reply(b'{"complete": true}')
