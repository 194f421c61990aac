"""Benchmark of campaign throughput: runs per minute on the default LocalCluster, before and after.

Runs the example spec (``ffb campaign --example``: tri-rotor helix, the paper's
uncertainty family, disturbances, noise, both modes) with ``--runs`` runs of
``--seconds`` s each into a temporary directory and prints the wall time
(cluster start-up included), runs per minute, the aggregate real-time factor
(simulated s per wall s over all workers), the CPU of the driver (this
process: the scheduler, the results' transfer, the part files) and the sum of
the runs' own CPU, the machine's speed (``bench/machine_speed.py``, before and
after) and the load average. Asserts nothing.

With ``--before REF`` the same campaign runs twice per round in new processes,
once on git revision ``REF`` of this repository (exported with ``git archive``)
and once on this tree, alternating which goes first; each side has its own numba
cache directory, warmed by an untimed two-run campaign first. The rows of the two
sides are compared without their timing columns.

Target (2-core machine): 1000 runs of 25 s in under 4 minutes (240 s).

    python bench/bench_campaign.py [--runs 20] [--seconds 25] [--workers K]
                                   [--plant-host memory|process] [--before REF] [--rounds 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if "--worker" in sys.argv:  # a side's worker: the product from its PYTHONPATH, bench/ from here
    sys.path.append(_ROOT)
else:
    sys.path.insert(0, _ROOT)

from bench.machine_speed import machine_reference_ms  # noqa: E402
from bench.revisions import REPO, export_revision, run_worker  # noqa: E402


def campaign(args: argparse.Namespace) -> dict:
    """One campaign in this process (the code on ``sys.path``); its figures and timing-free rows."""
    from companion.campaign.dataset import read_table
    from companion.campaign.driver import run_campaign
    from companion.campaign.run import TIMING_COLUMNS
    from companion.campaign.spec import EXAMPLE_SPEC, spec_from_dict

    spec = dataclasses.replace(
        spec_from_dict(tomllib.loads(EXAMPLE_SPEC)), duration_s=args.seconds, runs=args.runs
    )
    reference = machine_reference_ms()
    with tempfile.TemporaryDirectory(prefix="ffb-bench-campaign-") as tmp:
        out = Path(tmp) / "results.parquet"
        c0 = time.process_time()
        outcome = run_campaign(
            spec,
            out,
            workers=args.workers,
            stream=open(os.devnull, "w"),
            plant_host=args.plant_host,
        )
        driver_cpu = time.process_time() - c0
        rows = read_table(out).to_pylist()
    reference = max(reference, machine_reference_ms())
    per_run = sorted(r["wall_s"] for r in rows)
    kept = [
        {k: v for k, v in r.items() if k not in TIMING_COLUMNS}
        for r in sorted(rows, key=lambda r: r["index"])
    ]
    return {
        "code": str(Path(sys.modules["companion"].__file__).resolve().parents[1]),
        "runs": len(rows),
        "wall_s": outcome.wall_s,
        "sim_s": sum(r["duration_s"] for r in rows if r["status"] == "ok"),
        "per_run_wall_s": per_run[len(per_run) // 2],
        "runs_cpu_s": sum(r["cpu_s"] for r in rows),
        "driver_cpu_s": driver_cpu,
        "errors": outcome.errors,
        "reference_ms": reference,
        "load": os.getloadavg()[0],
        "rows": json.dumps(kept, sort_keys=True, default=repr),
    }


def _line(side: str, r: dict, seconds: float, workers: int) -> str:
    rate = r["runs"] / r["wall_s"]
    return (
        f"  {side:6s}: {r['runs']} runs of {seconds:g} s on {workers} workers in {r['wall_s']:.1f} s "
        f"wall (cluster start-up included): {rate * 60:.1f} runs/min, aggregate "
        f"{r['sim_s'] / r['wall_s']:.1f}x; per run wall median {r['per_run_wall_s']:.2f} s; runs' "
        f"CPU {r['runs_cpu_s']:.1f} s, driver CPU {r['driver_cpu_s']:.1f} s; {r['errors']} errors; "
        f"1000 runs at this rate: {1000 / rate:.0f} s (target < 240 s); machine reference "
        f"{r['reference_ms']:.1f} ms, load {r['load']:.2f}"
    )


def _in_process(tree: Path, cache: Path, argv: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    return run_worker(__file__, tree, argv, env, timeout=7200)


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
    ap.add_argument("--before", default=None, help="git revision of a 'before' side")
    ap.add_argument("--rounds", type=int, default=1, help="with --before: campaigns per side")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    workers = args.workers or os.cpu_count() or 1
    if args.worker:
        print(json.dumps(campaign(args)))
        return 0
    if args.before is None:
        r = campaign(args)
        print(_line("this", r, args.seconds, workers))
        return 0
    common = ["--seconds", repr(args.seconds), "--plant-host", args.plant_host]
    common += ["--workers", str(workers)]
    with tempfile.TemporaryDirectory(prefix="ffb-bench-campaign-trees-") as tmp:
        (Path(tmp) / "before").mkdir()
        trees = {"before": export_revision(args.before, Path(tmp) / "before"), "after": REPO}
        caches = {side: Path(tmp) / f"numba-{side}" for side in trees}
        for side in trees:  # numba compiles here, once per side, untimed
            caches[side].mkdir()
            _in_process(trees[side], caches[side], ["--runs", "2", "--seconds", "1", *common[2:]])
        results: dict[str, list[dict]] = {side: [] for side in trees}
        order = ["before", "after"]
        print(f"campaign bench: before {args.before}, after {REPO}")
        for k in range(args.rounds):
            for side in order if k % 2 == 0 else order[::-1]:
                r = _in_process(trees[side], caches[side], ["--runs", str(args.runs), *common])
                results[side].append(r)
                print(_line(side, r, args.seconds, workers))
    for side, runs in results.items():
        if len(runs) > 1:
            med = {
                k: statistics.median(r[k] for r in runs)
                for k in runs[0]
                if k not in ("code", "rows")
            }
            print(_line(f"{side} median", med, args.seconds, workers))
    same = len({r["rows"] for runs in results.values() for r in runs}) == 1
    print(
        "rows without their timing columns: "
        + ("the same on both sides" if same else "DIFFER between the sides or runs")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
