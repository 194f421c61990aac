"""Benchmark of campaign throughput: runs per minute on the default LocalCluster.

Runs the example spec (``ffb campaign --example``: tri-rotor helix, the paper's
uncertainty family, disturbances, noise, both modes) with ``--runs`` runs of
``--seconds`` s each into a temporary directory and prints the wall time
(cluster start-up included), runs per minute and the aggregate real-time
factor (simulated s per wall s over all workers). Asserts nothing.

Target (2-core machine): 200 runs of 25 s in under 4 minutes (aggregate 21x).

    python bench/bench_campaign.py [--runs 20] [--seconds 25] [--workers K]
                                   [--plant-host memory|process]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.campaign.dataset import read_table  # noqa: E402
from companion.campaign.driver import run_campaign  # noqa: E402
from companion.campaign.spec import EXAMPLE_SPEC, spec_from_dict  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--runs", type=int, default=20, help="number of runs (default 20)")
    ap.add_argument("--seconds", type=float, default=25.0, help="flight length, s (default 25)")
    ap.add_argument("--workers", type=int, default=None, help="workers (default one per core)")
    ap.add_argument(
        "--plant-host",
        choices=("memory", "process"),
        default="memory",
        help="each run's plant in the worker (memory pipe, default) or an ffb-sitl child (UDP)",
    )
    args = ap.parse_args(argv)
    spec = dataclasses.replace(
        spec_from_dict(tomllib.loads(EXAMPLE_SPEC)), duration_s=args.seconds, runs=args.runs
    )
    with tempfile.TemporaryDirectory(prefix="ffb-bench-campaign-") as tmp:
        out = Path(tmp) / "results.parquet"
        outcome = run_campaign(
            spec, out, workers=args.workers, stream=sys.stderr, plant_host=args.plant_host
        )
        rows = read_table(out).to_pylist()
    wall = outcome.wall_s
    sim = sum(r["duration_s"] for r in rows if r["status"] == "ok")
    per_run = sorted(r["wall_s"] for r in rows)
    print(
        f"campaign: {len(rows)} runs of {args.seconds:g} s on {args.workers or os.cpu_count()} workers "
        f"in {wall:.1f} s wall (cluster start-up included): {len(rows) / wall * 60:.1f} runs/min, "
        f"aggregate {sim / wall:.1f}x real time; per run wall median {per_run[len(per_run) // 2]:.2f} s; "
        f"{outcome.errors} errors; load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"  200 runs at this rate: {200 / (len(rows) / wall):.0f} s (target < 240 s, stretch 120 s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
