"""Overlay figures of ``ffb demo --compare``: the three runs on one set of axes.

Per channel: the trajectory, the designed nominal response of each run (Ff/Fb:
``N_s F r_d``; with preview: ``N_s F (N_s F)^-1 r_d``, on the trajectory after
the start-up blend) and the three measured responses; and every actuator
command of the three runs against its limits. Pure plotting.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.runlog import RunLog  # noqa: E402
from companion.runtime.comparison import MODES  # noqa: E402

_COLOURS = {"ffb": "tab:blue", "fb": "tab:orange", "ffb_preview": "tab:purple"}


def _channel_figure(logs: dict[str, RunLog], names, unit: str, scale: float, path: Path) -> Path:
    first = next(iter(logs.values()))
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.4 * len(names)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), names):
        j = first.channels.index(name)
        ax.plot(first.t, scale * first.reference[:, j], "k--", lw=1.0, label="trajectory")
        for key, log in logs.items():
            c = _COLOURS.get(key, None)
            ax.plot(
                log.t,
                scale * log.nominal[:, j],
                color=c,
                lw=0.8,
                ls=":",
                alpha=0.9,
                label=f"nominal, {MODES.get(key, key)}",
            )
            ax.plot(log.t, scale * log.output[:, j], color=c, lw=1.2, label=MODES.get(key, key))
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(True, alpha=0.3)
    axes = np.atleast_1d(axes)
    axes[0].legend(loc="best", fontsize=7, ncol=2)
    runs = ", ".join(MODES.get(key, key) for key in logs)
    axes[0].set_title(f"{first.vehicle}: {runs} ({first.label})")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _actuator_figure(logs: dict[str, RunLog], path: Path) -> Path:
    first = next(iter(logs.values()))
    m = len(first.actuator_names)
    fig, axes = plt.subplots(m, 1, figsize=(9, 1.8 * m), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        name = first.actuator_names[i]
        servo = name.startswith("servo")
        motor = name.startswith("motor")
        scale = 180.0 / math.pi if servo else (60.0 / (2 * math.pi) if motor else 1.0)
        unit = "deg" if servo else ("RPM" if motor else "V")
        for key, log in logs.items():
            ax.plot(
                log.t,
                scale * log.actuators[:, i],
                color=_COLOURS.get(key),
                lw=1.0,
                label=MODES.get(key, key),
            )
        for lim in first.actuator_limits[i]:
            ax.axhline(scale * lim, color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(True, alpha=0.3)
    axes = np.atleast_1d(axes)
    axes[0].legend(loc="best", fontsize=7, ncol=3)
    axes[0].set_title(f"{first.vehicle}: actuator commands against their limits (dashed)")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_comparison(logs: dict[str, RunLog], out_dir: str | Path) -> list[Path]:
    """Write the overlay figures for runs keyed ``ffb``, ``fb``, ``ffb_preview``; return the paths.

    File names: ``<vehicle>_compare_<label>_<figure>.png``.
    """
    logs = {k: v for k, v in logs.items() if v is not None and len(v.t)}
    if not logs:
        raise ValueError("no run log to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    first = next(iter(logs.values()))
    stem = f"{first.vehicle}_compare_{first.label}"
    paths = []
    if first.vehicle == "trirotor":
        paths.append(
            _channel_figure(logs, ("x", "y", "z"), "m", 1.0, out / f"{stem}_positions.png")
        )
        paths.append(
            _channel_figure(
                logs, ("roll", "pitch", "yaw"), "deg", 180.0 / math.pi, out / f"{stem}_attitude.png"
            )
        )
    else:
        paths.append(
            _channel_figure(
                logs, ("pitch", "roll", "yaw"), "rad", 1.0, out / f"{stem}_attitude.png"
            )
        )
    paths.append(_actuator_figure(logs, out / f"{stem}_actuators.png"))
    return paths
