"""A ``udpin`` socket that writes only to the one peer it has accepted.

pymavlink's UDP server (``udpin:HOST:PORT``) writes every packet to every
address it has ever heard from, so any sender on the port (junk, a flood, a
stranger) would receive copies of what we send and grow that set without
bound. :class:`OnePeerUdp` replaces the connection's ``recv`` and ``write``:

* every datagram's sender is remembered (:attr:`OnePeerUdp.sender`) while it is
  parsed, so the caller can decide, after its own filters and signing check,
  whether that sender is the peer (:meth:`OnePeerUdp.pin`);
* once pinned, writes go to that address only, and a peer that moves to a new
  port is followed by pinning again;
* while the pinned peer is heard, a second sender with the same ids (a second
  vehicle, or a second companion, on the port) can be told apart
  (:meth:`OnePeerUdp.from_other_peer`, with :data:`HANDOVER_S` as the silence after
  which the peer counts as gone);
* before that, writes go to at most ``candidates`` of the newest senders
  (0: nothing is sent until a peer is pinned).

The SITL plant and the companion both use it (the plant with 0 candidates:
it never speaks before the companion is heard).
"""

from __future__ import annotations

import errno
import logging
import time
from collections import OrderedDict
from typing import Any

_log = logging.getLogger(__name__)

#: Seconds of silence from the pinned peer after which a new address with the peer's ids is
#: followed (a restarted process on a new port); before that it is a second peer, refused.
HANDOVER_S = 1.0

#: Receive errors that mean "nothing to read now" (ECONNREFUSED: an ICMP from an earlier send).
_QUIET_ERRNOS = (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED)


class OnePeerUdp:
    """Sender tracking and single-peer writes for one pymavlink ``udpin`` connection.

    Args:
        conn: a pymavlink ``mavudp`` connection opened with ``udpin:`` (``udp_server``).
        candidates: before a peer is pinned, write to at most this many of the
            newest senders (0: write nothing).
    """

    def __init__(self, conn: Any, candidates: int = 0) -> None:
        if not getattr(conn, "udp_server", False):
            raise ValueError("OnePeerUdp needs a udpin (UDP server) connection")
        if candidates < 0:
            raise ValueError(f"candidates must be >= 0, got {candidates}")
        self.conn = conn
        self.sock = conn.port
        self.max_candidates = candidates
        self.candidates: OrderedDict[tuple, None] = OrderedDict()
        self.peer: tuple | None = None
        self.sender: tuple | None = None
        self.second_peers_said: set[tuple] = set()  # see :meth:`say_second_peer`
        self.peer_heard_at = -float("inf")  # monotonic s of the pinned peer's newest datagram
        self.tx_errors = 0
        conn.recv = self.recv  # pymavlink's recv_msg reads through this
        conn.write = self.write  # and mav.send writes through this

    def recv_from(self) -> tuple[bytes, tuple] | None:
        """One datagram and its sender, or ``None`` when nothing is waiting."""
        try:
            data, addr = self.sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:
            if exc.errno in _QUIET_ERRNOS:
                return None
            raise
        self.sender = addr
        if addr == self.peer:
            self.peer_heard_at = time.monotonic()
        elif self.peer is None and self.max_candidates:
            self.candidates.pop(addr, None)
            self.candidates[addr] = None
            while len(self.candidates) > self.max_candidates:
                self.candidates.popitem(last=False)
        return data, addr

    def recv(self, n: int | None = None) -> bytes:
        """pymavlink's ``recv``: one datagram's bytes, ``b""`` when nothing is waiting."""
        got = self.recv_from()
        return got[0] if got is not None else b""

    def from_other_peer(self, silence_s: float) -> bool:
        """The datagram being parsed comes from another address than the pinned peer, and
        the peer sent something in the last ``silence_s`` seconds (monotonic).

        False before a peer is pinned, and once the peer has been silent that long: a peer
        that moved to a new port (a restarted process) is then followed by :meth:`pin`.
        """
        return (
            self.peer is not None
            and self.sender != self.peer
            and time.monotonic() - self.peer_heard_at < silence_s
        )

    def say_second_peer(self, limit: int) -> bool:
        """Whether the sender of the datagram being parsed, a second peer
        (:meth:`from_other_peer`), is to be reported now: the first time from that address,
        and fewer than ``limit`` addresses reported so far (the rest are only counted, so
        many senders cannot flood a log)."""
        addr = self.sender
        if addr is None or addr in self.second_peers_said or len(self.second_peers_said) >= limit:
            return False
        self.second_peers_said.add(addr)
        return True

    def pin(self, addr: tuple | None = None) -> bool:
        """From now on write only to ``addr`` (default: the sender of the datagram being parsed).

        Returns True if the peer changed.
        """
        addr = addr if addr is not None else self.sender
        if addr is None or addr == self.peer:
            return False
        self.peer = addr
        self.peer_heard_at = time.monotonic()
        self.candidates.clear()
        _log.info("udpin: writing to %s:%d only", *addr[:2])
        return True

    def write(self, buf: bytes) -> None:
        """Send ``buf`` to the peer (or, before one is pinned, to the candidates)."""
        targets = [self.peer] if self.peer is not None else list(self.candidates)
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
            except OSError as exc:  # an unreachable peer must not stop the caller
                self.tx_errors += 1
                _log.debug("send to %s failed: %s", addr, exc)
