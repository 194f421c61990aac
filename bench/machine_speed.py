"""The machine's speed right now: a fixed pure-Python reference workload (shared by the benchmarks).

A shared or virtual machine can change speed within seconds (another tenant on
the same physical core). Each benchmark times :func:`machine_reference_ms`
around its measurements and prints it beside them: a slow reference marks a
figure taken in a slow period. The workload is struct packing, float
arithmetic and numpy item stores, as a control loop's glue; it uses no BLAS,
so the BLAS thread settings of a benchmark do not change it.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np

_REFERENCE_ROW = struct.Struct("<Qfffffff")

#: every reference timed in this process, ms
REFERENCES: list[float] = []


def machine_reference_ms(
    repeat: int = 3, iterations: int = 7000, clock: Callable[[], float] = time.process_time
) -> float:
    """CPU ms of a fixed pure-Python workload (the fastest of ``repeat``): the machine's
    speed for this kind of code right now, to tell a slow machine from a slow loop.

    ``clock`` is the process's CPU time by default; ``time.thread_time`` counts the
    calling thread's alone (a process whose BLAS worker threads still spin after
    their last call would otherwise add their CPU time to the reference).
    """
    row = _REFERENCE_ROW
    best = float("inf")
    for _ in range(repeat):
        t0 = clock()
        acc, store = 0.0, np.zeros(6)
        for i in range(iterations):
            acc += row.unpack(row.pack(i, 0.1 * i, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7))[1]
            store[i % 6] = acc
        best = min(best, clock() - t0)
    REFERENCES.append(best * 1e3)
    return best * 1e3
