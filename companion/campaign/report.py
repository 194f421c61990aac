"""``ffb campaign report``: pass rates with intervals, quantiles, worst runs, factor bins, figures.

:func:`analyse` is pure (rows in, a dictionary out); :func:`format_report`
makes the text; :func:`write_figures` is the only part that writes files.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.linear import linear_guarantee
from companion.campaign.run import TIMING_COLUMNS
from companion.campaign.stats import clopper_pearson, wilson

#: Row columns that are bookkeeping, not figures of the flight.
_NOT_FIGURES = {"index", "sample", "seed", "duration_s", "steps", "passed", *TIMING_COLUMNS}
WORST = 5
BINS = 4


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def figure_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Numeric per-run figures (overshoot, rms, max error, model match, peaks, counts)."""
    keys: dict[str, None] = {}
    for r in rows:
        for k, v in r.items():
            if k in _NOT_FIGURES or k.startswith(("f_", "trace_")):
                continue
            if v is None or _is_number(v):
                keys.setdefault(k, None)
    return [k for k in keys if any(_is_number(r.get(k)) for r in rows)]


def factor_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Factors that vary over the campaign (``f_*`` columns with more than one value)."""
    out = []
    for k in rows[0]:
        if k.startswith("f_") and len({repr(r.get(k)) for r in rows}) > 1:
            out.append(k)
    return out


def _values(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    return np.array(
        [float(r[key]) if _is_number(r.get(key)) else np.nan for r in rows], dtype=float
    )


def _rate(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    k = sum(bool(r.get("passed")) for r in rows)
    return {
        "n": n,
        "passed": k,
        "rate": k / n if n else float("nan"),
        "wilson": wilson(k, n) if n else (float("nan"),) * 2,
        "clopper_pearson": clopper_pearson(k, n) if n else (float("nan"),) * 2,
    }


def _bins(values: np.ndarray) -> list[tuple[float, float]]:
    finite = np.unique(values[np.isfinite(values)])
    if finite.size <= BINS:
        return [(float(v), float(v)) for v in finite]
    edges = np.quantile(finite, np.linspace(0, 1, BINS + 1))
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def analyse(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Everything the report says, from the rows of the results table.

    Raises:
        ValueError: no rows.
    """
    if not rows:
        raise ValueError("the results table has no rows")
    rows = sorted(rows, key=lambda r: r["index"])
    modes = sorted({r["mode"] for r in rows})
    by_mode = {m: [r for r in rows if r["mode"] == m] for m in modes}
    idx = [r["index"] for r in rows]
    out: dict[str, Any] = {
        "campaign": rows[0].get("campaign", ""),
        "vehicle": rows[0].get("vehicle", ""),
        "runs": len(rows),
        "errors": sum(r.get("status") != "ok" for r in rows),
        "missing": sorted(set(range(max(idx) + 1)) - set(idx)),
        "duplicates": len(idx) - len(set(idx)),
        "pass_rate": {m: _rate(rs) for m, rs in by_mode.items()},
        "wall_s_total": float(np.nansum(_values(rows, "wall_s"))),
        "flight_s_total": float(np.nansum(_values(rows, "duration_s"))),
    }
    q: dict[str, dict[str, list[float] | None]] = {}
    for key in figure_columns(rows):
        q[key] = {}
        for m, rs in by_mode.items():
            v = _values(rs, key)
            v = v[np.isfinite(v)]
            q[key][m] = (
                [float(x) for x in np.quantile(v, (0.05, 0.5, 0.95))] + [float(v.max())]
                if v.size
                else None
            )
    out["quantiles"] = q

    def badness(r: dict[str, Any]) -> float:
        if r.get("status") != "ok":
            return math.inf
        found: list[Any] = [r[k] for k in r if k.startswith("model_match_max_")]
        mm = [float(v) for v in found if _is_number(v) and math.isfinite(v)]
        return max(mm) if mm else math.inf

    worst = sorted((r for r in rows if not r.get("passed")), key=badness, reverse=True)
    worst = worst or sorted(rows, key=badness, reverse=True)
    out["worst"] = [
        {
            "index": r["index"],
            "mode": r["mode"],
            "reason": r.get("reason", ""),
            "worst_model_match": badness(r),
            "replay": r.get("replay", ""),
        }
        for r in worst[:WORST]
    ]
    factors = {}
    for key in factor_columns(rows):
        vals = [r.get(key) for r in rows]
        if all(_is_number(v) for v in vals):
            bins = []
            for lo, hi in _bins(_values(rows, key)):
                sel = [r for r in rows if lo <= float(r[key]) <= hi]
                bins.append(
                    {
                        "lo": lo,
                        "hi": hi,
                        **{m: _rate([r for r in sel if r["mode"] == m]) for m in modes},
                    }
                )
        else:
            bins = [
                {
                    "value": v,
                    **{
                        m: _rate([r for r in rows if r.get(key) == v and r["mode"] == m])
                        for m in modes
                    },
                }
                for v in sorted({str(x) for x in vals})
            ]
        factors[key[2:]] = bins
    out["factors"] = factors
    out["linear"] = linear_guarantee(rows)
    out["errors_list"] = [
        {"index": r["index"], "error": r.get("error", "")} for r in rows if r.get("status") != "ok"
    ][:WORST]
    return out


def _pct(x: float) -> str:
    return f"{100 * x:5.1f} %" if math.isfinite(x) else "   - "


def format_report(a: dict[str, Any]) -> str:
    """The report as plain text."""
    lines = [
        f"campaign {a['campaign']!r} ({a['vehicle']}): {a['runs']} runs, {a['errors']} errors, "
        f"{len(a['missing'])} missing indices, {a['duplicates']} duplicates",
        f"flight time {a['flight_s_total']:.0f} s in {a['wall_s_total']:.0f} s of run wall time",
        "",
        "pass rate per mode (95 % intervals)",
    ]
    for m, r in a["pass_rate"].items():
        w, cp = r["wilson"], r["clopper_pearson"]
        lines.append(
            f"  {m:4s} {r['passed']:4d}/{r['n']:<4d} {_pct(r['rate'])}   Wilson [{_pct(w[0])}, {_pct(w[1])}]"
            f"   Clopper-Pearson [{_pct(cp[0])}, {_pct(cp[1])}]"
        )
    lines += ["", "quantiles per mode: p5 / p50 / p95 / max"]
    for key, per in a["quantiles"].items():
        cells = []
        for m, qv in per.items():
            cells.append(f"{m} " + (" / ".join(f"{v:.4g}" for v in qv) if qv else "-"))
        lines.append(f"  {key:24s} " + "   ".join(cells))
    lines += ["", "worst runs (largest model match; the command replays each exactly)"]
    for w in a["worst"]:
        lines.append(f"  run {w['index']} ({w['mode']}): {w['reason'] or 'passed'}")
        lines.append(f"    {w['replay']}")
    if a["errors_list"]:
        lines += ["", "errors"] + [f"  run {e['index']}: {e['error']}" for e in a["errors_list"]]
    lines += ["", "pass rate against each factor (runs per bin in brackets)"]
    for name, bins in a["factors"].items():
        lines.append(f"  {name}")
        for b in bins:
            label = f"{b['lo']:.4g} .. {b['hi']:.4g}" if "lo" in b else str(b["value"])
            rates = "   ".join(
                f"{m} {_pct(r['rate'])} ({r['n']})" for m, r in b.items() if isinstance(r, dict)
            )
            lines.append(f"    {label:24s} {rates}")
    if "linear" in a:
        lines += ["", a["linear"]["text"]]
    return "\n".join(lines)


def _unit(key: str) -> str:
    """The unit of a figure column: m for x/y/z, rad for the angles, 1 for fractions."""
    if key.startswith("peak_frac_"):
        return "fraction of limit"
    return "m" if key.rsplit("_", 1)[-1] in ("x", "y", "z") else "rad"


def write_figures(
    rows: Sequence[dict[str, Any]], analysis: dict[str, Any], out_dir: str | Path
) -> list[Path]:
    """CDFs per figure and mode, pass rate against each factor, and the tracked paths (PNG).

    ``envelope.png``: per mode, the min-max envelope of the passed runs' paths
    (shaded) and the 10-90 % band of all runs (dotted) against the reference.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    modes = sorted(analysis["pass_rate"])
    paths: list[Path] = []

    def save(fig, name: str) -> None:
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    keys = [
        k
        for k in analysis["quantiles"]
        if k.startswith(("model_match_max_", "rms_error_", "max_error_", "peak_frac_"))
    ]
    for key in keys:
        fig, ax = plt.subplots(figsize=(5, 3.4))
        spread: list[float] = []
        for m in modes:
            v = np.sort(_values([r for r in rows if r["mode"] == m], key))
            v = v[np.isfinite(v)]
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=m)
                spread += [float(v[0]), float(v[-1])]
        if spread and min(spread) > 0 and max(spread) > 100 * min(spread):
            ax.set_xscale("log")  # crashed flights lie decades beyond the rest
        ax.set_xlabel(f"{key} ({_unit(key)})")
        ax.set_ylabel("fraction of runs")
        ax.set_title(f"CDF of {key}")
        ax.grid(True, alpha=0.3)
        ax.legend()
        save(fig, f"cdf_{key}.png")
    for name, bins in analysis["factors"].items():
        fig, ax = plt.subplots(figsize=(5, 3.4))
        labels = [f"{b['lo']:.3g}-{b['hi']:.3g}" if "lo" in b else str(b["value"]) for b in bins]
        x = np.arange(len(bins))
        for j, m in enumerate(modes):
            rate = [b[m]["rate"] for b in bins]
            lo = [b[m]["wilson"][0] for b in bins]
            hi = [b[m]["wilson"][1] for b in bins]
            xs = x + 0.1 * (j - (len(modes) - 1) / 2)
            ax.errorbar(
                xs,
                rate,
                yerr=[np.subtract(rate, lo), np.subtract(hi, rate)],
                fmt="o",
                capsize=3,
                label=m,
            )
        ax.set_xticks(x, labels, rotation=20, fontsize=7)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name)
        ax.set_ylabel("pass rate (95 % Wilson)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        save(fig, f"pass_rate_{name}.png")
    traced = [r for r in rows if r.get("trace_t")]
    if traced:
        n_ch = len(traced[0]["trace_y"][0])
        fig, axes = plt.subplots(n_ch, 1, figsize=(6, 1.6 * n_ch), sharex=True)
        names = _channel_names(traced[0], n_ch)
        for m, colour in zip(modes, ("C0", "C1", "C2")):
            rs = [r for r in traced if r["mode"] == m]
            ok = [r for r in rs if r.get("passed")]
            if not rs:
                continue
            n = min(len(r["trace_t"]) for r in rs)
            t = np.asarray(rs[0]["trace_t"][:n])
            y = np.array([np.asarray(r["trace_y"][:n]) for r in rs])
            yp = np.array([np.asarray(r["trace_y"][:n]) for r in ok]) if ok else None
            for c, ax in enumerate(np.atleast_1d(axes)):
                lo, hi = np.percentile(y[:, :, c], (10, 90), axis=0)
                ax.plot(t, lo, color=colour, lw=0.8, ls=":", label=f"{m} all runs, 10-90 %")
                ax.plot(t, hi, color=colour, lw=0.8, ls=":")
                if yp is not None:
                    ax.fill_between(
                        t,
                        yp[:, :, c].min(axis=0),
                        yp[:, :, c].max(axis=0),
                        color=colour,
                        alpha=0.35,
                        label=f"{m} passed runs ({len(ok)}), min-max",
                    )
        ref = np.asarray(traced[0]["trace_r"])
        tr = np.asarray(traced[0]["trace_t"])
        for c, ax in enumerate(np.atleast_1d(axes)):
            ax.plot(tr, ref[:, c], "k--", lw=1, label="reference")
            ax.set_ylabel(names[c])
            ax.grid(True, alpha=0.3)
        np.atleast_1d(axes)[0].legend(fontsize=7, ncol=3)
        np.atleast_1d(axes)[-1].set_xlabel("t (s)")
        save(fig, "envelope.png")
    return paths


def _channel_names(row: dict[str, Any], n: int) -> list[str]:
    from companion.runtime.summary import SUMMARY_CHANNELS

    names = list(SUMMARY_CHANNELS.get(row.get("vehicle", ""), ()))
    units = ["m" if c in ("x", "y", "z") else "rad" for c in names]
    return (
        [f"{c} ({u})" for c, u in zip(names, units)]
        if len(names) == n
        else [f"ch {i}" for i in range(n)]
    )
