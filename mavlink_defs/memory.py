"""An in-process MAVLink transport: two pymavlink connections joined by a pair of queues.

A *memory pipe* carries datagrams, like UDP on loopback, between two ends in
one process: ``memin:NAME`` (the side that is answered, like ``udpin``: the
plant) and ``memout:NAME`` (the side that speaks first, like ``udpout``: the
companion). Both ends are pymavlink connections (:class:`MemoryConnection`,
a :class:`pymavlink.mavutil.mavudp` without a socket), so every byte still goes
through the same MAVLink packing, parsing, filtering and signing as on the
wire; only the sockets, the system calls and the process switch are gone.

Nothing blocks: one end's :meth:`MemoryConnection.write` puts the datagram in
the other end's inbox and then calls that end's ``on_receive`` hook, so a
reactive peer (a lockstep plant host) answers inside the call; a
:meth:`MemoryConnection.select` on an empty inbox calls the other end's
``on_idle`` hook (that peer may re-send), then waits at most 1 ms.

    a = connect("memin:run-7", 1, 1)      # via mavlink_defs.connect
    b = connect("memout:run-7", 255, 191)
    b.mav.heartbeat_send(...)             # a.recv() returns the datagram
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

#: Connection-string prefixes of the two ends.
LISTEN_PREFIX = "memin:"
CONNECT_PREFIX = "memout:"

#: Largest datagram an end accepts (bytes), as UDP's payload limit.
MAX_DATAGRAM = 65507
#: Datagrams an inbox holds; more are dropped, as a full socket buffer drops them.
MAX_QUEUED = 4096

_LOCK = threading.Lock()
_PIPES: dict[str, _Pipe] = {}
_NAMES = itertools.count(1)


def is_memory(connection: str) -> bool:
    """Whether ``connection`` names an end of a memory pipe."""
    return connection.startswith((LISTEN_PREFIX, CONNECT_PREFIX))


def new_pipe_name() -> str:
    """A pipe name not in use in this process (``pipe-N``)."""
    with _LOCK:
        while True:
            name = f"pipe-{next(_NAMES)}"
            if name not in _PIPES:
                return name


class _Pipe:
    """The two inboxes of one pipe, and the ends attached to it."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.ends: dict[str, MemoryConnection] = {}


class MemoryConnection(mavutil.mavudp):
    """One end of a memory pipe, with the pymavlink connection API of a UDP link.

    Attributes:
        inbox: datagrams received and not yet read (bytes, oldest first).
        on_receive: called with no arguments after a datagram arrives in ``inbox``.
        on_idle: called with the wait (s) when the *other* end finds its inbox
            empty in :meth:`select` (a lockstep plant re-sends its frame there).
    """

    def __init__(
        self,
        connection: str,
        source_system: int = 255,
        source_component: int = 0,
        use_native: bool = False,
    ) -> None:
        if connection.startswith(LISTEN_PREFIX):
            side, name = "in", connection[len(LISTEN_PREFIX) :]
        elif connection.startswith(CONNECT_PREFIX):
            side, name = "out", connection[len(CONNECT_PREFIX) :]
        else:
            raise ValueError(
                f"not a memory pipe end (expected {LISTEN_PREFIX}NAME or "
                f"{CONNECT_PREFIX}NAME): {connection!r}"
            )
        if not name or any(c.isspace() for c in name):
            raise ValueError(f"memory pipe name must be non-empty, without spaces: {connection!r}")
        self.port = None  # no socket: local_address() is None, fileno() is -1
        self.udp_server = False
        self.broadcast = False
        self.last_address = None
        self.timeout = 0
        self.clients: set[Any] = set()
        self.clients_last_alive: dict[Any, float] = {}
        self.resolved_destination_addr = None
        self.destination_addr = ("memory", name)
        self.inbox: deque[bytes] = deque()
        self.on_receive: Callable[[], None] | None = None
        self.on_idle: Callable[[float], None] | None = None
        self._side = side
        self._peer_side = "out" if side == "in" else "in"
        self._closed = False
        with _LOCK:
            pipe = _PIPES.setdefault(name, _Pipe(name))
            if side in pipe.ends:
                raise ValueError(f"memory pipe {name!r} already has its {side!r} end")
            pipe.ends[side] = self
        self._pipe = pipe
        mavutil.mavfile.__init__(
            self,
            -1,
            connection,
            source_system=source_system,
            source_component=source_component,
            input=False,
            use_native=use_native,
        )

    @property
    def peer(self) -> MemoryConnection | None:
        """The other end, once it is attached (and until it closes)."""
        return self._pipe.ends.get(self._peer_side)

    def recv(self, n: int | None = None) -> bytes:  # noqa: ARG002 - pymavlink's signature
        """The oldest datagram in the inbox, or ``b""`` when it is empty."""
        try:
            return self.inbox.popleft()
        except IndexError:
            return b""

    def write(self, buf: bytes | bytearray) -> None:
        """Send one datagram to the other end (dropped, as on UDP, while it is not attached,
        when it is larger than :data:`MAX_DATAGRAM` or when the inbox is full)."""
        if self._closed:
            return
        peer = self._pipe.ends.get(self._peer_side)
        if peer is None or len(buf) > MAX_DATAGRAM or len(peer.inbox) >= MAX_QUEUED:
            return
        peer.inbox.append(bytes(buf))
        hook = peer.on_receive
        if hook is not None:
            hook()

    def select(self, timeout: float) -> bool:
        """Whether a datagram is waiting. With none and ``timeout`` > 0 (s), let the other
        end act (its ``on_idle``), then wait at most 1 ms; a zero timeout only looks."""
        if self.inbox:
            return True
        if timeout <= 0:
            return False
        peer = self.peer
        hook = peer.on_idle if peer is not None else None
        if hook is not None:
            hook(timeout)
            if self.inbox:
                return True
        time.sleep(min(timeout, 0.001))
        return bool(self.inbox)

    def fileno(self) -> int:
        """No file descriptor: -1."""
        return -1

    def close(self) -> None:
        """Detach from the pipe (the pipe goes when both ends have closed). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.on_receive = self.on_idle = None
        with _LOCK:
            pipe = self._pipe
            if pipe.ends.get(self._side) is self:
                del pipe.ends[self._side]
            if not pipe.ends:
                _PIPES.pop(pipe.name, None)
