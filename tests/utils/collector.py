"""Python's garbage collector kept from standing a lockstep simulation still.

A rig that serves a firmware's physics from a thread of the test process (PX4's simulator
server, ArduPilot's JSON physics) shares that process with everything the test worker has
made: a full (generation 2) collection stops every thread while it traverses the process's
objects, and the firmware, waiting for its physics, stands still with it. Measured: in the
PX4 helix test's process (about 220 000 objects) 90-125 ms of CPU, 100-520 ms wall at load
2-7; in suite workers (about 250 000-370 000 objects) 250-620 ms per full collection, one of
them 155 ms inside an ArduCopter flight; a CI run's trainer flight through ArduCopter had its
frames 157 ms apart once, past the companion's 100 ms state timeout, and failed on the
failsafe. :func:`frozen_collector` collects once before the firmware starts, then moves
every object out of the collector's reach (``gc.freeze``) until the rig stops, so that a
collection sees only what was made since; :class:`GcPauses` records the collections.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Iterator
from contextlib import contextmanager


class GcPauses:
    """Python's garbage collections in this process while installed (``gc.callbacks``):
    ``(start, stop)`` monotonic times (s), the generation and the objects collected, so a
    stall of the rig's thread can be set against them."""

    def __init__(self) -> None:
        self.pauses: list[tuple[float, float, int, int]] = []
        self._start = 0.0

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        now = time.monotonic()
        if phase == "start":
            self._start = now
        else:
            self.pauses.append((self._start, now, info["generation"], info["collected"]))

    def install(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def overlapping(self, t0: float, t1: float) -> list[tuple[float, float, int, int]]:
        """The collections that overlap ``[t0, t1]`` (monotonic s)."""
        return [p for p in self.pauses if p[1] >= t0 and p[0] <= t1]


def freeze_collector() -> None:
    """Collect once (it stalls nothing before the firmware starts), then move every object
    of this process out of the collector's reach (``gc.freeze``)."""
    gc.collect()
    gc.freeze()


def unfreeze_collector() -> None:
    """The frozen objects back to the oldest generation: collectable again."""
    gc.unfreeze()


@contextmanager
def frozen_collector() -> Iterator[GcPauses]:
    """:func:`freeze_collector` for the block, its collections recorded in the yielded
    :class:`GcPauses`."""
    pauses = GcPauses()
    pauses.install()
    freeze_collector()
    try:
        yield pauses
    finally:
        pauses.remove()
        unfreeze_collector()
