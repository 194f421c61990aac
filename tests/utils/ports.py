"""Loopback UDP ports for tests that must bind a port of their own choosing.

A port taken from the kernel (bind to 0, close, bind again) is in Linux's ephemeral range
(32768-60999), which every companion, plant and autopilot of the suite binds with port 0:
another process can take it between the close and the second bind (``Address already in
use``), and an autopilot keeps streaming to the last address it heard, an ended test's. The
ports here are below that range, where nothing binds by chance.
"""

from __future__ import annotations

import random
import socket

#: Ports :func:`quiet_udp_port` chooses from: below the ephemeral range.
QUIET_PORTS = range(20000, 30000)


def quiet_udp_port(rng: random.Random = random.SystemRandom()) -> int:
    """A UDP port of :data:`QUIET_PORTS` free on 127.0.0.1 now (random, so two tests asking
    at once hardly ever meet)."""
    for _ in range(200):
        port = rng.choice(QUIET_PORTS)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port
    raise RuntimeError(f"no free UDP port in {QUIET_PORTS}")
