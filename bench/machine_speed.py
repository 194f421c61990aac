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

import numpy as np

_REFERENCE_ROW = struct.Struct("<Qfffffff")

#: every reference timed in this process, ms
REFERENCES: list[float] = []


def machine_reference_ms(repeat: int = 3, iterations: int = 7000) -> float:
    """CPU ms of a fixed pure-Python workload (the fastest of ``repeat``): the machine's
    speed for this kind of code right now, to tell a slow machine from a slow loop."""
    row = _REFERENCE_ROW
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        acc, store = 0.0, np.zeros(6)
        for i in range(iterations):
            acc += row.unpack(row.pack(i, 0.1 * i, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7))[1]
            store[i % 6] = acc
        best = min(best, time.process_time() - t0)
    REFERENCES.append(best * 1e3)
    return best * 1e3
