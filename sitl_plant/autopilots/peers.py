"""The ground stations an emulated autopilot serves beside the companion (pure: caller's clock).

A real autopilot answers every ground station it hears (PX4 has one MAVLink instance
per link, ArduPilot routes by system id); the emulation serves them all on its one
socket. :class:`GroundStations` remembers each peer address that sent a well-formed
message, at most ``capacity`` of them (a flood of new senders cannot grow it, nor push
out a station already served), and forgets a peer quiet for ``timeout_s`` wall seconds.
"""

from __future__ import annotations

import math
from collections.abc import Hashable


class GroundStations:
    """Peer addresses heard recently, bounded in number.

    Args:
        capacity: at most this many peers at once (>= 0).
        timeout_s: a peer not heard for this many seconds is forgotten (> 0).
    """

    def __init__(self, capacity: int = 8, timeout_s: float = 5.0) -> None:
        if not (isinstance(capacity, int) and capacity >= 0):
            raise ValueError(f"capacity must be an integer >= 0, got {capacity!r}")
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0 s, got {timeout_s!r}")
        self.capacity = capacity
        self.timeout_s = timeout_s
        self._last_heard: dict[Hashable, float] = {}
        self.refused = 0  # messages from new peers while full

    def heard(self, peer: Hashable, now: float) -> bool:
        """Note a message from ``peer`` at ``now``; False when it is new and the table is full."""
        if peer not in self._last_heard and len(self._last_heard) >= self.capacity:
            self.refused += 1
            return False
        self._last_heard[peer] = now
        return True

    def forget_quiet(self, now: float) -> list[Hashable]:
        """Forget the peers not heard within ``timeout_s`` of ``now``; returns them."""
        gone = [p for p, t in self._last_heard.items() if now - t > self.timeout_s]
        for p in gone:
            del self._last_heard[p]
        return gone

    def __iter__(self):
        return iter(list(self._last_heard))

    def __len__(self) -> int:
        return len(self._last_heard)

    def __contains__(self, peer: object) -> bool:
        return peer in self._last_heard
