"""A loopback UDP fault proxy: link faults between two endpoints on 127.0.0.1.

::

    client  --UDP-->  proxy.address  [proxy]  --UDP-->  upstream
    client  <--UDP--  (same socket)  [proxy]  <--UDP--  (from upstream)

The client (e.g. the companion, ``udpout:`` to ``proxy.address``) sends to the
proxy's front socket; the proxy forwards through its back socket to
``upstream`` (e.g. the plant's ``udpin:`` port), and forwards what comes back
from upstream to the last client address seen. Each direction applies a
:class:`FaultConfig`: drop, duplicate, reorder, delay with jitter; :meth:`FaultProxy.cut`
drops everything in both directions for a while. Random decisions come from a
seeded generator, taken in datagram arrival order. The proxy runs in one
thread, stops by itself after ``max_duration_s``, and counts what it did.

Only loopback addresses are accepted.
"""

from __future__ import annotations

import dataclasses
import heapq
import ipaddress
import logging
import random
import selectors
import socket
import threading
import time

_log = logging.getLogger(__name__)
_MAX_DATAGRAM = 65_535


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """Faults applied to one direction of the link.

    * ``drop``: probability a datagram is dropped (0-1).
    * ``duplicate``: probability a forwarded datagram is sent twice (0-1).
    * ``reorder``: probability a datagram is held back and sent right after
      the next datagram of the same direction (or after ``reorder_hold_s``).
    * ``delay_s``: fixed delay (s); ``jitter_s``: added uniform delay in
      ``[-jitter_s, +jitter_s]`` (s), the total clamped at 0.
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    reorder_hold_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"FaultConfig.{name}={p!r}: expected a probability in [0, 1]")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not 0.0 <= v <= 10.0:
                raise ValueError(f"FaultConfig.{name}={v!r}: expected 0 <= s <= 10")


@dataclasses.dataclass
class DirectionCounters:
    """What the proxy did to the datagrams of one direction."""

    received: int = 0
    forwarded: int = 0
    """Datagrams sent on (a duplicate counts once more)."""
    dropped: int = 0
    """Dropped by the ``drop`` probability."""
    cut: int = 0
    """Dropped because the link was cut."""
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    """Datagrams given a non-zero delay."""


@dataclasses.dataclass
class ProxyCounters:
    to_upstream: DirectionCounters = dataclasses.field(default_factory=DirectionCounters)
    to_client: DirectionCounters = dataclasses.field(default_factory=DirectionCounters)


def require_loopback(addr: tuple[str, int], what: str) -> None:
    """Raise ``ValueError`` unless ``addr``'s host is a loopback IP address."""
    try:
        ok = ipaddress.ip_address(addr[0]).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{what} {addr!r}: only loopback addresses (127.0.0.0/8) are allowed")


class FaultProxy:
    """UDP proxy with link faults; a context manager running in its own thread.

    ``upstream``: ``(host, port)`` to forward the client's datagrams to.
    ``to_upstream`` / ``to_client``: faults per direction (``to_client``
    defaults to the same as ``to_upstream``). ``listen_port`` 0 picks a free
    port (see :attr:`address`). ``max_duration_s``: the proxy stops by itself
    after this long (s).
    """

    def __init__(
        self,
        upstream: tuple[str, int],
        to_upstream: FaultConfig | None = None,
        to_client: FaultConfig | None = None,
        *,
        seed: int = 0,
        listen_port: int = 0,
        max_duration_s: float = 60.0,
    ) -> None:
        require_loopback(upstream, "upstream")
        if not 0 < max_duration_s <= 3600:
            raise ValueError(f"max_duration_s={max_duration_s!r}: expected 0 < s <= 3600")
        self.upstream = (upstream[0], int(upstream[1]))
        self._faults = {
            "to_upstream": to_upstream or FaultConfig(),
            "to_client": to_client or to_upstream or FaultConfig(),
        }
        self.max_duration_s = float(max_duration_s)
        self.counters = ProxyCounters()
        self._rng = random.Random(seed)
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(("127.0.0.1", listen_port))
        self._back.bind(("127.0.0.1", 0))
        for s in (self._front, self._back):
            s.setblocking(False)
        self._client: tuple[str, int] | None = None
        self._cut_until = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._queue: list[tuple[float, int, str, bytes]] = []  # (due, seq, direction, data)
        self._held: dict[str, tuple[float, bytes] | None] = {"to_upstream": None, "to_client": None}
        self._seq = 0
        self._thread: threading.Thread | None = None

    # public API ---------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """Where the client should send: ``("127.0.0.1", port)``."""
        return self._front.getsockname()

    @property
    def back_address(self) -> tuple[str, int]:
        """The address upstream sees datagrams coming from."""
        return self._back.getsockname()

    def set_faults(self, to_upstream: FaultConfig, to_client: FaultConfig | None = None) -> None:
        """Change the faults while running (``to_client`` defaults to ``to_upstream``)."""
        with self._lock:
            self._faults = {"to_upstream": to_upstream, "to_client": to_client or to_upstream}

    def cut(self, seconds: float) -> None:
        """Drop every datagram, both directions, for ``seconds`` from now."""
        if not 0 <= seconds <= self.max_duration_s:
            raise ValueError(f"cut({seconds!r}): expected 0 <= s <= max_duration_s")
        with self._lock:
            self._cut_until = time.monotonic() + seconds

    @property
    def is_cut(self) -> bool:
        return time.monotonic() < self._cut_until

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    def start(self) -> FaultProxy:
        if self._thread is not None:
            raise RuntimeError("FaultProxy already started")
        self._thread = threading.Thread(target=self._run, name="udp-fault-proxy", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the proxy to stop (by :meth:`stop` or its time bound); True if it did."""
        return self._done.wait(timeout)

    def stop(self) -> None:
        """Stop the thread and close the sockets. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for s in (self._front, self._back):
            s.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # the loop -------------------------------------------------------------
    def _run(self) -> None:
        end = time.monotonic() + self.max_duration_s
        sel = selectors.DefaultSelector()
        sel.register(self._front, selectors.EVENT_READ, "to_upstream")
        sel.register(self._back, selectors.EVENT_READ, "to_client")
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= end:
                    _log.info("fault proxy reached its time bound (%.1f s)", self.max_duration_s)
                    break
                self._flush(now)
                wait = min(0.01, end - now)
                if self._queue:
                    wait = max(0.0, min(wait, self._queue[0][0] - now))
                for key, _ in sel.select(wait):
                    self._drain(key.fileobj, key.data)
        except OSError as exc:  # sockets closed under us
            _log.debug("fault proxy loop ended: %s", exc)
        finally:
            sel.close()
            self._done.set()

    def _drain(self, sock: socket.socket, direction: str) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:  # ICMP port unreachable from an earlier send
                continue
            if direction == "to_upstream":
                self._client = addr
            elif addr != self.upstream:
                continue  # only upstream may talk to the back socket
            self._on_datagram(direction, data)

    def _on_datagram(self, direction: str, data: bytes) -> None:
        c: DirectionCounters = getattr(self.counters, direction)
        c.received += 1
        now = time.monotonic()
        with self._lock:
            faults = self._faults[direction]
            cut = now < self._cut_until
        if cut:
            c.cut += 1
            return
        rng = self._rng
        if faults.drop and rng.random() < faults.drop:
            c.dropped += 1
            return
        copies = 2 if faults.duplicate and rng.random() < faults.duplicate else 1
        if copies == 2:
            c.duplicated += 1
        delay = faults.delay_s
        if faults.jitter_s:
            delay += rng.uniform(-faults.jitter_s, faults.jitter_s)
        delay = max(0.0, delay)
        if delay > 0:
            c.delayed += 1
        held = self._held[direction]
        if held is None and faults.reorder and rng.random() < faults.reorder:
            c.reordered += 1
            self._held[direction] = (now + max(delay, faults.reorder_hold_s), data)
            for _ in range(copies - 1):
                self._schedule(now + delay, direction, data)
            return
        for _ in range(copies):
            self._schedule(now + delay, direction, data)
        if held is not None:  # the held datagram goes right after this one
            self._held[direction] = None
            self._schedule(now + delay, direction, held[1])

    def _schedule(self, due: float, direction: str, data: bytes) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (due, self._seq, direction, data))

    def _flush(self, now: float) -> None:
        for direction, held in self._held.items():
            if held is not None and held[0] <= now:  # nothing came after it in time: release
                self._held[direction] = None
                self._schedule(now, direction, held[1])
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            self._send(direction, data)

    def _send(self, direction: str, data: bytes) -> None:
        c: DirectionCounters = getattr(self.counters, direction)
        if time.monotonic() < self._cut_until:  # in flight when the cut began: lost too
            c.cut += 1
            return
        try:
            if direction == "to_upstream":
                self._back.sendto(data, self.upstream)
            elif self._client is not None:
                self._front.sendto(data, self._client)
            else:
                return
        except (BlockingIOError, ConnectionError):
            return  # a full buffer or a closed peer is a lost datagram, like on a real link
        c.forwarded += 1
