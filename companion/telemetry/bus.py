"""The companion's telemetry publisher: never blocks, never raises.

``publish()`` runs on the control loop's thread and only decimates, stamps
(sequence number, wall time) and appends to a bounded in-memory queue. A
background thread drains the queue, encodes (:mod:`schema`) and puts to
Zenoh with reliable transport and congestion control BLOCK, so a slow
subscriber back-pressures only that thread; when the queue is full messages
are dropped (oldest first by default), counted, and show downstream as
sequence gaps. The loop's timing is the same with no subscriber, a fast one,
or one that stalls.

Usage (see ``docs/CONTRACTS.md``)::

    bus = TelemetryBus(vehicle_id="trirotor-1", config=TelemetryConfig())
    bus.publish("state", t, attitude=[...], rates=[...], ...)
    bus.flush()  # optional: done publishing for now (see flush())
    bus.serve_design(summary)
    bus.close()
"""

from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from companion.telemetry import schema
from companion.telemetry.config import TelemetryConfig, open_session

log = logging.getLogger(__name__)

#: a closing bus stops waiting for a recorder that recorded nothing new for this long, s
STALL_S = 5.0
#: the longest a woken publisher thread sleeps between looks at its queue (a lost
#: wake-up costs no more), s
WAKE_PATIENCE_S = 0.05
#: :meth:`TelemetryBus.make_room` waits at most this long for the publisher thread, s
MAKE_ROOM_WAIT_S = 1.0


@dataclass
class BusStats:
    """Counters of one bus (messages).

    Attributes:
        enqueued: accepted by publish() after decimation.
        decimated: skipped by publish() because of the topic's rate.
        dropped: removed from a full queue (each leaves a sequence gap).
        sent: put to Zenoh by the publisher thread.
        errors: publish() calls or encodings that failed (logged once per topic).
        seq: next sequence number per topic.
    """

    enqueued: int
    decimated: int
    dropped: int
    sent: int
    errors: int
    seq: dict[str, int]


def _batch_policy() -> None:
    """The calling thread under ``SCHED_BATCH`` (Linux; elsewhere, or refused: unchanged)."""
    policy = getattr(os, "SCHED_BATCH", None)
    if policy is None:
        return
    try:
        os.sched_setscheduler(threading.get_native_id(), policy, os.sched_param(0))
    except OSError as exc:
        log.info("telemetry: publisher thread keeps its scheduling policy (%s)", exc)


class NullTelemetry:
    """Same API as :class:`TelemetryBus`, publishes nothing (telemetry off)."""

    session: zenoh.Session | None = None
    vehicle_id: str = ""
    #: Whether publishing reaches anyone: the loop builds its per-step topics only when
    #: it does (a stand-in that overrides :meth:`publish` sets it to ``True``).
    enabled: bool = False

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        """Do nothing."""

    def wants(self, topic: str, plant_time_s: float) -> bool:
        """:attr:`enabled`: a stand-in that overrides :meth:`publish` gets every message."""
        return self.enabled

    def flush(self) -> None:
        """Do nothing."""

    def make_room(self) -> bool:
        """Do nothing (True: there is room)."""
        return True

    def serve_design(self, summary: dict[str, Any]) -> None:
        """Do nothing."""

    def stats(self) -> BusStats:
        """All-zero counters."""
        return BusStats(0, 0, 0, 0, 0, {})

    def close(self) -> None:
        """Do nothing."""

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TelemetryBus:
    """Publishes one vehicle's telemetry on ``ffb/<vehicle_id>/<topic>``.

    Args:
        vehicle_id: the vehicle's key segment (no ``/ * $ ? # @`` or spaces).
        config: rates, queue bound, overflow policy, Zenoh network.
        session: an open Zenoh session to use instead of opening one from
            ``config`` (the bus does not close a session it did not open).
    """

    enabled: bool = True

    def __init__(
        self,
        vehicle_id: str,
        config: TelemetryConfig | None = None,
        *,
        session: zenoh.Session | None = None,
    ) -> None:
        self.vehicle_id = schema.validate_vehicle_id(vehicle_id)
        self.config = config or TelemetryConfig()
        self._own_session = session is None
        self.session: zenoh.Session | None = (
            session if session is not None else open_session(self.config)
        )
        self._period: dict[str, float | None] = {}
        for name in schema.TOPICS:
            rate = self.config.rate_hz(name)
            self._period[name] = None if rate is None else 1.0 / rate
        self._last_t: dict[str, float] = {name: -math.inf for name in schema.TOPICS}
        self._seq: dict[str, int] = {name: 0 for name in schema.TOPICS}
        self._queue: collections.deque[tuple[str, int, float, float, dict[str, Any]]] = (
            collections.deque()
        )
        self._maxlen = self.config.queue_size
        self._drop_oldest = self.config.overflow == "drop_oldest"
        # held while the publisher thread sleeps; publish() releases it to wake the thread
        self._signal = threading.Lock()
        self._signal.acquire()
        self._idle = False  # the publisher thread has drained the queue and sleeps
        # the caller calls flush() when it is done publishing (the loop, before it waits for
        # the next frame): from the first call on, publish() leaves the wake-up to flush()
        self._flushed_by_caller = False
        self._lock = threading.Lock()
        self._closing = False
        self._closed = False
        self._enqueued = self._decimated = self._dropped = self._sent = self._errors = 0
        self._last_sent: dict[str, int] = {}  # topic -> sequence number of its last put
        self._warned: set[str] = set()
        self._design: bytes | None = None
        self._queryable: Any = None
        reliable = self.config.reliable
        self._publishers = {
            name: self.session.declare_publisher(
                schema.key(self.vehicle_id, name),
                encoding=zenoh.Encoding(schema.ENCODING),
                congestion_control=zenoh.CongestionControl.BLOCK
                if reliable
                else zenoh.CongestionControl.DROP,
                reliability=zenoh.Reliability.RELIABLE
                if reliable
                else zenoh.Reliability.BEST_EFFORT,
                express=self.config.express,
                priority=getattr(zenoh.Priority, self.config.priority.upper()),
            )
            for name in schema.TOPICS
        }
        self._thread = threading.Thread(
            target=self._run, name=f"telemetry-{vehicle_id}", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------ loop side

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        """Queue one message of ``topic`` at plant time ``plant_time_s`` (s).

        ``fields`` are the topic's fields (:data:`schema.TOPICS`); numpy arrays
        and scalars are converted to lists/numbers here, so the caller may
        reuse its buffers. Never blocks, never raises: unknown topics and bad
        values are counted and logged once.
        """
        try:
            if self._closing:
                return
            if topic not in self._period:
                self._fail(
                    topic, f"unknown telemetry topic {topic!r}; known: {sorted(schema.TOPICS)}"
                )
                return
            period = self._period[topic]
            t = float(plant_time_s)
            if period is not None:
                last = self._last_t[topic]
                # t < last: a new run restarted plant time, publish at once.
                if last <= t < last + period - 1e-9:
                    self._decimated += 1
                    return
            self._last_t[topic] = t
            for k, v in fields.items():
                if hasattr(v, "tolist"):
                    fields[k] = v.tolist()
            q = self._queue
            with (
                self._lock
            ):  # uncontended from the loop thread; keeps seq exact if others publish too
                seq = self._seq[topic]
                self._seq[topic] = seq + 1
                if len(q) >= self._maxlen:
                    self._dropped += 1
                    if not self._drop_oldest:
                        return
                    try:
                        q.popleft()
                    except IndexError:  # the publisher thread emptied it meanwhile
                        pass
                q.append((topic, seq, t, time.time(), fields))
                self._enqueued += 1
            if self._idle and not self._flushed_by_caller:
                self._wake()  # the first message since the publisher thread ran out of work
        except Exception as exc:  # never raise into the control loop
            self._fail(topic, f"publish({topic!r}) failed: {exc!r}")

    def wants(self, topic: str, plant_time_s: float) -> bool:
        """Whether :meth:`publish` would queue ``topic`` at plant time ``plant_time_s`` (s) now.

        False when the topic's rate decimates that time or the bus is closing; True
        for an unknown topic (publish() counts it as an error). For a caller whose
        fields cost something to build: it builds them only for a message that is
        sent (the loop's 10 Hz ``loop`` topic). Never raises; it changes nothing.
        """
        try:
            if self._closing:
                return False
            period = self._period.get(topic)
            if period is None:
                return True
            last = self._last_t[topic]
            t = float(plant_time_s)
            return not (last <= t < last + period - 1e-9)
        except Exception:  # a bad time: let publish() count it
            return True

    def flush(self) -> None:
        """Hand what publish() queued to the publisher thread now; never blocks, never raises.

        For a caller that publishes in bursts and then waits (the control loop, before
        it waits for the next frame): once it has called this, publish() no longer
        wakes the publisher thread itself, so the wake-up (a futex wake, and the
        context switches it may cause) falls here, where the caller is about to wait
        anyway, instead of inside its first publish() of each burst. Only with
        ``wake_on_publish`` (the polled thread needs no wake-up).
        """
        try:
            self._flushed_by_caller = True
            if self._idle and self._queue:
                self._wake()
        except Exception as exc:  # never raise into the control loop
            self._fail("flush", f"flush() failed: {exc!r}")

    def make_room(self, timeout_s: float = MAKE_ROOM_WAIT_S) -> bool:
        """For a caller that may wait (a lockstep loop, whose plant waits for it): when the
        queue is more than half full, wait until the publisher thread has brought it down to a
        quarter, at most ``timeout_s`` (s). Returns whether there is room; never raises.

        A lockstep flight publishes as fast as the loop runs (about 25,000 messages a
        second of wall time at 30x real time); a publisher thread that gets too little of
        the machine (the loop holds the GIL, the machine is loaded) would otherwise let the
        queue fill and drop messages. Waiting here slows the flight, never its figures. A
        real-time loop must not call this (publish() never blocks).
        """
        try:
            q, half = self._queue, self._maxlen // 2
            if len(q) <= half:
                return True
            quarter = self._maxlen // 4
            deadline = time.monotonic() + timeout_s
            self._wake()
            while len(q) > quarter:
                if self._closing or not self._thread.is_alive() or time.monotonic() > deadline:
                    return False
                time.sleep(0.0002)  # gives the publisher thread the GIL
            return True
        except Exception as exc:  # never raise into the control loop
            self._fail("make_room", f"make_room() failed: {exc!r}")
            return True

    def _wake(self) -> None:
        """Wake the sleeping publisher thread (it has drained the queue)."""
        self._idle = False
        try:
            self._signal.release()
        except RuntimeError:  # already released by another publishing thread
            pass

    def _fail(self, topic: str, message: str) -> None:
        self._errors += 1
        if topic not in self._warned:
            self._warned.add(topic)
            log.warning(
                "telemetry %s: %s (further errors on this topic counted, not logged)",
                self.vehicle_id,
                message,
            )

    # ------------------------------------------------------ publisher thread

    def _run(self) -> None:
        # Woken (the default): sleeps on a lock that publish() releases when it queues
        # the first message after this thread ran out of work - one release per burst
        # of the loop, no polling delay. This thread wants the GIL only then, and gets
        # it when the loop thread next blocks (waiting for the next frame), so it does
        # not cut into the loop's publish burst. Polled (wake_on_publish=False): looks
        # at the queue every flush_interval_s and is never woken by publish().
        if self.config.batch_thread:
            _batch_policy()
        q = self._queue
        signal = self._signal
        encode = schema.payload_encoder()  # this thread's own encoder, its buffer reused
        woken = self.config.wake_on_publish
        patience = WAKE_PATIENCE_S if woken else self.config.flush_interval_s
        while True:
            while q:
                try:
                    topic, seq, t, wall, fields = q.popleft()
                except IndexError:
                    break
                try:
                    data = encode(seq, t, wall, fields)
                    self._publishers[topic].put(data)
                    self._sent += 1
                    self._last_sent[topic] = seq
                except Exception as exc:
                    self._fail(topic, f"encoding or sending seq {seq} failed: {exc!r}")
            if self._closing:
                if not q:
                    return
                continue
            if woken:
                self._idle = True
                if q:  # queued between the drain and the flag: no release is coming for it
                    self._idle = False
                    continue
            signal.acquire(timeout=patience)  # close() releases it too
            self._idle = False

    # -------------------------------------------------------------- design

    def serve_design(self, summary: dict[str, Any]) -> None:
        """Answer queries on ``ffb/<vehicle_id>/design`` with ``summary`` (JSON).

        Call again to replace the summary. Keys used by the tools are listed in
        :data:`schema.DESIGN_SUMMARY_KEYS`.
        """
        try:
            self._design = schema.encode_design(summary)
            if self._queryable is None and self.session is not None:
                design_key = schema.key(self.vehicle_id, schema.DESIGN_TOPIC)
                self._queryable = self.session.declare_queryable(design_key, self._answer)
        except Exception as exc:
            self._fail(schema.DESIGN_TOPIC, f"serve_design failed: {exc!r}")

    def _answer(self, query: zenoh.Query) -> None:
        if self._design is not None:
            query.reply(
                schema.key(self.vehicle_id, schema.DESIGN_TOPIC),
                self._design,
                encoding=zenoh.Encoding(schema.DESIGN_ENCODING),
            )

    # --------------------------------------------------------------- admin

    def stats(self) -> BusStats:
        """Current counters."""
        return BusStats(
            self._enqueued,
            self._decimated,
            self._dropped,
            self._sent,
            self._errors,
            dict(self._seq),
        )

    def close(self, timeout_s: float = 20.0) -> None:
        """Send what is queued, wait for the recorders to have it, then undeclare and close.

        Closing a Zenoh session drops what is still on its way (queued in the
        session, in flight on the link, or received but not yet handed to the
        subscriber's callback: measured, a subscriber 2 s behind lost the last
        third of a burst). With reliable transport the bus therefore asks every
        recorder (:data:`schema.FLUSH_TOPIC`) with the last sequence number it
        sent on each topic, and closes once each has answered that it has
        recorded up to those numbers. A recorder that is catching up is waited
        for (the query reaches it behind the data, once it has read that); one
        that answers but recorded nothing new for :data:`STALL_S` is given up
        on, one that does not answer at all at the end of ``timeout_s``; either
        is named in a warning. All of it takes at most ``timeout_s`` (s).
        """
        if self._closed:
            return
        deadline = time.monotonic() + timeout_s
        self._closing = True
        try:
            self._signal.release()  # ends the publisher thread's sleep at once
        except RuntimeError:
            pass
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning(
                "telemetry %s: publisher thread still busy after %.1f s; closing anyway",
                self.vehicle_id,
                timeout_s,
            )
        elif self.config.reliable:
            self._await_recorders(deadline, timeout_s)
        self._closed = True
        for ent in (*self._publishers.values(), self._queryable):
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:  # already gone with the session
                    pass
        if self._own_session and self.session is not None:
            self.session.close()
        st = self.stats()
        log.info(
            "telemetry %s closed: %d sent, %d dropped, %d decimated, %d errors",
            self.vehicle_id,
            st.sent,
            st.dropped,
            st.decimated,
            st.errors,
        )

    def _await_recorders(self, deadline: float, timeout_s: float) -> None:
        """Ask every recorder of this vehicle to confirm, again while they catch up.

        The first round asks at once, every further one with a wait of at most
        :data:`STALL_S` (s); the rounds go on until every recorder confirms, until ``deadline`` (monotonic s;
        ``timeout_s`` after close began), or until the recorders that have not
        all yet recorded nothing new for :data:`STALL_S`.
        """
        if self.session is None or not self._last_sent:
            return
        key = schema.key(self.vehicle_id, schema.FLUSH_TOPIC)
        last = dict(self._last_sent)
        progress = -1  # messages the unconfirmed recorders had at the last answer
        progressed_at = time.monotonic()
        while True:
            remaining = max(deadline - time.monotonic(), 0.05)
            # the first round asks at once: everything, or each recorder's count to judge
            # the next rounds' progress by
            wait_s = 0.0 if progress < 0 else min(STALL_S, 0.9 * remaining)
            try:
                replies = self.session.get(
                    key,
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                    payload=schema.encode_flush_request(last, wait_s=wait_s),
                    # the query travels behind the data on the link: it reaches a recorder
                    # that is behind only once that recorder has read what came before it
                    timeout=remaining,
                )
                failed, behind = [], 0
                for reply in replies:
                    if reply.err is not None:
                        failed.append(reply.err.payload.to_string())
                    elif reply.ok is not None:
                        answer = schema.decode_flush_reply(reply.ok.payload.to_bytes())
                        if not answer["complete"]:
                            failed.append(f"it has {answer['received']} messages, not all")
                            behind += answer["received"]
            except Exception as exc:  # a session closed under us
                log.warning(
                    "telemetry %s: recorders not asked to confirm: %r", self.vehicle_id, exc
                )
                return
            if not failed:
                return
            now = time.monotonic()
            if behind > progress:
                progressed_at = now
            progress = behind
            if now >= deadline:
                why = f"did not confirm within {timeout_s:.1f} s"
                break
            if now - progressed_at >= STALL_S:
                why = f"recorded nothing new for {STALL_S:.1f} s"
                break
        log.warning(
            "telemetry %s: a recorder %s (%s); the end of this run may be missing from its recording",
            self.vehicle_id,
            why,
            ", ".join(failed),
        )

    def __enter__(self) -> TelemetryBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
