"""TelemetryBus without a network: a fake Zenoh session records what is put."""

from __future__ import annotations

import os
import threading
import time
from typing import Any

import numpy as np
import pytest

from companion.telemetry import schema
from companion.telemetry.bus import NullTelemetry, TelemetryBus
from companion.telemetry.config import TelemetryConfig, peer_config_dict

pytestmark = pytest.mark.timeout(30)


class FakePublisher:
    def __init__(self, session: FakeSession, key: str, kwargs: dict[str, Any]) -> None:
        self.session, self.key, self.kwargs = session, key, kwargs

    def put(self, data: bytes) -> None:
        self.session.gate.wait()
        with self.session.lock:
            self.session.puts.append((self.key, schema.decode(data)))

    def undeclare(self) -> None:
        pass


class FakeSession:
    def __init__(self) -> None:
        self.puts: list[tuple[str, dict[str, Any]]] = []
        self.lock = threading.Lock()
        self.gate = threading.Event()
        self.gate.set()
        self.publishers: dict[str, FakePublisher] = {}

    def declare_publisher(self, key: str, **kwargs: Any) -> FakePublisher:
        p = self.publishers[key] = FakePublisher(self, key, kwargs)
        return p

    def of(self, topic: str) -> list[dict[str, Any]]:
        with self.lock:
            return [p for k, p in self.puts if k.endswith("/" + topic)]


def loop_fields(k: int) -> dict[str, Any]:
    return dict(
        steps=k,
        step_us=1.0,
        period_us=2000.0,
        jitter_us=0.0,
        deadline_misses=0,
        rx_messages=k,
        rx_rejected=0,
        tx_messages=k,
        failsafe=False,
    )


def make_bus(session: FakeSession, **cfg: Any) -> TelemetryBus:
    return TelemetryBus("tri-1", TelemetryConfig(**cfg), session=session)  # type: ignore[arg-type]


def test_publishers_are_reliable_blocking_with_encoding() -> None:
    import zenoh

    s = FakeSession()
    make_bus(s).close()
    assert sorted(s.publishers) == sorted(f"ffb/tri-1/{t}" for t in schema.TOPICS)
    kw = s.publishers["ffb/tri-1/state"].kwargs
    assert str(kw["encoding"]) == schema.ENCODING
    assert kw["congestion_control"] == zenoh.CongestionControl.BLOCK
    assert kw["reliability"] == zenoh.Reliability.RELIABLE
    assert kw["express"] is False and kw["priority"] == zenoh.Priority.DATA


def test_express_and_priority_reach_every_publisher() -> None:
    import zenoh

    s = FakeSession()
    make_bus(s, express=True, priority="real_time").close()
    for kw in (p.kwargs for p in s.publishers.values()):
        assert kw["express"] is True and kw["priority"] == zenoh.Priority.REAL_TIME
    with pytest.raises(ValueError, match="priority must be one of"):
        TelemetryConfig(priority="urgent")


def test_decimation_in_plant_time() -> None:
    s = FakeSession()
    bus = make_bus(s)
    dt = 1.0 / 500.0
    for k in range(500):  # one second of plant time at 500 Hz
        t = k * dt
        bus.publish(
            "state",
            t,
            attitude=[0.0] * 3,
            rates=[0.0] * 3,
            position=[0.0] * 3,
            velocity=[0.0] * 3,
            actuator_state=[],
        )
        bus.publish("loop", t, **loop_fields(k))
    bus.close()
    assert len(s.of("state")) == 500
    loop_t = [p["t"] for p in s.of("loop")]
    # 10 Hz: t = 0, 0.1, ..., 0.9 (every 50th step)
    assert loop_t == pytest.approx([0.1 * i for i in range(10)], abs=1e-12)
    assert [p["seq"] for p in s.of("loop")] == list(range(10))
    st = bus.stats()
    assert st.decimated == 490 and st.enqueued == 510 and st.sent == 510 and st.dropped == 0


def test_wants_says_exactly_what_publish_would_queue() -> None:
    """wants(topic, t) is True exactly for the calls publish() queues (not decimates)."""
    s = FakeSession()
    bus = make_bus(s, rates_hz={"state": 2.0})
    times = [k * 0.004 for k in range(300)] + [0.0, 0.3, 0.5, 0.504]  # a restart at 0.0
    said: dict[str, list[bool]] = {"loop": [], "state": [], "events": []}
    queued: dict[str, list[bool]] = {"loop": [], "state": [], "events": []}
    for t in times:
        for topic, fields in (
            ("loop", loop_fields(0)),
            ("state", dict(attitude=[], rates=[], position=[], velocity=[], actuator_state=[])),
            ("events", dict(kind="waiting", detail="-", count=1)),
        ):
            said[topic].append(bus.wants(topic, t))
            before = bus.stats().enqueued
            bus.publish(topic, t, **fields)
            queued[topic].append(bus.stats().enqueued > before)
    assert said == queued
    assert sum(queued["loop"]) == 12 + 3 and sum(queued["state"]) == 3 + 2  # 10 Hz, 2 Hz
    assert all(said["events"])  # never decimated
    assert bus.wants("no_such_topic", 0.0)  # publish() counts it as an error
    bus.close()
    assert not bus.wants("events", 9.0)  # closed: nothing more is queued


def test_rate_override_and_plant_time_restart() -> None:
    s = FakeSession()
    bus = make_bus(s, rates_hz={"state": 2.0, "loop": None})
    for k in range(10):  # 0.0 .. 0.9 s at 10 Hz
        bus.publish(
            "state", k * 0.1, attitude=[], rates=[], position=[], velocity=[], actuator_state=[]
        )
        bus.publish("loop", k * 0.1, **loop_fields(k))
    bus.publish(
        "state", 0.0, attitude=[], rates=[], position=[], velocity=[], actuator_state=[]
    )  # new run
    bus.close()
    assert [p["t"] for p in s.of("state")] == pytest.approx([0.0, 0.5, 0.0])
    assert len(s.of("loop")) == 10


def test_events_never_decimated() -> None:
    s = FakeSession()
    bus = make_bus(s, rates_hz={"events": 1.0})
    for k in range(5):
        bus.publish("events", 1.0, kind="saturation", detail="motor3", count=k + 1)
    bus.close()
    assert [p["count"] for p in s.of("events")] == [1, 2, 3, 4, 5]


def test_numpy_fields_are_copied_at_publish() -> None:
    s = FakeSession()
    s.gate.clear()  # hold the publisher thread so the buffer is mutated before encoding
    bus = make_bus(s)
    buf = np.array([1.0, 2.0, 3.0])
    bus.publish("reference", 0.0, channels=["roll", "pitch", "yaw"], r=buf)
    buf[:] = -7.0
    s.gate.set()
    bus.close()
    (p,) = s.of("reference")
    assert p["r"] == [1.0, 2.0, 3.0]
    assert schema.validate("reference", p) == []


def test_never_raises_and_counts_errors() -> None:
    s = FakeSession()
    bus = make_bus(s)
    bus.publish("no-such-topic", 0.0, x=1)
    bus.publish("events", 0.0, kind="saturation", detail=object(), count=1)  # not encodable
    bus.publish("events", "not a time")  # type: ignore[arg-type]
    bus.publish("events", 0.1, kind="link_lost", detail="ok", count=1)
    bus.close()
    assert bus.stats().errors == 3
    assert [(p["seq"], p["kind"]) for p in s.of("events")] == [
        (1, "link_lost")
    ]  # seq 0 was lost: a gap downstream
    bus.publish("events", 0.2, kind="link_lost", detail="after close", count=2)  # ignored, no raise


class SlowSession(FakeSession):
    """Puts that take ``put_s`` each (the publisher thread sleeps: a slow network)."""

    def __init__(self, put_s: float) -> None:
        super().__init__()
        self.put_s = put_s

    def declare_publisher(self, key: str, **kwargs: Any) -> FakePublisher:
        p = super().declare_publisher(key, **kwargs)
        put = p.put

        def slow_put(data: bytes) -> None:
            time.sleep(self.put_s)
            put(data)

        p.put = slow_put  # type: ignore[method-assign]
        return p


@pytest.mark.parametrize("wait", [False, True])
def test_make_room_lets_a_producer_that_may_wait_lose_nothing(wait: bool) -> None:
    """A producer far faster than the publisher thread (a lockstep loop) overflows a small
    queue; with make_room() after each burst it waits instead and nothing is dropped."""
    s = SlowSession(put_s=0.001)
    bus = make_bus(s, queue_size=64)
    for k in range(400):
        bus.publish("events", k * 0.004, kind="waiting", detail="-", count=k)
        if wait and k % 4 == 3:  # a step's burst
            assert bus.make_room()
            assert len(bus._queue) <= 32  # never more than half full after it
    bus.close()
    st = bus.stats()
    if wait:
        assert st.dropped == 0 and [p["count"] for p in s.of("events")] == list(range(400))
    else:
        assert st.dropped > 0 and len(s.of("events")) == 400 - st.dropped


def test_make_room_gives_up_on_a_stuck_publisher_thread() -> None:
    s = FakeSession()
    s.gate.clear()  # every put blocks: a stalled subscriber under congestion control BLOCK
    bus = make_bus(s, queue_size=16)
    for k in range(16):
        bus.publish("events", 0.0, kind="waiting", detail="-", count=k)
    t0 = time.monotonic()
    assert bus.make_room(timeout_s=0.2) is False
    assert 0.2 <= time.monotonic() - t0 < 2.0
    assert NullTelemetry().make_room() is True
    s.gate.set()
    bus.close()


@pytest.mark.parametrize("policy", ["drop_oldest", "drop_newest"])
def test_full_queue_drops_are_counted_and_chosen_by_policy(policy: str) -> None:
    s = FakeSession()
    s.gate.clear()  # the publisher thread blocks in its first put, like a stalled network
    bus = make_bus(s, queue_size=10, overflow=policy)
    bus.publish("events", 0.0, kind="saturation", detail="", count=0)
    deadline = time.monotonic() + 5
    while bus.stats().enqueued and len(bus._queue) and time.monotonic() < deadline:
        time.sleep(0.001)  # wait until the thread has taken seq 0 and blocks on it
    for k in range(1, 31):
        bus.publish("events", 0.0, kind="saturation", detail="", count=k)
    assert bus.stats().dropped == 20
    s.gate.set()
    bus.close()
    seqs = [p["seq"] for p in s.of("events")]
    expected_tail = list(range(21, 31)) if policy == "drop_oldest" else list(range(1, 11))
    assert seqs == [0] + expected_tail


def test_close_sends_what_is_queued() -> None:
    s = FakeSession()
    bus = TelemetryBus("tri-1", TelemetryConfig(flush_interval_s=0.5), session=s)  # type: ignore[arg-type]
    for k in range(100):
        bus.publish("events", float(k), kind="saturation", detail="", count=k)
    t0 = time.monotonic()
    bus.close()
    assert time.monotonic() - t0 < 0.4  # close() does not wait for the next poll
    assert [p["seq"] for p in s.of("events")] == list(range(100))


def test_null_telemetry_has_the_same_api() -> None:
    n = NullTelemetry()
    n.publish("state", 0.0, attitude=[1.0])
    n.serve_design({"mode": "ffb"})
    assert n.stats().sent == 0
    n.close()
    assert n.wants("state", 0.0) is False

    class Probe(NullTelemetry):  # a stand-in that overrides publish() gets every message
        enabled = True

    assert Probe().wants("loop", 0.0) is True
    for name in ("publish", "wants", "flush", "serve_design", "close", "stats"):
        assert callable(getattr(TelemetryBus, name)) and callable(getattr(NullTelemetry, name))


def test_config_validation_and_peer_defaults() -> None:
    with pytest.raises(ValueError, match="queue_size"):
        TelemetryConfig(queue_size=0)
    with pytest.raises(ValueError, match="overflow"):
        TelemetryConfig(overflow="block")
    with pytest.raises(ValueError, match="unknown topic 'stat'"):
        TelemetryConfig(rates_hz={"stat": 10.0})
    with pytest.raises(ValueError, match="> 0 Hz"):
        TelemetryConfig(rates_hz={"state": 0.0})
    with pytest.raises(ValueError, match="list of locator"):
        TelemetryConfig(listen="tcp/127.0.0.1:7447")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="flush_interval_s"):
        TelemetryConfig(flush_interval_s=0.0)
    cfg = TelemetryConfig()
    assert (
        cfg.rate_hz("state") is None
        and cfg.rate_hz("loop") == 10.0
        and cfg.rate_hz("events") is None
    )
    d = peer_config_dict(["tcp/127.0.0.1:1234"], [])
    assert d["mode"] == "peer" and d["scouting"]["multicast"]["enabled"] is False
    lb = TelemetryConfig.loopback(1234, listen=False)
    assert lb.listen == [] and lb.connect == ["tcp/127.0.0.1:1234"]


def test_sequence_numbers_stay_exact_with_several_publishing_threads() -> None:
    s = FakeSession()
    bus = make_bus(s, queue_size=100_000)
    sys_switch = __import__("sys").getswitchinterval()
    __import__("sys").setswitchinterval(1e-6)  # provoke thread switches inside publish()
    try:
        threads = [
            threading.Thread(
                target=lambda: [
                    bus.publish("events", 0.0, kind="saturation", detail="", count=0)
                    for _ in range(2000)
                ]
            )
            for _ in range(4)
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        __import__("sys").setswitchinterval(sys_switch)
    bus.close()
    assert sorted(p["seq"] for p in s.of("events")) == list(range(8000))


def _delivery_delays(
    bus: TelemetryBus, s: FakeSession, bursts: int, flush: bool = False
) -> list[float]:
    """Seconds from the first publish() of each burst of 5 to its last message's put
    (``flush``: each burst ends with ``bus.flush()``, as the control loop's steps do)."""
    delays = []
    for k in range(bursts):
        t0 = time.monotonic()
        for _ in range(5):
            bus.publish("events", float(k), kind="saturation", detail="", count=k)
        if flush:
            bus.flush()
        while len(s.of("events")) < 5 * (k + 1) and time.monotonic() - t0 < 5.0:
            time.sleep(0.0002)
        delays.append(time.monotonic() - t0)
        time.sleep(0.002)  # the rest of the loop's period: the publisher thread goes idle
    return delays


def test_publish_wakes_the_publisher_thread_at_once() -> None:
    """Woken (the default): every burst goes out at once, not after a poll or the
    thread's 50 ms safety timeout (a lost wake-up would show as ~50 ms)."""
    s = FakeSession()
    bus = make_bus(s, flush_interval_s=1.0)  # no poll with a wake
    try:
        delays = _delivery_delays(bus, s, 100)
    finally:
        bus.close()
    assert float(np.median(delays)) < 0.010, f"median {np.median(delays) * 1e3:.1f} ms"
    assert [p["seq"] for p in s.of("events")] == list(range(500))


def test_after_a_flush_the_wake_up_is_flush_s_not_publish_s() -> None:
    """A caller that calls flush() after its bursts (the loop): publish() stops waking the
    publisher thread (no futex wake inside it), flush() wakes it once per burst, and
    every burst still goes out at once (a lost wake-up would show as the 50 ms timeout)."""
    s = FakeSession()
    bus = make_bus(s, flush_interval_s=1.0)
    wakes: list[str] = []
    wake = bus._wake

    def counted() -> None:
        wakes.append("flush" if bus._flushed_by_caller else "publish")
        wake()

    bus._wake = counted  # type: ignore[method-assign]
    try:
        delays = _delivery_delays(bus, s, 50, flush=True)
    finally:
        bus.close()
    # only before the first flush() may publish() have woken the thread
    assert "publish" not in wakes[1:], wakes
    assert 40 <= wakes.count("flush") <= 50  # once per burst that found the thread asleep
    assert float(np.median(delays)) < 0.010, f"median {np.median(delays) * 1e3:.1f} ms"
    assert [p["seq"] for p in s.of("events")] == list(range(250))


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policy")
@pytest.mark.parametrize("batch", [True, False])
def test_publisher_thread_scheduling_policy(batch: bool) -> None:
    """SCHED_BATCH on the publisher thread only (default), never on the caller's thread."""
    s = FakeSession()
    before = os.sched_getscheduler(0)
    bus = make_bus(s, batch_thread=batch)
    try:
        bus.publish("events", 0.0, kind="saturation", detail="", count=1)
        bus.flush()
        deadline = time.monotonic() + 5.0
        while not s.of("events") and time.monotonic() < deadline:  # the thread has started
            time.sleep(0.001)
        tid = bus._thread.native_id
        assert tid is not None
        assert (os.sched_getscheduler(tid) == os.SCHED_BATCH) is batch
        assert os.sched_getscheduler(0) == before
    finally:
        bus.close()
    assert TelemetryConfig().batch_thread is True


def test_flush_never_raises_and_the_null_bus_has_it() -> None:
    s = FakeSession()
    bus = make_bus(s)
    bus.close()
    bus.flush()  # closed: nothing to do, no error
    NullTelemetry().flush()


def test_polled_publisher_thread_is_not_woken_by_publish() -> None:
    """wake_on_publish=False: the thread looks at the queue every flush_interval_s only."""
    s = FakeSession()
    bus = make_bus(s, wake_on_publish=False, flush_interval_s=0.3)
    try:
        delays = _delivery_delays(bus, s, 5)
    finally:
        bus.close()
    assert min(delays) > 0.1  # waited for the next poll (0.3 s apart), woken by nothing
    assert [p["seq"] for p in s.of("events")] == list(range(25))
