"""Make the documentation's figures from flights: ``python docs/make_figures.py``.

Every figure is drawn from runs this script makes, with the product's own
pieces: the flights are ``ffb demo --lockstep --in-process --no-telemetry``
scenarios (the plant in this process behind the in-memory MAVLink pipe), drawn
by the demo's comparison plots (:mod:`companion.plotting.overlay`); the campaign
is a small ``ffb campaign`` of the example spec, drawn by the campaign report;
the 2-DOF comparison is ``ffb design compare --figures``. Written to
``docs/figures/`` (or ``--out``):

* ``helix_preview.png``: the tri-rotor's helix from above, Ff/Fb alone and with
  preview feedforward, and the position error of both over time;
* ``helix_compare_positions.png``: x, y, z of Ff/Fb, feedback only (the same
  ``K``) and Ff/Fb with preview against the trajectory and the designed responses;
* ``trainer_square_waves.png``: the trainer's pitch and roll square waves,
  Ff/Fb against feedback only;
* ``campaign_envelope.png``: the tracked paths of a small campaign against the
  reference, per mode;
* ``trirotor_compare.png``: Ff/Fb, feedback only and 2-DOF loop shaping, unit
  steps (design only, no flight).

The live 3D view (``foxglove_live.png``) is a screenshot of the Foxglove app and
the two 200-run campaign figures come from ``ffb campaign report --figures`` on
the example campaign (about 2 minutes on 2 cores); this script leaves them as
they are. About a minute on one core.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.campaign.report import analyse, write_figures  # noqa: E402
from companion.campaign.run import run as campaign_run  # noqa: E402
from companion.campaign.spec import EXAMPLE_SPEC, spec_from_dict  # noqa: E402
from companion.cli import main as ffb_main  # noqa: E402
from companion.commands.companion_run import loop_config, trajectory_from_args  # noqa: E402
from companion.commands.demo import (  # noqa: E402
    parse_demo_arguments,
    plant_model_options,
    run_scenario,
)
from companion.plotting.overlay import plot_comparison  # noqa: E402
from companion.runlog import RunLog  # noqa: E402

#: Flight lengths (s of plant time): one helix start-up and a few seconds beyond it; the
#: trainer's square waves (periods 12 s and 8 s) through both edges of each.
HELIX_S = 12.0
SQUARE_S = 20.0


def fly(*options: str) -> RunLog:
    """One lockstep flight with these ``ffb demo`` options; its time series."""
    args = parse_demo_arguments(["demo", "--lockstep", "--in-process", "--no-telemetry", *options])
    cfg = loop_config(args, record=True)
    extra, start = plant_model_options(args)
    result = run_scenario(
        cfg,
        uncertainty=args.uncertainty,
        disturbance=args.disturbance,
        seed=args.seed,
        label="nominal_preview" if args.preview else "nominal",
        trajectory=trajectory_from_args(args),
        plant_extra=tuple(extra),
        initial_position=start,
        in_process=True,
    )
    if result.log is None or not len(result.log.t):
        raise RuntimeError(f"ffb demo {' '.join(options)}: no time series")
    return result.log


def _positions(log: RunLog, which: np.ndarray) -> np.ndarray:
    return which[:, [log.channels.index(c) for c in ("x", "y", "z")]]


def helix_figure(ffb: RunLog, preview: RunLog, path: Path) -> Path:
    """Top view of the helix and the position error over time, Ff/Fb with and without preview."""
    trajectory = _positions(ffb, ffb.reference)  # the helix itself (no preview: r = r_d)
    fig, (top, err) = plt.subplots(1, 2, figsize=(10, 4.2), gridspec_kw={"width_ratios": [1, 1.3]})
    every = [int(np.searchsorted(ffb.t, s)) for s in np.arange(2.0, ffb.t[-1] + 1e-9, 2.0)]
    top.plot(trajectory[:, 0], trajectory[:, 1], "k--", lw=1.0, label="trajectory")
    top.plot(trajectory[every, 0], trajectory[every, 1], "ko", ms=5)
    for log, colour, name in (
        (ffb, "tab:blue", "Ff/Fb"),
        (preview, "tab:purple", "Ff/Fb + preview"),
    ):
        y = _positions(log, log.output)
        top.plot(y[:, 0], y[:, 1], color=colour, lw=1.4, label=name)
        top.plot(y[every, 0], y[every, 1], "o", color=colour, ms=4, mfc="none")
        n = min(len(y), len(trajectory))
        e = np.linalg.norm(y[:n] - trajectory[:n], axis=1)
        err.semilogy(log.t[:n], 100.0 * np.maximum(e, 1e-4), color=colour, lw=1.2, label=name)
        after = e[log.t[:n] >= 2.0]
        print(
            f"  {name}: |position - trajectory| after 2 s: "
            f"{100 * after.min():.2f}-{100 * after.max():.2f} cm, "
            f"rms {100 * np.sqrt(np.mean(after**2)):.2f} cm"
        )
    top.set_xlabel("x (m, earth NWU)")
    top.set_ylabel("y (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.grid(True, alpha=0.3)
    top.legend(fontsize=8, loc="best")
    top.set_title(f"tri-rotor helix from above (dots: every 2 s of {ffb.t[-1]:.0f} s)")
    err.set_xlabel("time (s)")
    err.set_ylabel("|position - trajectory| (cm)")
    err.grid(True, which="both", alpha=0.3)
    err.legend(fontsize=8, loc="best")
    err.set_title("position error (preview: after its 2 s start-up blend)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def small_campaign(runs: int, duration_s: float) -> list[dict]:
    """``runs`` runs of the example campaign spec, shortened to ``duration_s``, in this process."""
    doc = tomllib.loads(EXAMPLE_SPEC)
    doc["campaign"]["runs"] = runs
    doc["trajectory"]["duration_s"] = duration_s
    spec = spec_from_dict(doc)
    rows = [campaign_run(spec, i, plant_host="memory") for i in range(runs)]
    errors = [r["error"] for r in rows if r["status"] != "ok"]
    if errors:
        raise RuntimeError(f"campaign runs failed: {errors}")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Fly, draw, and copy the figures into ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument(
        "--campaign-runs", type=int, default=16, help="runs of the small campaign (default 16)"
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    made: list[Path] = []
    with tempfile.TemporaryDirectory(prefix="ffb-figures-") as tmp:
        work = Path(tmp)
        print(f"helix: Ff/Fb, feedback only, Ff/Fb + preview ({HELIX_S:g} s each)", flush=True)
        duration = ("--duration", repr(HELIX_S))
        ffb = fly(*duration)
        fb = fly(*duration, "--mode", "fb")
        preview = fly(*duration, "--preview")
        made.append(helix_figure(ffb, preview, args.out / "helix_preview.png"))
        for p in plot_comparison({"ffb": ffb, "fb": fb, "ffb_preview": preview}, work / "helix"):
            if p.name.endswith("_positions.png"):
                made.append(Path(shutil.copy(p, args.out / "helix_compare_positions.png")))

        print(f"trainer: square waves, Ff/Fb and feedback only ({SQUARE_S:g} s each)", flush=True)
        duration = ("--vehicle", "quadrotor", "--duration", repr(SQUARE_S))
        logs = {"ffb": fly(*duration), "fb": fly(*duration, "--mode", "fb")}
        for p in plot_comparison(logs, work / "trainer"):
            if p.name.endswith("_attitude.png"):
                made.append(Path(shutil.copy(p, args.out / "trainer_square_waves.png")))

        print(f"campaign: {args.campaign_runs} runs of the example spec, 10 s each", flush=True)
        rows = small_campaign(args.campaign_runs, 10.0)
        write_figures(rows, analyse(rows), work / "campaign")
        made.append(
            Path(
                shutil.copy(work / "campaign" / "envelope.png", args.out / "campaign_envelope.png")
            )
        )

        print("design: Ff/Fb, feedback only and 2-DOF loop shaping (tri-rotor)", flush=True)
        if ffb_main(
            ["design", "compare", "--example", "trirotor", "--figures", str(work / "2dof")]
        ):
            raise RuntimeError("ffb design compare failed")
        made.append(
            Path(
                shutil.copy(
                    work / "2dof" / "trirotor_compare.png", args.out / "trirotor_compare.png"
                )
            )
        )
    for p in made:
        print(f"  {p}")
    print(f"{len(made)} figures in {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
