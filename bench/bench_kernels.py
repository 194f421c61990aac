"""Benchmark of the compiled kernels' start-up: first call with an empty and a warm numba cache.

The plant's physics and the companion's control law are numba kernels
(``cache=True``): the first call in a fresh environment compiles them and
writes the machine code to numba's cache, every later process loads it. This
script measures both in fresh processes, each with its own ``NUMBA_CACHE_DIR``
(a temporary directory, so the package's own cache is neither used nor
touched):

* plant: building the tri-rotor and the trainer plant with the paper's
  uncertainty and disturbance, nominal too, and one control period each;
* companion: ``build_law`` for both vehicles in both modes (design,
  discretisation and the kernels' first run, which the law makes when built),
  then the loop's run statistics and recorded series (their kernels).

Printed per part: CPU seconds with an empty cache (compile), with a warm cache
(load), and the difference. Asserts nothing.

    python bench/bench_kernels.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_PROBE = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
part = sys.argv[2]
c0 = time.process_time()
if part == "plant":
    from sitl_plant.cli import build_parser, configs_from_args
    from sitl_plant.plant import Plant
    c1 = time.process_time()
    parser = build_parser()
    for vehicle in ("trirotor", "quadrotor"):
        for model in ("none", "paper"):
            argv = ["--vehicle", vehicle, "--uncertainty", model, "--disturbance", model]
            plant = Plant(configs_from_args(parser.parse_args(argv))[0])
            for _ in range(4):
                plant.step(plant.spec.u_trim)
else:
    import numpy as np
    from companion.runlog import RunLogBuilder
    from companion.runtime.controller import build_law
    from companion.runtime.summary import RunStatistics
    c1 = time.process_time()
    for vehicle in ("trirotor", "quadrotor"):
        for mode in ("ffb", "fb"):
            law, _ = build_law(vehicle, mode, 1 / 250)
    RunStatistics(["x"] * 6, np.ones((6, 2)), lambda horizon: [])  # the loop's bookkeeping
    RunLogBuilder(6, 6)
c2 = time.process_time()
print(json.dumps({"import_s": c1 - c0, "first_use_s": c2 - c1}))
"""


def probe(part: str, cache_dir: str) -> dict[str, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, str(ROOT), part],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=3, help="fresh caches per part (median)")
    args = ap.parse_args(argv)
    print(f"{'part':<10}{'import s':>10}{'empty cache s':>15}{'warm cache s':>14}{'compile s':>11}")
    for part in ("plant", "companion"):
        cold, warm, imp = [], [], []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory(prefix="ffb-numba-") as cache:
                c = probe(part, cache)
                w = probe(part, cache)
            cold.append(c["first_use_s"])
            warm.append(w["first_use_s"])
            imp.append(w["import_s"])
        mc, mw = statistics.median(cold), statistics.median(warm)
        print(f"{part:<10}{statistics.median(imp):>10.2f}{mc:>15.2f}{mw:>14.2f}{mc - mw:>11.2f}")
    print(f"(CPU seconds, median of {args.repeat}; load average {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
