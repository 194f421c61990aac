"""Benchmark of ``ffb demo --lockstep`` as a user types it, before and after side by side.

    python bench/bench_demo.py [--before REF] [--rounds 3] [--duration 25] [--no-first-run]
                               [-- EXTRA DEMO OPTIONS]

Every run is the ``ffb`` console script next to this Python, ``ffb demo --lockstep``
(telemetry on, as typed), in a fresh process and a fresh temporary working
directory, with ``PYTHONPATH`` set to the side's tree: "before" is git revision
``--before`` of this repository (default ``main``, exported with ``git archive``),
"after" this tree. Each side has its own numba cache directory
(``NUMBA_CACHE_DIR``, new and empty): its first run compiles every kernel (the
"first run" figure, as from a fresh install; ``--no-first-run`` skips it and
warms the cache untimed), the ``--rounds`` runs after it load them (warm cache).
The sides alternate, and which goes first alternates per round.

Printed per run and as the median of the warm rounds, per side:

* the demo's own figure: ``(wall time X s)``, from the plant's start to the
  summary (the design, the plant start and the flight), and its speed
  (simulated s per wall s; target >= 25x, i.e. 25 s of flight in <= 1.0 s);
* the whole command's wall time (process start to exit: the imports, the
  telemetry session, the run, the summary, the exit) and its CPU (user + system,
  all its threads and children);
* the telemetry messages the demo's bus sent and dropped (its closing log line);
* the machine's speed beside it: the reference workload of
  ``bench/machine_speed.py`` (ms, the slower of its times before and after the
  run) and the load average.

The printed summaries of the two sides are compared line by line, without the
step time (``step p99``) and the wall time: the bench says whether they are the
same. Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine_speed import machine_reference_ms  # noqa: E402
from bench.revisions import REPO, export_revision  # noqa: E402

FFB = Path(sys.executable).with_name("ffb")
_WALL = re.compile(r"^\(wall time ([0-9.]+) s\)$", re.M)
_STEP = re.compile(r"step p99 \d+ us")
_TELEMETRY = re.compile(r"telemetry \S+ closed: (\d+) sent, (\d+) dropped")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def one_run(tree: Path, cache: Path, argv: list[str]) -> dict:
    """``ffb demo`` ``argv`` with ``tree`` first on the path; its figures and summary text."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    command = [str(FFB)] if FFB.exists() else [sys.executable, "-m", "companion.cli"]
    before = machine_reference_ms()
    with tempfile.TemporaryDirectory(prefix="ffb-bench-demo-") as cwd:
        c0, t0 = _children_cpu(), time.perf_counter()
        done = subprocess.run(
            command + argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=900
        )
        wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    reference = max(before, machine_reference_ms())
    if done.returncode != 0:
        raise SystemExit(
            f"ffb {' '.join(argv)} exited {done.returncode}:\n{done.stdout}{done.stderr}"
        )
    m = _WALL.search(done.stdout)
    tel = _TELEMETRY.search(done.stderr)
    summary = [
        _STEP.sub("step p99 - us", line)
        for line in done.stdout.splitlines()
        if not _WALL.match(line)
    ]
    return {
        "demo_wall_s": float(m.group(1)) if m else float("nan"),
        "command_wall_s": wall,
        "command_cpu_s": cpu,
        "reference_ms": reference,
        "load": os.getloadavg()[0],
        "summary": summary,
        "telemetry": f"{tel.group(1)} sent, {tel.group(2)} dropped" if tel else "no telemetry log",
    }


def _line(side: str, what: str, r: dict, flight_s: float) -> str:
    return (
        f"  {side:6s} {what:9s}: demo's wall {r['demo_wall_s']:5.2f} s "
        f"({flight_s / r['demo_wall_s']:5.1f}x); command {r['command_wall_s']:5.2f} s wall "
        f"({flight_s / r['command_wall_s']:4.1f}x), {r['command_cpu_s']:5.2f} s CPU; machine "
        f"reference {r['reference_ms']:.1f} ms, load {r['load']:.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--before", default="main", help="git revision of the 'before' side")
    ap.add_argument("--rounds", type=int, default=3, help="warm runs per side (default 3)")
    ap.add_argument("--duration", type=float, default=25.0, help="flight, s (default 25)")
    ap.add_argument(
        "--no-first-run", action="store_true", help="warm each cache untimed: no first-run figure"
    )
    ap.add_argument("extra", nargs="*", help="further ffb demo options (after --)")
    args = ap.parse_args(argv)
    demo = [
        "demo",
        "--lockstep",
        *(["--duration", f"{args.duration:g}"] if args.duration != 25 else []),
    ]
    demo += args.extra
    print(f"ffb {' '.join(demo)}: before {args.before}, after {REPO}")
    with tempfile.TemporaryDirectory(prefix="ffb-bench-demo-trees-") as tmp:
        (Path(tmp) / "before").mkdir()
        trees = {"before": export_revision(args.before, Path(tmp) / "before"), "after": REPO}
        caches = {side: Path(tmp) / f"numba-{side}" for side in trees}
        for side in trees:
            caches[side].mkdir()
            first = one_run(trees[side], caches[side], demo)
            if not args.no_first_run:
                print(_line(side, "first run", first, args.duration) + " (numba compiles)")
        results: dict[str, list[dict]] = {side: [] for side in trees}
        order = ["before", "after"]
        for k in range(args.rounds):
            for side in order if k % 2 == 0 else order[::-1]:
                r = one_run(trees[side], caches[side], demo)
                results[side].append(r)
                print(
                    _line(side, f"warm {k + 1}", r, args.duration) + f"; telemetry {r['telemetry']}"
                )
    for side, runs in results.items():
        med = {
            key: statistics.median(r[key] for r in runs)
            for key in ("demo_wall_s", "command_wall_s", "command_cpu_s", "reference_ms", "load")
        }
        print(_line(side, "median", med, args.duration) + f" ({len(runs)} warm runs)")
    same = all(
        r["summary"] == results["before"][0]["summary"] for rs in results.values() for r in rs
    )
    print(
        "printed summaries (but for step p99 and the wall time): "
        + ("the same on both sides and in every run" if same else "DIFFER between runs or sides")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
