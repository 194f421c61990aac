"""MCAP recorder of telemetry, and a truncation-tolerant reader.

Every message on ``ffb/<vehicle>/<topic>`` becomes an MCAP message on channel
topic ``ffb/<vehicle>/<topic>``, message encoding ``json`` with a
``jsonschema`` schema per topic (generated from :mod:`schema`), which is what
Foxglove opens. ``log_time`` is the receive wall time, ``publish_time`` the
payload's ``wall`` time, ``sequence`` the payload's ``seq`` (all ns / counts).
Design summaries (queried on ``ffb/<vehicle>/design``) are messages on
channel ``ffb/<vehicle>/design``. The same flight is also drawn on the
``foxglove/<vehicle>/...`` channels in Foxglove's well-known schemas
(:mod:`foxglove_scene`: frame transforms, a 3D scene, plots), so the file opens
straight into the 3D panel.

The file is chunked (``chunk_size`` bytes, lz4) and every chunk is handed to
the OS as soon as it is complete; a chunk is also closed once it is
``chunk_interval_s`` (0.5 s) old, however few messages it holds. A recorder
killed mid-run (SIGKILL, no summary written) so leaves a file readable up to
its last complete chunk, which loses at most the last 0.5 s of messages
(:func:`read_mcap` reads such files, as does any MCAP reader that reads
without the summary).

A long recording can be split (``split_size`` bytes or ``split_duration_s``
seconds of wall time per part): ``RUN.mcap`` becomes ``RUN-0001.mcap``,
``RUN-0002.mcap``, ... Each part is a complete MCAP file of its own (its own
schemas and channels, and every design summary known when it opened); a
message goes to exactly one part, so the sequence numbers continue from one
part to the next.

In-process use (``ffb demo --record RUN.mcap``)::

    rec = Recorder("RUN.mcap", session=bus.session)   # or config=TelemetryConfig(...)
    rec.start()
    ...                                                # run the loop
    summary = rec.stop()                               # RecordSummary
    print(summary.report())
"""

from __future__ import annotations

import json
import logging
import struct
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

import zenoh
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from companion.telemetry import foxglove_scene, foxglove_schemas, schema
from companion.telemetry.config import TelemetryConfig, open_session
from companion.telemetry.gaps import GapTracker

log = logging.getLogger(__name__)

DEFAULT_CHUNK_SIZE = 128 * 1024  # bytes of uncompressed messages per chunk
#: a chunk is written once it is this old (s), full or not: what a SIGKILL can lose
DEFAULT_CHUNK_INTERVAL_S = 0.5
_DESIGN_SCHEMA = {
    "title": "ffb.design",
    "type": "object",
    "description": "design summary (schema.DESIGN_SUMMARY_KEYS)",
    "properties": {},  # free fields; Foxglove Studio 1.x and Lichtblick need the key
}


class _FlushEveryWrite:
    """File wrapper that hands every write to the OS at once.

    The MCAP writer writes only whole chunks (and the header/summary), so this
    makes each completed chunk durable against the recorder being killed. (Not
    an ``io.RawIOBase``: the writer would wrap that in a buffer again.)
    """

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, data: Any) -> int:
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


@dataclass
class RecordSummary:
    """What a recording holds.

    Attributes:
        path: the MCAP file (the first part's, when split).
        gaps: counts and exact sequence gaps per (vehicle, topic).
        designs: design summary per vehicle (those that answered).
        invalid: messages that could not be decoded or broke the schema.
        duration_s: wall time recorded, s.
        parts: every file written, in order (one unless split).
    """

    path: Path
    gaps: GapTracker
    designs: dict[str, dict[str, Any]] = field(default_factory=dict)
    invalid: int = 0
    duration_s: float = 0.0
    parts: list[Path] = field(default_factory=list)

    def counts(self) -> dict[tuple[str, str], int]:
        """Messages per (vehicle, topic)."""
        return {k: t.count for k, t in self.gaps.tracks.items()}

    def report(self) -> str:
        """Human-readable per-topic counts and gaps."""
        head = f"recorded {self.gaps.total} messages in {self.duration_s:.1f} s to {self.path}"
        if len(self.parts) > 1:
            head += f" and {len(self.parts) - 1} more parts, to {self.parts[-1].name}"
        tail = f"\n{self.invalid} invalid messages" if self.invalid else ""
        designs = f"\ndesign summaries: {', '.join(sorted(self.designs)) or 'none'}"
        return f"{head}\n{self.gaps.report()}{designs}{tail}"


class McapTelemetryWriter:
    """Writes decoded telemetry payloads to a chunked MCAP file (thread-safe)."""

    def __init__(self, path: str | Path, chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        self.path = Path(path)
        self._stream = _FlushEveryWrite(self.path)
        # the writer needs only write/tell/flush/close, which _FlushEveryWrite provides
        stream = cast(IO[bytes], self._stream)
        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.LZ4)
        self._writer.start(profile="", library="ffb-telemetry")
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (whole chunks: the writer writes nothing in between)."""
        return self._stream.tell()

    def _channel(self, key_expr: str, topic: str) -> int:
        ch = self._channels.get(key_expr)
        if ch is None:
            sid = self._schema_ids.get(topic)
            if sid is None:
                body = schema.json_schema(topic) if topic in schema.TOPICS else _DESIGN_SCHEMA
                name = schema.schema_name(topic) if topic in schema.TOPICS else "ffb.design"
                sid = self._writer.register_schema(name, "jsonschema", json.dumps(body).encode())
                self._schema_ids[topic] = sid
            ch = self._writer.register_channel(
                key_expr,
                "json",
                sid,
                metadata={
                    "zenoh_encoding": schema.ENCODING,
                    "schema_version": str(schema.SCHEMA_VERSION),
                },
            )
            self._channels[key_expr] = ch
        return ch

    def write(self, key_expr: str, topic: str, payload: dict[str, Any], log_time_ns: int) -> None:
        """Append one decoded payload (``topic`` may be ``"design"``)."""
        data = schema.to_json_bytes(payload)
        wall = payload.get("wall")
        publish_ns = int(wall * 1e9) if isinstance(wall, (int, float)) else log_time_ns
        seq = payload.get("seq", 0)
        with self._lock:
            if self._closed:
                return
            ch = self._channel(key_expr, topic)
            self._writer.add_message(
                ch, log_time_ns, data, publish_ns, sequence=seq if isinstance(seq, int) else 0
            )

    def write_scene(
        self, topic: str, schema_name: str, message: dict[str, Any], log_time_ns: int
    ) -> None:
        """Append one Foxglove message (:mod:`foxglove_scene`) as JSON with its schema."""
        with self._lock:
            if self._closed:
                return
            ch = self._channels.get(topic)
            if ch is None:
                body = json.dumps(foxglove_schemas.schema_for(schema_name, message)).encode()
                key = f"{schema_name}\n{body.decode()}"  # the plot schemas differ by vehicle
                sid = self._schema_ids.get(key)
                if sid is None:
                    sid = self._schema_ids[key] = self._writer.register_schema(
                        schema_name, "jsonschema", body
                    )
                ch = self._channels[topic] = self._writer.register_channel(topic, "json", sid)
            self._writer.add_message(ch, log_time_ns, json.dumps(message).encode(), log_time_ns)

    def close_chunk(self) -> None:
        """Write the chunk in progress to the file now (nothing if it holds no message)."""
        with self._lock:
            if not self._closed:
                self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary, index, footer)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._stream.close()


def part_path(path: Path, index: int) -> Path:
    """The ``index``-th part (from 1) of a split recording: ``RUN.mcap`` -> ``RUN-0001.mcap``."""
    return path.with_name(f"{path.stem}-{index:04d}{path.suffix}")


class Recorder:
    """Subscribes to telemetry and writes every message to MCAP.

    Args:
        path: output ``.mcap`` file (overwritten); with a split, the parts'
            names are derived from it (:func:`part_path`).
        config: Zenoh network to join (ignored when ``session`` is given).
        session: an open Zenoh session to subscribe on (e.g. ``bus.session``
            for in-process recording); not closed by the recorder.
        vehicle: record only this vehicle id (default: all).
        chunk_size: MCAP chunk size, bytes.
        chunk_interval_s: a chunk is written once it is this old, full or not,
            s: at most this much of the recording is lost if the recorder is
            killed (SIGKILL).
        split_size: start a new part once a part holds this many bytes (it
            ends at the first whole chunk past it), bytes.
        split_duration_s: start a new part every this many seconds of wall
            time, s.
        duration_s: record the messages received within this long of
            :meth:`start` only, s (``ffb record --duration``: a recording of
            ``n`` times ``split_duration_s`` has ``n`` parts, not a sliver more).

    Raises:
        ValueError: a split size or duration that is not positive.
    """

    def __init__(
        self,
        path: str | Path,
        config: TelemetryConfig | None = None,
        *,
        session: zenoh.Session | None = None,
        vehicle: str | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S,
        split_size: int | None = None,
        split_duration_s: float | None = None,
        duration_s: float | None = None,
    ) -> None:
        for name, value in (
            ("split_size", split_size),
            ("split_duration_s", split_duration_s),
            ("duration_s", duration_s),
            ("chunk_interval_s", chunk_interval_s),
        ):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        self.path = Path(path)
        self.split_size = split_size
        self.split_duration_s = split_duration_s
        self.duration_s = duration_s
        self._end = float("inf")  # monotonic s: messages received after it are not recorded
        self._parts: list[Path] = []
        self._part_started = 0.0  # monotonic s
        self._write_lock = threading.Lock()  # one part at a time: a message goes to one part
        self.vehicle = None if vehicle is None else schema.validate_vehicle_id(vehicle)
        self._config = config or TelemetryConfig()
        self._given_session = session
        self._session: zenoh.Session | None = None
        self._chunk_size = chunk_size
        self._chunk_interval_s = chunk_interval_s
        self._chunker: threading.Thread | None = None
        self._stopping = threading.Event()
        self._writer: McapTelemetryWriter | None = None
        self._sub: Any = None
        self._flush: Any = None
        self._gaps = GapTracker()
        self._designs: dict[str, dict[str, Any]] = {}
        self._asked: set[str] = set()
        self._invalid = 0
        self._scenes = foxglove_scene.Scenes()
        self._lock = threading.Lock()
        self._t0 = 0.0
        self._summary: RecordSummary | None = None

    # ------------------------------------------------------------------ run

    def start(self) -> Recorder:
        """Open the file, subscribe, and ask every vehicle for its design."""
        now = time.monotonic()
        if self.duration_s is not None:
            self._end = now + self.duration_s
        self._open_part(now)
        self._session = (
            self._given_session if self._given_session is not None else open_session(self._config)
        )
        self._sub = self._session.declare_subscriber(
            schema.subscription_key(self.vehicle), self._on_sample
        )
        self._flush = self._session.declare_queryable(
            schema.subscription_key(self.vehicle, schema.FLUSH_TOPIC), self._on_flush
        )
        self._t0 = time.time()
        self._chunker = threading.Thread(target=self._close_chunks, name="mcap-chunks", daemon=True)
        self._chunker.start()
        self._query_design(self.vehicle)
        return self

    def _close_chunks(self) -> None:
        """Write the chunk in progress every ``chunk_interval_s`` (a SIGKILL loses no more)."""
        while not self._stopping.wait(self._chunk_interval_s):
            with self._write_lock:
                if self._writer is not None:
                    self._writer.close_chunk()

    @property
    def split(self) -> bool:
        """True if the recording is written in parts."""
        return self.split_size is not None or self.split_duration_s is not None

    def _open_part(self, now: float) -> McapTelemetryWriter:
        """Start the next file (the only one when not split), with the designs known so far."""
        path = part_path(self.path, len(self._parts) + 1) if self.split else self.path
        writer = McapTelemetryWriter(path, self._chunk_size)
        self._parts.append(path)
        self._part_started = now
        with self._lock:
            designs = dict(self._designs)
        for vid, summary in designs.items():
            key = schema.key(vid, schema.DESIGN_TOPIC)
            writer.write(key, schema.DESIGN_TOPIC, summary, time.time_ns())
        self._writer = writer
        return writer

    def _part_full(self, writer: McapTelemetryWriter, now: float) -> bool:
        if self.split_size is not None and writer.bytes_written >= self.split_size:
            return True
        return (
            self.split_duration_s is not None and now - self._part_started >= self.split_duration_s
        )

    def _write(
        self,
        key_expr: str,
        topic: str,
        payload: dict[str, Any],
        log_time_ns: int,
        scene: Sequence[tuple[str, str, Any]] = (),
    ) -> None:
        """Write one message, and its Foxglove scene messages, to the current part.

        Opens the next part first if this one is full.
        """
        with self._write_lock:
            writer = self._writer
            if writer is None:
                return
            now = time.monotonic()
            if self.split and now < self._end and self._part_full(writer, now):
                writer.close()
                started = self._part_started
                writer = self._open_part(now)
                if self.split_duration_s is not None and self.split_size is None:
                    # parts on a regular grid of wall time, however the messages fall
                    d = self.split_duration_s
                    self._part_started = started + d * ((now - started) // d)
            writer.write(key_expr, topic, payload, log_time_ns)
            for fox_topic, schema_name, msg in scene:
                writer.write_scene(fox_topic, schema_name, msg, log_time_ns)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if time.monotonic() >= self._end:
            return
        now_ns = time.time_ns()
        key_expr = str(sample.key_expr)
        try:
            vid, topic = schema.parse_key(key_expr)
            payload = schema.decode(sample.payload.to_bytes())
            seq = payload["seq"]
            if topic not in schema.TOPICS or not isinstance(seq, int):
                raise ValueError(f"unexpected topic or seq on {key_expr}")
        except (ValueError, KeyError) as exc:
            with self._lock:
                self._invalid += 1
            log.debug("recorder: skipping %s: %s", key_expr, exc)
            return
        with self._lock:
            self._gaps.add(vid, topic, seq)
            new_vehicle = vid not in self._asked
        with self._lock:  # the same scene in Foxglove's well-known schemas
            scene = self._scenes.feed(vid, topic, payload)
        self._write(key_expr, topic, payload, now_ns, scene)
        if new_vehicle:
            self._query_design(vid)

    def _on_flush(self, query: zenoh.Query) -> None:
        """Answer a closing bus once this recorder has all it sent, or its wait is over.

        The request names the last sequence number the bus sent on each topic
        (:func:`schema.decode_flush_request`); this waits, at most the
        request's ``wait_s``, until every one of them has been recorded. A
        recording that has reached its duration answers at once.
        """
        try:
            vid, _ = schema.parse_key(str(query.key_expr))
            payload = query.payload
            last, wait_s = schema.decode_flush_request(
                payload.to_bytes() if payload is not None else b""
            )
        except ValueError as exc:
            log.debug("recorder: flush query not answered: %s", exc)
            return
        deadline = time.monotonic() + wait_s
        while True:
            complete, received = self._has_up_to(vid, last)
            if complete or time.monotonic() >= min(deadline, self._end) or self._sub is None:
                break
            time.sleep(0.005)
        try:
            query.reply(
                str(query.key_expr),
                schema.encode_flush_reply(complete, received),
                encoding=zenoh.Encoding(schema.DESIGN_ENCODING),
            )
        except Exception as exc:  # a closing session
            log.debug("recorder: flush reply not sent: %s", exc)

    def _has_up_to(self, vehicle: str, last: dict[str, int]) -> tuple[bool, int]:
        """Whether every topic's ``last`` sequence number was recorded; the vehicle's count."""
        with self._lock:
            tracks = self._gaps.tracks
            complete = all(
                (tr := tracks.get((vehicle, topic))) is not None
                and tr.last is not None
                and tr.last >= seq
                for topic, seq in last.items()
            )
            received = sum(tr.count for (v, _t), tr in tracks.items() if v == vehicle)
        return complete, received

    def _query_design(self, vehicle: str | None) -> None:
        """Ask asynchronously; replies are written as they come."""
        if self._session is None:
            return
        if vehicle is not None:
            with self._lock:
                self._asked.add(vehicle)
        try:
            self._session.get(
                schema.subscription_key(vehicle, schema.DESIGN_TOPIC),
                self._on_design_reply,
                timeout=2.0,
            )
        except Exception as exc:  # a closing session
            log.debug("recorder: design query failed: %s", exc)

    def _on_design_reply(self, reply: zenoh.Reply) -> None:
        sample = reply.ok
        if sample is None:
            return
        try:
            key_expr = str(sample.key_expr)
            vid, _ = schema.parse_key(key_expr)
            summary = schema.decode_design(sample.payload.to_bytes())
        except ValueError as exc:
            log.warning("recorder: bad design reply: %s", exc)
            return
        with self._lock:
            self._asked.add(vid)
            if vid in self._designs:
                return
            self._designs[vid] = summary
            self._scenes.set_design(vid, summary)
        self._write(key_expr, schema.DESIGN_TOPIC, summary, time.time_ns())

    def stop(self, design_wait_s: float = 1.0) -> RecordSummary:
        """Ask vehicles without a design once more, stop, finish the file."""
        if self._summary is not None:
            return self._summary
        with self._lock:
            missing = [v for v in self._gaps.vehicles() if v not in self._designs]
        if missing and self._session is not None:
            for vid in missing:
                self._query_design(vid)
            deadline = time.monotonic() + design_wait_s
            while time.monotonic() < deadline:
                with self._lock:
                    if all(v in self._designs for v in missing):
                        break
                time.sleep(0.02)
        for entity in (self._sub, self._flush):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:  # the shared session was closed first (bus.close())
                    pass
        self._sub = self._flush = None
        self._stopping.set()
        if self._chunker is not None:
            self._chunker.join(5.0)
        if self._given_session is None and self._session is not None:
            self._session.close()
        self._session = None
        with self._write_lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        self._summary = self.snapshot()
        return self._summary

    def snapshot(self) -> RecordSummary:
        """Counts so far (the recording goes on)."""
        with self._lock:
            return RecordSummary(
                self._parts[0] if self._parts else self.path,
                self._gaps,
                dict(self._designs),
                self._invalid,
                time.time() - self._t0,
                list(self._parts),
            )

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ------------------------------------------------------------------ reading


@dataclass
class McapMessage:
    """One message read back: channel topic, vehicle, telemetry topic, payload, times (ns)."""

    key_expr: str
    vehicle: str
    topic: str
    payload: dict[str, Any]
    log_time_ns: int
    schema_name: str


@dataclass
class Recording:
    """A whole recording read back (:func:`read_mcap`).

    Attributes:
        messages: every complete message, in file order.
        designs: design summary per vehicle.
        gaps: counts and gaps recomputed from the file.
        schemas: schema name -> JSON Schema.
        truncated: the file ended without a footer (recorder killed): what is
            listed is everything up to the last complete chunk.
    """

    messages: list[McapMessage]
    designs: dict[str, dict[str, Any]]
    gaps: GapTracker
    schemas: dict[str, dict[str, Any]]
    truncated: bool

    def of(self, vehicle: str, topic: str) -> list[dict[str, Any]]:
        """Payloads of one vehicle's topic, in order."""
        return [m.payload for m in self.messages if m.vehicle == vehicle and m.topic == topic]

    def vehicles(self) -> list[str]:
        """Vehicle ids in the recording, sorted."""
        return sorted({m.vehicle for m in self.messages} | set(self.designs))


def iter_mcap(path: str | Path) -> Iterator[tuple[str, Any]]:
    """Yield ``("schema"|"channel"|"message"|"truncated", record)`` in file order.

    A file cut short (no footer, partial last chunk) ends with one
    ``("truncated", error)`` item instead of raising.
    """
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    yield "schema", rec
                elif isinstance(rec, Channel):
                    yield "channel", rec
                elif isinstance(rec, Message):
                    yield "message", rec
        except (McapError, EOFError, ValueError, OSError, RuntimeError, struct.error) as exc:
            yield "truncated", exc


def read_mcap(path: str | Path) -> Recording:
    """Read a telemetry MCAP file (complete or cut short) back into memory."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[McapMessage] = []
    designs: dict[str, dict[str, Any]] = {}
    gaps = GapTracker()
    truncated = False
    for kind, rec in iter_mcap(path):
        if kind == "schema":
            schemas[rec.id] = rec
        elif kind == "channel":
            channels[rec.id] = rec
        elif kind == "truncated":
            truncated = True
            log.warning("%s ends early (%s); read up to the last complete chunk", path, rec)
        else:
            ch = channels[rec.channel_id]
            if ch.topic.startswith(foxglove_scene.TOPIC_PREFIX):
                continue  # the scene drawn from the telemetry, not telemetry
            vid, topic = schema.parse_key(ch.topic)
            payload = json.loads(rec.data)
            if topic == schema.DESIGN_TOPIC:
                designs[vid] = payload
                continue
            sch = schemas.get(ch.schema_id)
            messages.append(
                McapMessage(ch.topic, vid, topic, payload, rec.log_time, sch.name if sch else "")
            )
            if isinstance(payload.get("seq"), int):
                gaps.add(vid, topic, payload["seq"])
    return Recording(
        messages,
        designs,
        gaps,
        {s.name: json.loads(s.data) for s in schemas.values() if s.data},
        truncated,
    )
