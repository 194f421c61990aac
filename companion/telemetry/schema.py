"""The telemetry schema: the one definition of keys, topics, fields and encoding.

Every telemetry publisher and consumer (companion, ``ffb monitor``,
``ffb record``, ``ffb plot``, any third-party Zenoh subscriber) meets here.

Key expressions
    ``ffb/<vehicle_id>/<topic>`` for the topics in :data:`TOPICS`, and
    ``ffb/<vehicle_id>/design`` for the design-summary queryable.

Payload (every topic)
    A map (MessagePack on the wire, see :data:`ENCODING`) holding the header
    fields :data:`HEADER_FIELDS` (schema version, per-topic sequence number,
    plant time, wall time) followed by the topic's own fields.

Frames (the paper's, see ``docs/CONTRACTS.md``): earth **NWU** (x north,
y west, z up), body **FLU** (x forward, y left, z up), Euler angles ZYX
(roll phi, pitch theta, yaw psi). SI units everywhere; motor speeds in rad/s.

This module is pure: no I/O, no clocks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack

#: Bumped whenever a field is removed, renamed, or changes meaning or unit.
#: Adding a field does not bump it (consumers ignore fields they do not know).
SCHEMA_VERSION = 2

#: First segment of every key expression.
KEY_PREFIX = "ffb"

#: Zenoh encoding of every topic payload. MessagePack has no predefined Zenoh
#: constant, so it is a custom MIME string; the schema suffix names the schema
#: version (``zenoh.Encoding(ENCODING)`` gives ``application/msgpack;ffb-telemetry-2``).
ENCODING_MIME = "application/msgpack"
ENCODING_SCHEMA = f"ffb-telemetry-{SCHEMA_VERSION}"
ENCODING = f"{ENCODING_MIME};{ENCODING_SCHEMA}"

#: Zenoh encoding of the design-summary reply (small, rare, human-readable).
DESIGN_ENCODING = "application/json"

#: Name of the design-summary queryable's last key segment.
DESIGN_TOPIC = "design"

#: Name of the recorders' delivery-barrier queryable's last key segment. A
#: closing bus queries ``ffb/<vehicle_id>/flush`` with the last sequence number
#: it sent on each topic (:func:`encode_flush_request`); a recorder answers
#: once it has recorded up to those numbers, or when the wait the request
#: allows is over (:func:`encode_flush_reply` says which).
FLUSH_TOPIC = "flush"

# Characters Zenoh reserves in key expressions (plus the separator).
_FORBIDDEN_IN_ID = set("/*$?#@ \t\n")


@dataclass(frozen=True)
class Field:
    """One payload field.

    Attributes:
        name: key in the payload map.
        kind: ``"float"``, ``"int"``, ``"bool"``, ``"str"``, or a list of one of
            those written ``"float[]"``, ``"int[]"``, ``"bool[]"``, ``"str[]"``.
        unit: SI unit (``"rad"``, ``"m/s"``, ...), ``"1"`` for dimensionless,
            ``"-"`` for labels, flags and counts.
        frame: reference frame (``"earth NWU"``, ``"body FLU"``, ...) or ``"-"``.
        doc: one-line meaning.
    """

    name: str
    kind: str
    unit: str
    frame: str
    doc: str


@dataclass(frozen=True)
class Topic:
    """One telemetry topic: its name, default publication rate and fields.

    Attributes:
        name: last key segment, e.g. ``"state"``.
        default_rate_hz: decimated publication rate in Hz of plant time;
            ``None`` publishes at every call (the loop rate, or every event).
        fields: the topic's own fields, after the header.
        doc: what the topic carries.
    """

    name: str
    default_rate_hz: float | None
    fields: tuple[Field, ...]
    doc: str

    @property
    def field_names(self) -> tuple[str, ...]:
        """Names of the topic's own fields (header excluded)."""
        return tuple(f.name for f in self.fields)


#: Fields at the start of every payload, added by the publisher.
HEADER_FIELDS: tuple[Field, ...] = (
    Field("schema", "int", "-", "-", "schema version, SCHEMA_VERSION of the publisher"),
    Field(
        "seq",
        "int",
        "-",
        "-",
        "per-vehicle, per-topic sequence number, 0, 1, 2, ... (a gap is a lost message)",
    ),
    Field("t", "float", "s", "-", "plant time of the control step the message describes"),
    Field(
        "wall",
        "float",
        "s",
        "-",
        "wall-clock time at publish(), seconds since the Unix epoch (UTC)",
    ),
)

#: Known event kinds (``events.kind``).
EVENT_KINDS = (
    "failsafe_enter",
    "failsafe_leave",
    "saturation",
    "link_lost",
    "link_restored",
    "packet_rejected",
    "plant_restart",
    "vehicle_statustext",
    "waiting",
    "autopilot_identified",
    "command_accepted",
    "command_failed",
    "command_refused",
    "engaged",
    "route_refused",
    "stream_rates",
    "stream_stall",
    "streams_requested",
    "vehicle_disarmed",
    "vehicle_heard",
    "second_vehicle",
    "vehicle_armed",
    "vehicle_mode",
    "vehicle_reboot",
    "vehicle_lost",
    "vehicle_status",
    "hash_mismatch",
)

TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(
            "state",
            None,
            (
                Field(
                    "attitude",
                    "float[]",
                    "rad",
                    "ZYX Euler, paper frames",
                    "(roll phi, pitch theta, yaw psi)",
                ),
                Field("rates", "float[]", "rad/s", "body FLU", "body angular rates (p, q, r)"),
                Field("position", "float[]", "m", "earth NWU", "position (x, y, z)"),
                Field("velocity", "float[]", "m/s", "earth NWU", "velocity (vx, vy, vz)"),
                Field(
                    "actuator_state",
                    "float[]",
                    "rad/s, rad, V",
                    "-",
                    "actuator states after the actuator models: tri-rotor [w1 w2 w3 (rad/s), a1 a2 a3 (rad)], "
                    "trainer [V1..V4] (V)",
                ),
            ),
            "measured vehicle state, as the companion received it, converted to the paper's frames",
        ),
        Topic(
            "reference",
            None,
            (
                Field(
                    "channels",
                    "str[]",
                    "-",
                    "-",
                    "output channel names, e.g. roll, pitch, yaw, x, y, z",
                ),
                Field("r", "float[]", "m, rad", "paper frames", "reference per channel"),
            ),
            "trajectory reference r at this step",
        ),
        Topic(
            "error",
            None,
            (
                Field(
                    "channels", "str[]", "-", "-", "output channel names (same order as reference)"
                ),
                Field(
                    "e", "float[]", "m, rad", "paper frames", "tracking error e = r - y per channel"
                ),
                Field(
                    "model_match",
                    "float[]",
                    "m, rad",
                    "paper frames",
                    "model-matching error y - y_nominal (designed nominal response) per channel",
                ),
            ),
            "tracking and model-matching errors",
        ),
        Topic(
            "actuators",
            None,
            (
                Field(
                    "names",
                    "str[]",
                    "-",
                    "-",
                    "actuator names, e.g. motor1..3, servo1..3 or V1..V4",
                ),
                Field(
                    "command",
                    "float[]",
                    "rad/s, rad, V",
                    "-",
                    "commanded setpoints in physical units",
                ),
                Field(
                    "normalised",
                    "float[]",
                    "1",
                    "-",
                    "setpoints as sent on MAVLink (see CONTRACTS.md normalisation)",
                ),
                Field(
                    "saturated", "bool[]", "-", "-", "true where the command was clipped at a limit"
                ),
                Field(
                    "saturated_steps",
                    "int",
                    "-",
                    "-",
                    "steps so far with at least one actuator saturated",
                ),
            ),
            "actuator commands and saturation",
        ),
        Topic(
            "loop",
            10.0,
            (
                Field("steps", "int", "-", "-", "control steps since start"),
                Field("step_us", "float", "us", "-", "compute cost of the last step"),
                Field(
                    "period_us", "float", "us", "-", "measured wall-clock period of the last step"
                ),
                Field("jitter_us", "float", "us", "-", "period deviation from nominal"),
                Field("deadline_misses", "int", "-", "-", "steps that overran their period so far"),
                Field("rx_messages", "int", "-", "-", "MAVLink messages received so far"),
                Field(
                    "rx_rejected",
                    "int",
                    "-",
                    "-",
                    "MAVLink input rejected so far: rx_foreign + rx_other_target + rx_rejected_signing + bad_data",
                ),
                Field(
                    "rx_foreign",
                    "int",
                    "-",
                    "-",
                    "messages from a system/component other than the vehicle's",
                ),
                Field(
                    "rx_other_target",
                    "int",
                    "-",
                    "-",
                    "messages from the vehicle addressed to another system/component",
                ),
                Field(
                    "rx_rejected_signing",
                    "int",
                    "-",
                    "-",
                    "frames rejected by MAVLink 2 signing (unsigned, bad signature, replay, too old)",
                ),
                Field(
                    "bad_data",
                    "int",
                    "-",
                    "-",
                    "received bytes that did not parse (bad CRC, length, truncated)",
                ),
                Field("tx_messages", "int", "-", "-", "MAVLink messages sent so far"),
                Field("failsafe", "bool", "-", "-", "failsafe active"),
            ),
            "loop health: timing, link counters, failsafe (10 Hz by default)",
        ),
        Topic(
            "vehicle",
            None,
            (
                Field("time_usec", "int", "us", "-", "the vehicle's (plant's) time of its report"),
                Field(
                    "commands_accepted",
                    "int",
                    "-",
                    "-",
                    "actuator commands the vehicle applied so far",
                ),
                Field(
                    "commands_rejected",
                    "int",
                    "-",
                    "-",
                    "actuator commands it rejected (non-finite, stamp, sender, length, signing)",
                ),
                Field(
                    "commands_clamped",
                    "int",
                    "-",
                    "-",
                    "commands with an entry clamped to its limit",
                ),
                Field("packets_malformed", "int", "-", "-", "received bytes that did not parse"),
                Field(
                    "failsafe_entries",
                    "int",
                    "-",
                    "-",
                    "times the vehicle's actuator failsafe engaged",
                ),
                Field("flags", "int", "-", "-", "FFB_PLANT_FLAGS bitmask (mavlink_defs/ffb.xml)"),
            ),
            "the vehicle's own counters (FFB_PLANT_STATUS, 1 Hz and on change), forwarded as received",
        ),
        Topic(
            "events",
            None,
            (
                Field(
                    "kind",
                    "str",
                    "-",
                    "-",
                    "one of " + ", ".join(EVENT_KINDS),
                ),
                Field("detail", "str", "-", "-", "human-readable detail"),
                Field("count", "int", "-", "-", "occurrences of this kind so far"),
            ),
            "discrete events, never decimated",
        ),
    )
}

#: Keys of the design summary served on ``ffb/<id>/design`` that ``ffb plot``
#: and ``ffb monitor`` use, with their units; the companion may add any other
#: JSON-serialisable key (gammas, margins, H-infinity norms ...).
DESIGN_SUMMARY_KEYS: dict[str, str] = {
    "vehicle": "vehicle model, 'trirotor' or 'quadrotor' (the trainer)",
    "mode": "'ffb' (feedforward/feedback) or 'fb' (feedback only)",
    "loop_rate_hz": "control loop rate, Hz",
    "channels": "output channel names, [p]",
    "actuator_names": "actuator names, [m]",
    "actuator_limits": "lower and upper limit of each actuator setpoint, [m][2], physical units",
    "label": "scenario label, e.g. 'nominal', 'uncertainty', 'disturbance'",
}


# --------------------------------------------------------------------- keys


def validate_vehicle_id(vehicle_id: str) -> str:
    """Return ``vehicle_id`` if it can be one key segment, else raise ValueError."""
    if not isinstance(vehicle_id, str) or not vehicle_id:
        raise ValueError(f"vehicle_id must be a non-empty string, got {vehicle_id!r}")
    bad = sorted(set(vehicle_id) & _FORBIDDEN_IN_ID)
    if bad:
        raise ValueError(
            f"vehicle_id {vehicle_id!r} contains characters reserved in Zenoh keys: {bad}"
        )
    return vehicle_id


def key(vehicle_id: str, topic: str) -> str:
    """Key expression ``ffb/<vehicle_id>/<topic>`` (topic may be ``"design"`` or ``"flush"``)."""
    if topic not in TOPICS and topic not in (DESIGN_TOPIC, FLUSH_TOPIC):
        raise ValueError(
            f"unknown telemetry topic {topic!r}; known: {sorted(TOPICS)}, "
            f"{DESIGN_TOPIC!r} and {FLUSH_TOPIC!r}"
        )
    return f"{KEY_PREFIX}/{validate_vehicle_id(vehicle_id)}/{topic}"


def subscription_key(vehicle_id: str | None = None, topic: str | None = None) -> str:
    """Key expression matching one or all vehicles and one or all topics."""
    vid = "*" if vehicle_id is None else validate_vehicle_id(vehicle_id)
    return f"{KEY_PREFIX}/{vid}/{'*' if topic is None else topic}"


def parse_key(key_expr: str) -> tuple[str, str]:
    """Split ``ffb/<vehicle_id>/<topic>`` into ``(vehicle_id, topic)``."""
    parts = str(key_expr).split("/")
    if len(parts) != 3 or parts[0] != KEY_PREFIX or not parts[1] or not parts[2]:
        raise ValueError(
            f"not a telemetry key (expected {KEY_PREFIX}/<vehicle_id>/<topic>): {key_expr!r}"
        )
    return parts[1], parts[2]


# ----------------------------------------------------------------- encoding


def make_payload(
    seq: int, plant_time_s: float, wall_time_s: float, fields: dict[str, Any]
) -> dict[str, Any]:
    """The payload map: header fields first, then the topic's fields."""
    payload: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "seq": seq,
        "t": plant_time_s,
        "wall": wall_time_s,
    }
    payload.update(fields)
    return payload


def encode(payload: dict[str, Any]) -> bytes:
    """Encode a payload map to MessagePack bytes (numpy arrays must be lists already)."""
    return msgpack.packb(payload, use_bin_type=True)


def payload_encoder() -> Callable[[int, float, float, dict[str, Any]], bytes]:
    """A function ``(seq, plant_time_s, wall_time_s, fields) -> bytes``: the same bytes as
    ``encode(make_payload(...))``, with one MessagePack packer kept across calls (for
    one thread: the packer is not thread-safe)."""
    pack = msgpack.Packer(use_bin_type=True).pack
    version = SCHEMA_VERSION

    def encode_payload(
        seq: int, plant_time_s: float, wall_time_s: float, fields: dict[str, Any]
    ) -> bytes:
        return pack(
            {"schema": version, "seq": seq, "t": plant_time_s, "wall": wall_time_s, **fields}
        )

    return encode_payload


def decode(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """Decode MessagePack bytes to a payload map; ValueError if it is not a map."""
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise ValueError(f"telemetry payload is not valid MessagePack: {exc}") from exc
    if not isinstance(obj, dict):
        raise ValueError(f"telemetry payload must be a map, got {type(obj).__name__}")
    return obj


def encode_design(summary: dict[str, Any]) -> bytes:
    """Design summary to JSON bytes (non-finite floats become null)."""
    return json.dumps(_json_safe(summary), separators=(",", ":")).encode()


def decode_design(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """JSON bytes of a design summary back to a dict."""
    obj = json.loads(bytes(data))
    if not isinstance(obj, dict):
        raise ValueError(f"design summary must be a JSON object, got {type(obj).__name__}")
    return obj


def to_json_bytes(payload: dict[str, Any]) -> bytes:
    """Strict JSON (as Foxglove reads it) of a decoded payload; NaN/inf become null."""
    try:
        return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_json_safe(payload), separators=(",", ":"), allow_nan=False).encode()


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return _json_safe(obj.tolist())
    return obj


# --------------------------------------------------------------- validation

_SCALAR_TYPES: dict[str, tuple[type, ...]] = {
    "float": (float, int),
    "int": (int,),
    "bool": (bool,),
    "str": (str,),
}


def _check_kind(kind: str, value: Any) -> bool:
    if kind.endswith("[]"):
        return isinstance(value, (list, tuple)) and all(_check_kind(kind[:-2], v) for v in value)
    types = _SCALAR_TYPES[kind]
    if kind in ("float", "int") and isinstance(value, bool):
        return False
    return isinstance(value, types)


def validate(topic: str, payload: dict[str, Any]) -> list[str]:
    """Problems with a decoded payload of ``topic`` (empty list if it conforms).

    Checks that the header and every field of the topic are present with the
    right kind, and that an event's ``kind`` is one of :data:`EVENT_KINDS`.
    Extra fields are allowed.
    """
    spec = TOPICS.get(topic)
    if spec is None:
        return [f"unknown topic {topic!r}"]
    problems = []
    for f in HEADER_FIELDS + spec.fields:
        if f.name not in payload:
            problems.append(f"{topic}: missing field {f.name!r}")
        elif not _check_kind(f.kind, payload[f.name]):
            problems.append(
                f"{topic}: field {f.name!r} should be {f.kind}, got {payload[f.name]!r}"
            )
    if topic == "events" and isinstance(payload.get("kind"), str):
        if payload["kind"] not in EVENT_KINDS:
            problems.append(f"events: unknown kind {payload['kind']!r}")
    return problems


# -------------------------------------------------------------- JSON Schema

_JSON_TYPES = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}


def _json_type(kind: str) -> dict[str, Any]:
    if kind.endswith("[]"):
        return {"type": "array", "items": _json_type(kind[:-2])}
    return {"type": _JSON_TYPES[kind]}


def json_schema(topic: str) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of one topic's payload, as MCAP/Foxglove use it."""
    spec = TOPICS.get(topic)
    if spec is None:
        raise ValueError(f"unknown telemetry topic {topic!r}; known: {sorted(TOPICS)}")
    props = {}
    for f in HEADER_FIELDS + spec.fields:
        prop = _json_type(f.kind)
        prop["description"] = f"{f.doc} [unit: {f.unit}; frame: {f.frame}]"
        props[f.name] = prop
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"ffb.{topic}",
        "description": spec.doc,
        "type": "object",
        "properties": props,
        "required": [f.name for f in HEADER_FIELDS + spec.fields],
    }


def schema_name(topic: str) -> str:
    """Schema name used in MCAP for one topic, e.g. ``ffb.state.v2``."""
    return f"ffb.{topic}.v{SCHEMA_VERSION}"


def markdown_table() -> str:
    """All topics and fields as Markdown (for the docs; tested against the docs)."""
    lines = []
    for f in HEADER_FIELDS:
        lines.append(f"| (all) | `{f.name}` | {f.kind} | {f.unit} | {f.frame} | {f.doc} |")
    for spec in TOPICS.values():
        for f in spec.fields:
            lines.append(
                f"| `{spec.name}` | `{f.name}` | {f.kind} | {f.unit} | {f.frame} | {f.doc} |"
            )
    head = "| topic | field | kind | unit | frame | meaning |\n|---|---|---|---|---|---|\n"
    return head + "\n".join(lines) + "\n"


# ------------------------------------------------------------ flush barrier


def encode_flush_request(last_sent: dict[str, int], wait_s: float) -> bytes:
    """JSON request of a closing bus: ``{"last": {topic: seq}, "wait_s": s}``."""
    return json.dumps({"last": dict(last_sent), "wait_s": float(wait_s)}).encode()


def decode_flush_request(data: bytes) -> tuple[dict[str, int], float]:
    """``(last sequence number per topic, longest wait in s)`` of a flush request.

    Raises:
        ValueError: not a flush request.
    """
    try:
        obj = json.loads(data)
        last = {str(t): int(n) for t, n in obj["last"].items()}
        wait_s = float(obj["wait_s"])
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ValueError(f"not a flush request: {exc}") from exc
    if not math.isfinite(wait_s) or wait_s < 0:
        raise ValueError(f"flush request: wait_s must be finite and >= 0, got {wait_s}")
    return last, wait_s


def encode_flush_reply(complete: bool, received: int) -> bytes:
    """JSON reply of a recorder: whether it has all asked for, and its count of the vehicle."""
    return json.dumps({"complete": bool(complete), "received": int(received)}).encode()


def decode_flush_reply(data: bytes) -> dict[str, Any]:
    """``{"complete": bool, "received": int}``.

    Raises:
        ValueError: not a flush reply.
    """
    try:
        obj = json.loads(data)
        return {"complete": bool(obj["complete"]), "received": int(obj["received"])}
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"not a flush reply: {exc}") from exc
