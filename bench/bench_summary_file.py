"""Benchmark: does rewriting the run summary every second (``--json``) move the loop's timing?

Real-time runs of the companion against ``ffb-sitl`` on loopback (``--lockstep``: lockstep
runs against the plant in this process, less noise), alternately without
and with the periodic summary file (``CompanionRun.summary_path``), in pairs so that
the machine's load falls on both alike. Prints, per run: steps, step p50/p99 (us, the
control step's compute), state-to-command latency p50/p99 (us), deadline misses, and
with the file the number of summaries written and the loop's cost of handing one over
(building the summary and handing it to the writer thread, us: p50 and max). Asserts nothing. Usage::

    python bench/bench_summary_file.py [--vehicle quadrotor] [--duration 20] [--pairs 2]
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.runtime.config import LinkConfig, LoopConfig  # noqa: E402
from companion.runtime.loop import Loop  # noqa: E402
from companion.runtime.plant_process import PlantOptions, PlantProcess  # noqa: E402
from companion.runtime.run import CompanionRun  # noqa: E402
from companion.trajectories import default_trajectory_name, make_trajectory  # noqa: E402


def one_run(vehicle: str, duration: float, summary_path: str | None, lockstep: bool) -> dict:
    """One run (real time, or lockstep against the plant in this process); the timing figures
    (and the hand-over costs with a summary file)."""
    offers: list[float] = []
    offer = Loop._offer_summary

    def timed_offer(self):  # the loop's whole cost of a due hand-over: the summary, the offer
        due = self.summary_sink.due
        hits: list[bool] = []

        def counted(now):
            hits.append(due(now))
            return hits[-1]

        self.summary_sink.due = counted
        t0 = time.perf_counter()
        offer(self)
        dt = (time.perf_counter() - t0) * 1e6
        self.summary_sink.due = due
        if hits and hits[0]:
            offers.append(dt)

    Loop._offer_summary = timed_offer  # type: ignore[method-assign]
    try:
        cfg = LoopConfig(vehicle=vehicle, duration_s=duration, lockstep=lockstep, record=False)
        traj = make_trajectory(default_trajectory_name(vehicle), vehicle)
        opts = PlantOptions(vehicle=vehicle, lockstep=lockstep)
        with PlantProcess(opts, in_process=lockstep) as plant:
            run = CompanionRun(
                cfg, LinkConfig(connection=plant.connection), traj, summary_path=summary_path
            )
            res = run.run()
    finally:
        Loop._offer_summary = offer  # type: ignore[method-assign]
    st = res.stats
    assert st is not None
    costly = offers
    return {
        "steps": res.summary["loop"]["steps"],
        "step_p50": st.step_us.quantile(0.5),
        "step_p99": st.step_us.quantile(0.99),
        "lat_p50": st.latency_us.quantile(0.5),
        "lat_p99": st.latency_us.quantile(0.99),
        "misses": res.summary["loop"]["deadline_misses"],
        "handover_p50": float(np.median(costly)) if costly else None,
        "handover_max": float(max(costly)) if costly else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--vehicle", choices=("trirotor", "quadrotor"), default="quadrotor")
    ap.add_argument("--duration", type=float, default=20.0, help="s of each run (default 20)")
    ap.add_argument("--pairs", type=int, default=2, help="off/on pairs (default 2)")
    ap.add_argument(
        "--lockstep", action="store_true", help="lockstep, the plant in this process (less noise)"
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    print(
        f"{args.vehicle}, {'lockstep' if args.lockstep else 'real time'} at 250 Hz, "
        f"{args.duration:g} s of plant time per run, summary file "
        "rewritten every 1 s or not"
    )
    print(
        f"{'file':<6}{'steps':>7}{'step p50':>10}{'step p99':>10}{'lat p50':>9}{'lat p99':>9}"
        f"{'misses':>8}{'hand-over p50/max us':>22}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.pairs):
            for with_file in (False, True):
                path = str(Path(tmp) / "run.json") if with_file else None
                r = one_run(args.vehicle, args.duration, path, args.lockstep)
                hand = (
                    f"{r['handover_p50']:.0f} / {r['handover_max']:.0f}"
                    if r["handover_p50"] is not None
                    else "-"
                )
                print(
                    f"{'on' if with_file else 'off':<6}{r['steps']:>7}{r['step_p50']:10.1f}"
                    f"{r['step_p99']:10.1f}{r['lat_p50']:9.0f}{r['lat_p99']:9.0f}"
                    f"{r['misses']:>8}{hand:>22}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
