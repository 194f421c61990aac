"""A lockstep flight's telemetry: every message the contract promises, the same with the
bus's ``wants()`` shortcut as without it.

The loop builds the 10 Hz ``loop`` topic's fields only when the bus says it would send
that message (:meth:`TelemetryBus.wants`); a telemetry object without ``wants`` gets
every step's fields and decimates them itself. Both flights here go through a real
:class:`TelemetryBus` (on a stand-in Zenoh session that decodes every put), with the
plant in process: the decoded messages must be the same, but for the wall-time stamp
and the timing fields of ``loop``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

from companion.commands import demo
from companion.telemetry import schema
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig

pytestmark = pytest.mark.timeout(120)

DURATION_S = 1.0
STEPS = 251  # t = 0 .. 1 s at 250 Hz
#: fields that measure the machine (wall clock), not the flight; the link's message counts
#: too, since the HEARTBEATs and the plant's status reports go once a second of wall time
TIMING = {"wall", "step_us", "period_us", "jitter_us", "rx_messages", "tx_messages"}


class _Publisher:
    def __init__(self, session: _Session, key: str) -> None:
        self.session, self.key = session, key

    def put(self, data: bytes) -> None:
        if self.session.put_s:
            time.sleep(self.session.put_s)
        with self.session.lock:
            self.session.puts.append((schema.parse_key(self.key)[1], schema.decode(data)))

    def undeclare(self) -> None:
        pass


class _Session:
    """A Zenoh session stand-in: keeps every put, decoded, in order."""

    def __init__(self, put_s: float = 0.0) -> None:
        self.puts: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()
        self.put_s = put_s  # each put takes this long (s): a slow network

    def declare_publisher(self, key: str, **_: Any) -> _Publisher:
        return _Publisher(self, key)

    def declare_queryable(self, key: str, handler: Any) -> _Publisher:
        return _Publisher(self, key)


class _WithoutWants:
    """The bus without its ``wants()``: the loop builds every message's fields."""

    enabled = True

    def __init__(self, bus: TelemetryBus) -> None:
        self._bus = bus

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        self._bus.publish(topic, plant_time_s, **fields)

    def flush(self) -> None:
        self._bus.flush()

    def serve_design(self, summary: dict[str, Any]) -> None:
        self._bus.serve_design(summary)


def _fly(
    wrap: bool, put_s: float = 0.0, queue_size: int = 8192
) -> tuple[list[tuple[str, dict[str, Any]]], Any]:
    args = demo.parse_demo_arguments(["demo", "--lockstep", "--duration", str(DURATION_S)])
    cfg = demo.loop_config(args)
    extra, start = demo.plant_model_options(args)
    session = _Session(put_s)
    # reliable=False: no delivery barrier to ask recorders about (there are none)
    config = TelemetryConfig(reliable=False, queue_size=queue_size)
    bus = TelemetryBus("trirotor-1", config, session=session)  # type: ignore[arg-type]
    try:
        demo.run_scenario(
            cfg,
            uncertainty="none",
            disturbance="none",
            seed=args.seed,
            label="nominal",
            telemetry=_WithoutWants(bus) if wrap else bus,
            trajectory=demo.trajectory_from_args(args),
            plant_extra=tuple(extra),
            initial_position=start,
            in_process=True,
        )
    finally:
        bus.close()
    return session.puts, bus.stats()


def _untimed(puts: list[tuple[str, dict[str, Any]]]) -> list[tuple[str, dict[str, Any]]]:
    """The messages but for their timing fields and the ``vehicle`` topic (the plant's
    status report, once a second of wall time: a slower flight has more)."""
    return [
        (topic, {k: v for k, v in p.items() if k not in TIMING})
        for topic, p in puts
        if topic != "vehicle"
    ]


def test_the_loop_topic_is_built_only_when_sent_and_nothing_else_changes():
    direct, stats = _fly(wrap=False)
    wrapped, wrapped_stats = _fly(wrap=True)
    assert stats.dropped == stats.errors == 0 and stats.sent == len(direct)
    by_topic = {t: [p for topic, p in direct if topic == t] for t in schema.TOPICS}
    for topic in ("state", "reference", "error", "actuators"):  # every step, seq 0, 1, 2 ...
        assert [p["seq"] for p in by_topic[topic]] == list(range(STEPS)), topic
        assert [round(p["t"] * 250) for p in by_topic[topic]] == list(range(STEPS)), topic
    loop = by_topic["loop"]
    assert [round(p["t"] * 10, 6) for p in loop] == list(range(11))  # 10 Hz of plant time
    assert [p["steps"] for p in loop] == [1 + 25 * k for k in range(11)]
    assert set(loop[0]) == {"schema", "seq", "t", "wall", *schema.TOPICS["loop"].field_names}
    assert all(type(s) is bool for p in by_topic["actuators"] for s in p["saturated"])
    # the shortcut only skips work: the same messages, in the same order
    assert _untimed(wrapped) == _untimed(direct)
    # with wants() no message is built to be dropped; without it the loop topic's other
    # 240 steps reach the bus and are decimated there
    assert stats.decimated == 0 and wrapped_stats.decimated == STEPS - 11


def test_a_lockstep_loop_waits_for_a_slow_publisher_instead_of_dropping():
    """A queue of 64 messages and puts of 1 ms: the loop (about 4 messages per step,
    far faster) would overflow it; in lockstep it waits for the publisher thread."""
    direct, _ = _fly(wrap=False)
    slow, stats = _fly(wrap=False, put_s=0.001, queue_size=64)
    assert stats.dropped == 0 and stats.sent == len(slow)
    assert _untimed(slow) == _untimed(direct)  # every message, in order
    # the same loop without make_room() (a telemetry object that lacks it) drops
    _, dropping = _fly(wrap=True, put_s=0.001, queue_size=64)
    assert dropping.dropped > 0
