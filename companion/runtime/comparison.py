"""Side-by-side summaries of ``ffb demo --compare``: Ff/Fb, feedback only, Ff/Fb with preview.

Formatting of run summaries (:func:`companion.runtime.summary.summarize`); the
figures after the start-up are the summary's own (:class:`RunStatistics`) over
that window of the run's log.
"""

from __future__ import annotations

from typing import Any

from companion.runlog import RunLog
from companion.runtime.summary import RunStatistics

#: Run keys in table order, with their column titles.
MODES = {"ffb": "Ff/Fb", "fb": "feedback only", "ffb_preview": "Ff/Fb + preview"}

_METRICS = (
    ("rms_error", "rms error"),
    ("max_error", "max error"),
    ("overshoot_pct", "overshoot %"),
    ("model_match_max", "model match"),
)


#: Tracking after the start-up (preview's blend from rest onto the trajectory), s.
AFTER_S = 2.0


def tracking_after(log: RunLog, after_s: float = AFTER_S) -> dict[str, dict[str, float | None]]:
    """Per channel: rms and max of ``|r_d - y|`` over the samples at ``t >= after_s`` (m, rad).

    The run summary's figures (:meth:`RunStatistics.tracking`) of that window of the
    log: samples in failsafe are excluded, as in the run summary.
    """
    stats = RunStatistics.of_log(log, after_s)
    return {name: stats.tracking(name) for name in log.channels}


def _fmt(v: Any, spec: str = ".4f") -> str:
    return "-" if v is None else format(v, spec)


def _peak_fraction(actuators: dict[str, Any]) -> float:
    """Largest ``|command| / limit`` over the actuators (1 = at a limit)."""
    return max(p / lim for p, lim in zip(actuators["peak"], actuators["limit"]))


def format_comparison(
    summaries: dict[str, dict[str, Any]],
    refused: dict[str, str],
    after: dict[str, dict[str, dict[str, float | None]]] | None = None,
) -> str:
    """One plain-text table: a row per channel and metric, a column per run.

    ``summaries``: run key (``ffb``, ``fb``, ``ffb_preview``) -> summary;
    ``refused``: run key -> why that run was not made; ``after``: run key ->
    :func:`tracking_after` (rows "rms/max after N s").
    """
    keys = [k for k in MODES if k in summaries]
    if not keys:
        return "no run completed" + "".join(f"\n{MODES[k]}: {why}" for k, why in refused.items())
    first = summaries[keys[0]]
    width = 16
    head = f"{'channel':<8}{'metric':<16}" + "".join(f"{MODES[k]:>{width}}" for k in keys)
    lines = [
        f"vehicle {first['vehicle']}  duration {first['duration_s']:.1f} s  "
        f"{'lockstep' if first['lockstep'] else 'real time'}  (tracking against the trajectory)",
        "",
        head,
    ]
    for name in first["channels"]:
        unit = "m" if name in ("x", "y", "z") else "rad"
        for metric, title in _METRICS:
            values = [summaries[k]["channels"][name][metric] for k in keys]
            if all(v is None for v in values):
                continue
            spec = ".2f" if metric == "overshoot_pct" else ".4f"
            cells = "".join(f"{_fmt(v, spec):>{width}}" for v in values)
            label = title if metric == "overshoot_pct" else f"{title} {unit}"
            lines.append(f"{name:<8}{label:<16}{cells}")
        if after:
            for metric, title in (("rms_error", "rms"), ("max_error", "max")):
                cells = "".join(
                    f"{_fmt(after[k][name][metric]) if k in after else '-':>{width}}" for k in keys
                )
                lines.append(f"{name:<8}{f'{title} >{AFTER_S:g} s {unit}':<16}{cells}")
    lines.append("")
    peak = "".join(f"{_peak_fraction(summaries[k]['actuators']):>{width}.3f}" for k in keys)
    lines.append(f"{'':<8}{'actuator peak/limit':<16}{peak}")
    sat = "".join(f"{summaries[k]['actuators']['saturated_steps']:>{width}d}" for k in keys)
    lines.append(f"{'':<8}{'saturated':<16}{sat}")
    fs = "".join(f"{summaries[k]['failsafe_events']:>{width}d}" for k in keys)
    lines.append(f"{'':<8}{'failsafe':<16}{fs}")
    for k, why in refused.items():
        lines.append(f"{MODES.get(k, k)}: not run: {why}")
    return "\n".join(lines)


def comparison_document(
    summaries: dict[str, dict[str, Any]],
    refused: dict[str, str],
    after: dict[str, dict[str, dict[str, float | None]]] | None = None,
) -> dict[str, Any]:
    """The ``--compare --json`` document.

    ``{"runs": {key: summary}, "refused": {key: reason}, "after_s": s,
    "after_startup": {key: {channel: {"rms_error", "max_error"}}}}``.
    """
    return {
        "compare": list(MODES),
        "runs": {k: summaries[k] for k in MODES if k in summaries},
        "refused": dict(refused),
        "after_s": AFTER_S,
        "after_startup": dict(after or {}),
    }
