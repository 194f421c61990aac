"""Golden-section search for the maximum of a unimodal function (pure: no I/O)."""

from __future__ import annotations

import math
from collections.abc import Callable

#: ``(sqrt(5) - 1) / 2``, the interval's shrink factor per iteration.
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def golden_section_max(
    f: Callable[[float], float], lo: float, hi: float, iters: int
) -> tuple[tuple[float, float], tuple[float, float]]:
    """The two interior points ``(f(a), a)``, ``(f(b), b)`` left after ``iters`` golden-section
    steps toward the maximum of ``f`` on ``[lo, hi]``; the caller takes the better one
    (and may compare it with a value it has already)."""
    g = GOLDEN
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = f(a), f(b)
    for _ in range(iters):
        if fa > fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = f(b)
    return (fa, a), (fb, b)
