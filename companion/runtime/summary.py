"""The run summary (the ``--json`` document of ``ffb demo`` / ``ffb companion``), streamed.

:class:`RunStatistics` takes each control step as it happens and keeps a fixed
amount of state (see :mod:`companion.runtime.stats`), so the summary of an
hours-long flight costs no more memory than that of a short one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from companion.runlog import RunLog, RunLogBuilder, Sample
from companion.runtime.stats import LogHistogram, StepLike, StepOvershoot
from companion.runtime.summary_counts import OK_SAMPLES, SETTLED_SAMPLES, STEPS

#: JSON channel order per vehicle (angles in rad, positions in m).
SUMMARY_CHANNELS = {
    "trirotor": ("x", "y", "z", "roll", "pitch", "yaw"),
    "quadrotor": ("roll", "pitch", "yaw"),
}


class RunStatistics:
    """The summary figures of one run, accumulated a sample at a time in bounded memory.

    Args:
        channels: the law's output names, in the order of the sample vectors.
        actuator_limits: ``(m, 2)`` lower and upper limit of each actuator.
        steps: the trajectory's ``steps(horizon)`` (its discontinuities), for
            the overshoot figures.
        settle_s: model match is measured from this time on, s (of the run, and again
            after each new engagement: :meth:`engage`).

    Samples taken in failsafe count for the actuator peaks, the step count and
    the timing figures, not for the error figures (the safe output does not
    track the reference). The per-sample arithmetic is one compiled call
    (:func:`companion.runtime.summary_kernel.accumulate`).
    """

    def __init__(
        self,
        channels: Sequence[str],
        actuator_limits: np.ndarray,
        steps: Callable[[float], Sequence[StepLike]],
        settle_s: float = 2.0,
    ) -> None:
        from companion.runtime import summary_kernel  # numba: not on the design CLI's path

        p = len(channels)
        self.channels = list(channels)
        self.actuator_limits = np.asarray(actuator_limits, dtype=float)
        self.settle_s = float(settle_s)
        self._settled_from = self.settle_s  # run time (s) from which model match counts
        self.last_t: float | None = None
        self._kernel = summary_kernel
        self._accumulate = summary_kernel.accumulate
        self._accumulate_and_record = summary_kernel.accumulate_and_record
        self._counts = np.zeros(3, dtype=np.int64)  # steps, outside failsafe, ... and settled
        m = len(self.actuator_limits)
        # the figures in one array (a compiled call takes it whole, figures()), and its parts
        self._figures = np.zeros(summary_kernel.figures_size(p, m))
        self._figures_m = m
        parts = summary_kernel.figure_parts(self._figures, m)
        self._peak, self._sq_total, self._sq_comp = parts[:3]  # Kahan sum of error^2
        self._max_error, self._model_match, self._scratch = parts[3:]
        self._overshoot = [StepOvershoot(steps, j) for j in range(p)]
        self._quiet_until = -math.inf  # no overshoot window needs a sample up to this time
        self.step_us = LogHistogram()
        """Control step cost (state in to command computed), us."""
        self.latency_us = LogHistogram()
        """State received to command sent, us."""
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the compiled update once on scratch figures (numba compiles it, or loads
        it from its cache, now: not in the first control step)."""
        p, m = len(self._scratch), len(self._peak)
        zp = np.zeros(p)
        self._accumulate(
            0.0, 0.0, False, zp, zp, zp, np.zeros(m), np.zeros(3, dtype=np.int64),
            np.zeros(m), zp.copy(), zp.copy(), zp.copy(), zp.copy(), zp.copy(),
        )  # fmt: skip

    @property
    def steps(self) -> int:
        """Samples so far (failsafe ones included)."""
        return int(self._counts[STEPS])

    def add(self, s: Sample, record: RunLogBuilder | None = None) -> None:
        """One control step (its ``saturated`` and ``actuator_state`` are not used here).

        The vectors are float64 arrays (``r``, ``y``, ``y_nominal``: p; ``command``: m).
        With ``record`` the sample is also appended to that recording, in the same compiled
        call (:func:`companion.runtime.summary_kernel.accumulate_and_record`): as
        ``record.add(s)`` after this method, and not if this method raises.

        Raises:
            ValueError: a vector of another length (nothing of the sample is counted), or
                a NaN timing figure (:meth:`LogHistogram.add`); with ``record``, also the
                recording's refusal (:meth:`RunLogBuilder.add`; the figures counted it).
        """
        t = s.t
        if record is None:
            taken = self._accumulate(
                t, self._settled_from, s.failsafe, s.r, s.y, s.y_nominal, s.command,
                self._counts, self._peak, self._sq_total, self._sq_comp,
                self._max_error, self._model_match, self._scratch,
            )  # fmt: skip
            row_refused = False
        else:
            rows, n = record.next_row()
            answer = self._accumulate_and_record(
                t, self._settled_from, s.failsafe, s.r, s.y, s.y_nominal, s.command,
                self._counts, self._peak, self._sq_total, self._sq_comp,
                self._max_error, self._model_match, self._scratch,
                rows, n, s.saturated, s.actuator_state, s.step_us, s.latency_us,
            )  # fmt: skip
            taken = answer != self._kernel.FIGURES_REFUSED
            row_refused = answer == self._kernel.ROW_REFUSED
        if not taken:
            raise ValueError(
                f"sample does not fit {len(self.channels)} channels and {len(self._peak)} "
                f"actuators: r {len(s.r)}, y {len(s.y)}, y_nominal {len(s.y_nominal)}, "
                f"command {len(s.command)}"
            )
        self._counted(t, s.y, s.failsafe, s.step_us, s.latency_us)
        if record is not None:
            if row_refused:
                raise record.refusal(s)
            record.n += 1

    def figures(self) -> tuple:
        """The running figures packed: ``(settle_s, counts, figures, m)``, ``figures`` the one
        float64 array whose parts (:func:`companion.runtime.summary_kernel.figure_parts` of
        it and the ``m`` actuators) :func:`~companion.runtime.summary_kernel.accumulate`
        takes after ``counts``. A caller that counts a sample with them in its own compiled
        call finishes it with :meth:`add_counted`."""
        return self._settled_from, self._counts, self._figures, self._figures_m

    def add_counted(
        self,
        answer: int,
        t: float,
        y: np.ndarray,
        step_us: float,
        latency_us: float,
        record: RunLogBuilder | None = None,
    ) -> None:
        """Finish a step outside failsafe that a compiled call counted with :meth:`figures`
        (and wrote into ``record``'s next row, its timing columns left for this method):
        ``answer`` is that call's (:data:`~companion.runtime.summary_kernel.RECORDED`, ...),
        the rest as :meth:`add`'s sample (``t`` s, output ``y``, timing in us).

        Raises:
            ValueError: as :meth:`add` for the same sample.
        """
        kernel = self._kernel
        if answer == kernel.FIGURES_REFUSED:
            raise ValueError(f"sample does not fit {len(self.channels)} channels: y {len(y)}")
        self._counted(t, y, False, step_us, latency_us)
        if record is not None:
            if answer == kernel.ROW_REFUSED:
                raise ValueError(f"sample does not fit a row of p={record.p}, m={record.m}")
            rows, n = record.next_row()
            rows[n, -2] = step_us  # the last two columns (companion.runlog_kernel.write_sample)
            rows[n, -1] = latency_us
            record.n += 1

    def _counted(
        self, t: float, y: np.ndarray, failsafe: bool, step_us: float, latency_us: float
    ) -> None:
        """What a counted sample changes beyond the compiled figures: its time, the timing
        histograms, the overshoot windows."""
        self.last_t = t
        self.step_us.add(step_us)
        self.latency_us.add(latency_us)
        if not (failsafe or t <= self._quiet_until):
            yl = y.tolist()
            for ov in self._overshoot:
                if t > ov.quiet_until:
                    ov.add(t, yl[ov.channel])
            self._quiet_until = min(ov.quiet_until for ov in self._overshoot)

    def engage(self, t0: float) -> None:
        """A new engagement (a restarted vehicle flown from its trajectory's start) at run
        time ``t0`` (s): the overshoot windows follow the trajectory's steps from ``t0`` on
        (:meth:`StepOvershoot.engage`), and model match pauses for ``settle_s`` again, as
        after the first start. The other figures go on over the whole run."""
        for ov in self._overshoot:
            ov.engage(t0)
        self._quiet_until = -math.inf
        self._settled_from = float(t0) + self.settle_s

    @property
    def actuator_peak(self) -> np.ndarray:
        """Largest ``|command|`` of each actuator so far (physical units)."""
        return self._peak.copy()

    def tracking(self, name: str) -> dict[str, float | None]:
        """Channel ``name``'s rms and max of ``|r - y|`` over the samples outside failsafe
        (m or rad; ``None`` before the first such sample)."""
        j = self.channels.index(name)
        ok = int(self._counts[OK_SAMPLES])
        return {
            "rms_error": float(np.sqrt(self._sq_total[j] / ok)) if ok else None,
            "max_error": float(self._max_error[j]) if ok else None,
        }

    def channel(self, name: str, duration_s: float) -> dict[str, float | None]:
        """The figures of channel ``name``: overshoot %, rms and max error, model match."""
        j = self.channels.index(name)
        settled = int(self._counts[SETTLED_SAMPLES])
        return {
            "overshoot_pct": self._overshoot[j].result(duration_s),
            **self.tracking(name),
            "model_match_max": float(self._model_match[j]) if settled else None,
        }

    @classmethod
    def of_log(
        cls,
        log: RunLog,
        after_s: float = -math.inf,
        steps: Callable[[float], Sequence[StepLike]] | None = None,
        settle_s: float = 2.0,
    ) -> RunStatistics:
        """The statistics of a recorded run's samples at plant time ``t >= after_s`` (s).

        The same accumulation as in flight (:meth:`add`, sample by sample): over the
        whole log of a run with one engagement they are the run summary's figures (the
        log does not keep when a restarted vehicle was engaged again). ``steps`` as in the constructor
        (default: no steps, so no overshoot figures). The log's timing columns
        (``extra["step_us"]``, ``extra["latency_us"]``) are counted where it has them.
        """
        stats = cls(log.channels, log.actuator_limits, steps or _no_steps, settle_s=settle_s)
        n, m = len(log.t), len(log.actuator_names)
        failsafe = log.extra.get("failsafe", np.zeros(n, dtype=bool)).astype(bool)
        step_us = log.extra.get("step_us", np.zeros(n))
        latency_us = log.extra.get("latency_us", np.zeros(n))
        unused = np.zeros(m)  # saturated, actuator_state: not used by the figures
        for k in np.flatnonzero(log.t >= after_s):
            stats.add(
                Sample(
                    float(log.t[k]), log.reference[k], log.output[k], log.nominal[k],
                    log.actuators[k], unused, unused, bool(failsafe[k]),
                    float(step_us[k]), float(latency_us[k]),
                )
            )  # fmt: skip
        return stats


def _no_steps(horizon: float) -> Sequence[StepLike]:
    """A trajectory without discontinuities."""
    return ()


def summarize(
    stats: RunStatistics,
    *,
    vehicle: str,
    mode: str,
    actuator_names: Sequence[str],
    duration_s: float,
    lockstep: bool,
    rate_hz: float,
    saturated_steps: int,
    deadline_misses: int,
    failsafe_events: int,
    link: dict[str, int] | None = None,
) -> dict[str, Any]:
    """Build the summary dictionary from a run's streamed statistics.

    ``model_match_max`` is the largest ``|y - y_nominal|`` after ``stats.settle_s``
    of each engagement (reported as ``model_match_after_s``), ``rms_error`` and ``max_error`` are over
    the whole run; all in the channel's unit (m or rad). Samples taken in
    failsafe are excluded from the error figures. ``p50_step_us`` and
    ``p99_step_us`` carry the relative accuracy of :class:`LogHistogram` (0.5 %).
    ``link``, if given, becomes the ``"link"`` key: the link's rejection
    counters by reason (``rx_foreign``, ``rx_other_target``,
    ``rx_rejected_signing``, ``bad_data``, their total ``rx_rejected``; counts).
    """
    channels = {name: stats.channel(name, duration_s) for name in SUMMARY_CHANNELS[vehicle]}
    limits = np.max(np.abs(stats.actuator_limits), axis=1)
    out = {
        "vehicle": vehicle,
        "mode": mode,
        "duration_s": float(duration_s),
        "lockstep": bool(lockstep),
        "channels": channels,
        "actuators": {
            "names": list(actuator_names),
            "peak": [float(v) for v in stats.actuator_peak],
            "limit": [float(v) for v in limits],
            "saturated_steps": int(saturated_steps),
        },
        "loop": {
            "steps": int(stats.steps),
            "rate_hz": float(rate_hz),
            "p50_step_us": stats.step_us.quantile(0.50),
            "p99_step_us": stats.step_us.quantile(0.99),
            "deadline_misses": int(deadline_misses),
        },
        "failsafe_events": int(failsafe_events),
        "model_match_after_s": float(stats.settle_s),
    }
    if link is not None:
        out["link"] = {str(k): int(v) for k, v in link.items()}
    return out


def format_table(summary: dict[str, Any]) -> str:
    """A plain-text table of the summary for the terminal."""
    lines = [
        f"vehicle {summary['vehicle']}  mode {summary['mode']}  duration {summary['duration_s']:.1f} s  "
        f"{'lockstep' if summary['lockstep'] else 'real time'}",
        "",
        f"{'channel':<8}{'overshoot %':>12}{'rms error':>12}{'max error':>12}{'model match':>13}  unit",
    ]

    def fmt(v, spec):
        return format(v, spec) if v is not None else "-"

    for name, c in summary["channels"].items():
        unit = "m" if name in ("x", "y", "z") else "rad"
        lines.append(
            f"{name:<8}{fmt(c['overshoot_pct'], '12.2f')}{fmt(c['rms_error'], '12.4f')}"
            f"{fmt(c['max_error'], '12.4f')}{fmt(c['model_match_max'], '13.4f')}  {unit}"
        )
    a = summary["actuators"]
    lines.append("")
    lines.append(f"{'actuator':<8}{'peak':>12}{'limit':>12}")
    for name, pk, lim in zip(a.get("names", [""] * len(a["peak"])), a["peak"], a["limit"]):
        lines.append(f"{name:<8}{pk:12.3f}{lim:12.3f}")
    lp = summary["loop"]
    lines.append("")
    lines.append(
        f"saturated steps {a['saturated_steps']}   loop steps {lp['steps']} at {lp['rate_hz']:.0f} Hz   "
        f"step p99 {fmt(lp['p99_step_us'], '.0f')} us   deadline misses {lp['deadline_misses']}   "
        f"failsafe events {summary['failsafe_events']}"
    )
    lines.append(
        f"(model match measured after the first {summary.get('model_match_after_s', 0):.0f} s)"
    )
    if summary.get("plant_restarts"):
        lines.append(
            f"plant restarts {summary['plant_restarts']}, engagements {summary.get('engagements')}"
            f" (each from t = 0 of the trajectory), failsafe exits {summary.get('failsafe_exits')}"
        )
    if summary.get("ended"):
        lines.append(f"ended: {summary['ended']} ({summary.get('reason', '')})")
    return "\n".join(lines)
