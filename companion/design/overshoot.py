"""Step overshoot: how far a response goes past its new level, in percent of the step.

One definition serves the design figures (``ffb design compare``: a unit step's
response over its final value; ``ffb design synthesize``: over the unit
reference) and the run summary (each step of a flown reference, streamed).
For a step of size ``size = level - start`` the overshoot is
``100 (max((y - start) sign(size)) / |size| - 1)``, floored at 0: the furthest
the response reaches in the direction of the step, past the new level, as a
share of the step size. Pure numpy, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def overshoot_pct_of_reach(reach: float, size: float) -> float:
    """``100 (reach / |size| - 1)`` floored at 0 (%).

    ``reach`` is the largest ``(y - start) sign(size)`` of the response (the unit of the
    response), ``size`` the step ``level - start`` (non-zero, same unit).
    """
    return max(100.0 * (reach / abs(size) - 1.0), 0.0)


def step_overshoot_pct(response: ArrayLike, level: float, start: float = 0.0) -> float:
    """Overshoot (%) of the samples ``response`` of a step from ``start`` to ``level``.

    Raises ``ValueError`` for a step of size zero or an empty response.
    """
    y = np.asarray(response, dtype=float)
    size = level - start
    if size == 0.0:
        raise ValueError(f"overshoot needs a step: level {level} equals start {start}")
    if y.size == 0:
        raise ValueError("overshoot needs at least one response sample")
    reach = float(np.max((y - start) * math.copysign(1.0, size)))
    return overshoot_pct_of_reach(reach, size)
