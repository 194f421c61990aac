"""Streaming statistics in bounded memory: running sums and extremes, step overshoot, quantiles.

Each accumulator takes one sample at a time and keeps a fixed amount of state,
so a run of any length costs the same memory. Pure numbers, no I/O.

Quantiles come from :class:`LogHistogram`, a fixed-bin logarithmic histogram
(the bucket layout of DDSketch, Masson et al., VLDB 2019): a positive value
``x`` falls in bucket ``i = ceil(log_gamma(x))`` with ``gamma = (1 + a) / (1 - a)``,
and the bucket is represented by ``2 gamma**i / (gamma + 1)``, within a
relative ``a`` of every value in it. :meth:`LogHistogram.quantile` follows
``numpy.percentile``'s default (linear interpolation between the two order
statistics around rank ``q (n - 1)``) on those representatives, so its result
is within a relative ``a`` of ``numpy.percentile`` of the raw samples, for
samples inside ``[min_value, max_value]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from companion.design.overshoot import overshoot_pct_of_reach
from companion.trajectories.template import Step


class StepLike(Protocol):
    """A reference discontinuity (see :class:`companion.trajectories.template.Step`)."""

    @property
    def t(self) -> float: ...
    @property
    def channel(self) -> int: ...
    @property
    def before(self) -> float: ...
    @property
    def after(self) -> float: ...


class LogHistogram:
    """Bounded-memory quantiles of positive samples with relative accuracy ``relative_accuracy``.

    Args:
        relative_accuracy: ``a``, the stated relative accuracy (default 0.5 %).
        min_value, max_value: the range covered with that accuracy; samples
            outside it are counted in the first or last bucket (their quantiles
            are then clamped to the exact minimum and maximum seen).

    The state is ``ceil(log_gamma(max_value / min_value)) + 1`` counters
    (about 2300 for the defaults, 1e-3 to 1e7: microseconds from a nanosecond
    to ten seconds) plus the count, minimum and maximum.
    """

    def __init__(
        self, relative_accuracy: float = 0.005, min_value: float = 1e-3, max_value: float = 1e7
    ) -> None:
        if not 0.0 < relative_accuracy < 1.0:
            raise ValueError(f"relative_accuracy must be in (0, 1), got {relative_accuracy}")
        if not 0.0 < min_value < max_value:
            raise ValueError(f"need 0 < min_value < max_value, got {min_value}, {max_value}")
        self.relative_accuracy = relative_accuracy
        self.min_value = min_value
        self.max_value = max_value
        self._gamma = (1.0 + relative_accuracy) / (1.0 - relative_accuracy)
        self._inv_log_gamma = 1.0 / math.log(self._gamma)
        self._offset = math.ceil(math.log(min_value) * self._inv_log_gamma)
        nbins = math.ceil(math.log(max_value) * self._inv_log_gamma) - self._offset + 1
        self.counts = np.zeros(nbins, dtype=np.int64)
        self.count = 0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float) -> None:
        """Count one sample ``x`` (same unit as ``min_value``; NaN is refused)."""
        if x != x:
            raise ValueError("LogHistogram.add: NaN sample")
        if x <= self.min_value:
            i = 0
        elif x >= self.max_value:
            i = len(self.counts) - 1
        else:
            i = math.ceil(math.log(x) * self._inv_log_gamma) - self._offset
        self.counts[i] += 1
        self.count += 1
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def _representative(self, i: int) -> float:
        return 2.0 * self._gamma ** (i + self._offset) / (self._gamma + 1.0)

    def _order_statistic(self, cum: np.ndarray, k: int) -> float:
        if k == 0:
            return self.min
        if k == self.count - 1:
            return self.max
        i = int(np.searchsorted(cum, k, side="right"))
        return min(max(self._representative(i), self.min), self.max)

    def quantile(self, q: float) -> float | None:
        """The ``q``-quantile (0..1) as ``numpy.percentile(samples, 100 q)``, or ``None`` if empty."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"quantile must be in [0, 1], got {q}")
        if self.count == 0:
            return None
        cum = np.cumsum(self.counts)
        h = q * (self.count - 1)
        lo = math.floor(h)
        x_lo = self._order_statistic(cum, lo)
        if h == lo:
            return x_lo
        x_hi = self._order_statistic(cum, lo + 1)
        return x_lo + (h - lo) * (x_hi - x_lo)

    def since(self, earlier: LogHistogram) -> LogHistogram:
        """The histogram of the samples added after ``earlier`` (a :meth:`copy` of this one).

        Its minimum and maximum are those of the bucket representatives, so the
        window's extreme quantiles carry the stated accuracy too.
        """
        out = self.copy()
        out.counts -= earlier.counts
        out.count = int(out.counts.sum())
        nz = np.flatnonzero(out.counts)
        if len(nz):
            out.min = max(self._representative(int(nz[0])), self.min)
            out.max = min(self._representative(int(nz[-1])), self.max)
        else:
            out.min, out.max = math.inf, -math.inf
        return out

    def copy(self) -> LogHistogram:
        """An independent copy (same layout)."""
        out = LogHistogram.__new__(LogHistogram)
        out.__dict__.update(self.__dict__)
        out.counts = self.counts.copy()
        return out


class StepOvershoot:
    """Largest overshoot (percent of the step size) over every step of one channel, streamed.

    Each step's window runs from its time to the next step on the same channel
    (or the end of the run). Overshoot is how far the output goes past the new
    level, in the direction of the step, in percent of the step size, floored at
    0: :func:`companion.design.overshoot.overshoot_pct_of_reach` (the definition
    of the design figures) of the streamed maximum reach from the step's start.
    Steps are fetched from ``steps(horizon)`` (the trajectory's discontinuities
    in ``[0, horizon]``) a block ahead of the samples, so only the steps not yet
    passed are held.

    Sample times are the run's time, which goes on across engagements; ``steps``
    gives trajectory time. A new engagement (:meth:`engage`) starts the trajectory
    again at a run time ``t0``: from then on its steps are taken at ``t0`` plus
    their trajectory time, and the window in force at the restart ends there.
    """

    def __init__(self, steps: Callable[[float], Sequence[StepLike]], channel: int) -> None:
        self._steps = steps
        self.channel = channel
        self._offset = 0.0  # run time (s) of the current engagement's trajectory t = 0
        self._earlier_step = False  # an earlier engagement had a step in force
        self._horizon = -math.inf
        self._pending: list[StepLike] = []  # steps after the current one, by time
        self._current: StepLike | None = None
        self._max_reach = -math.inf  # largest reach from the step's start, in its window
        self._worst = 0.0
        self.quiet_until = -math.inf
        """A sample at ``t <= quiet_until`` changes nothing (no step in force, none due by then):
        the caller may skip :meth:`add` for it."""

    def _mine(self, horizon: float) -> list[StepLike]:
        """This channel's steps up to run time ``horizon``, at their run times."""
        off = self._offset
        mine = [
            s
            for s in self._steps(horizon - off)
            if s.channel == self.channel and s.after != s.before
        ]
        if off == 0.0:
            return mine
        return [Step(s.t + off, s.channel, s.before, s.after) for s in mine]

    def engage(self, t0: float) -> None:
        """A new engagement: the trajectory starts again at run time ``t0`` (s, not before
        the last sample). The step in force closes with the samples before ``t0``; the
        steps still pending are the old engagement's and go."""
        self._close()
        self._earlier_step = self._earlier_step or self._current is not None
        self._current = None
        self._pending = []
        self._offset = float(t0)
        self._horizon = math.nextafter(self._offset, -math.inf)  # a step at t = 0 is fetched
        self.quiet_until = -math.inf

    def _extend(self, t: float) -> None:
        old = self._horizon
        self._horizon = max(t + 60.0, 2.0 * t)
        fresh = [s for s in self._mine(self._horizon) if s.t > old]
        self._pending.extend(sorted(fresh, key=lambda s: s.t))

    def _close(self) -> None:
        s = self._current
        if s is not None and self._max_reach > -math.inf:
            self._worst = max(
                self._worst, overshoot_pct_of_reach(self._max_reach, s.after - s.before)
            )
        self._max_reach = -math.inf

    def add(self, t: float, y: float) -> None:
        """One sample: output ``y`` at time ``t`` (s, non-decreasing)."""
        if t > self._horizon:
            self._extend(t)
        pending = self._pending
        while pending and pending[0].t <= t:
            self._close()
            self._current = pending.pop(0)
        s = self._current
        if s is None:
            self._note_quiet()
            return
        reach = (y - s.before) * math.copysign(1.0, s.after - s.before)
        if reach > self._max_reach:
            self._max_reach = reach

    def _note_quiet(self) -> None:
        """No step in force: samples change nothing up to the horizon or just before the next step."""
        quiet = self._horizon
        if self._pending:
            quiet = min(quiet, math.nextafter(self._pending[0].t, -math.inf))
        self.quiet_until = quiet

    def _has_step(self, duration_s: float) -> bool:
        """Whether the channel has a step in ``[0, duration_s]``: from the steps already fetched
        (every step up to the horizon is passed or pending, in order) when they tell, so that
        a summary during a long flight does not list all its steps again."""
        s = self._current
        if self._earlier_step or (s is not None and s.t <= duration_s):
            return True
        if s is None:
            if self._pending and self._pending[0].t <= duration_s:
                return True
            if duration_s <= self._horizon:
                return False
        return bool(self._mine(duration_s))

    def result(self, duration_s: float) -> float | None:
        """The overshoot so far, %, or ``None`` if the channel has no step in ``[0, duration_s]``."""
        if not self._has_step(duration_s):
            return None
        worst = self._worst
        s = self._current
        if s is not None and self._max_reach > -math.inf:
            worst = max(worst, overshoot_pct_of_reach(self._max_reach, s.after - s.before))
        return worst
