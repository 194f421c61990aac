"""Benchmark of the compiled control-law kernels: first-call time (compile or cache load), per-call cost.

Prints numbers; asserts nothing. Usage::

    python bench/bench_law_kernels.py [--cold] [--calls 20000]

* start-up, in a fresh process: ``import numba``, then the first Ff/Fb core and
  the first tri-rotor law (their kernels run once when built: numba compiles
  them, or loads them from ``__pycache__``), then both again. ``--cold`` deletes the kernel
  modules' cached code first (``*.nbi``, ``*.nbc``), as after an install;
* per call (CPU time, this process, cache warm): the tri-rotor law kernel
  (``actuate``: feedback linearisation, clamping, actuator estimate), the
  controller's output and advance, the nominal model's step, and ``law.step``;
  and the law's ``beta`` and ``drift`` from the same source run as plain Python
  (``output_derivative_terms``, what the design path runs without numba).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

KERNEL_CACHES = [ROOT / "companion" / "vehicles", ROOT / "companion" / "runtime"]

_STARTUP = """
import time
t0 = time.perf_counter()
import numba  # noqa: F401
t1 = time.perf_counter()
import numpy as np
from companion.design.discretise import DiscreteStateSpace
from companion.runtime.controller import FfFbCore
from companion.vehicles.laws import TriRotorLaw
from companion.vehicles.profile import load_profile
profile = load_profile("trirotor")
def small(m, q):  # a 2-state stable system: the core's own set-up costs nothing
    return DiscreteStateSpace(0.5 * np.eye(2), np.ones((2, q)), np.ones((m, 2)), np.zeros((m, q)), 0.004)
ctrl, nominal = small(6, 12), small(6, 6)
t2 = time.perf_counter()
core = FfFbCore(ctrl, nominal, 1.0)
t3 = time.perf_counter()
TriRotorLaw(core, 0.004, profile)
t4 = time.perf_counter()
FfFbCore(ctrl, nominal, 1.0)
TriRotorLaw(core, 0.004, profile)
t5 = time.perf_counter()
print(f"{t1 - t0:.3f} {t3 - t2:.3f} {t4 - t3:.3f} {t5 - t4:.4f}")
"""


def startup(cold: bool) -> None:
    """One fresh process: numba import, first core and law (their kernels' first calls), again."""
    if cold:
        for d in KERNEL_CACHES:
            for f in (d / "__pycache__").glob("*kernel*.nb[ic]"):
                f.unlink()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", _STARTUP],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        env=env,
    ).stdout.split()
    imp, core, law, again = (float(v) for v in out)
    print(
        f"{'cold' if cold else 'warm'} cache: import numba {imp:.2f} s; first Ff/Fb core "
        f"{core:.2f} s; first tri-rotor law {law:.2f} s; both again {1e3 * again:.1f} ms"
    )


def per_call(calls: int) -> None:
    """CPU time per call of each kernel and of ``law.step`` (warm cache, this process)."""
    from companion.runtime.controller import build_law
    from companion.runtime.link import StateFrame

    law, _ = build_law("trirotor", "ffb", 0.004)
    core, hover = law.core, law.params.hover_actuators()
    f = StateFrame(
        0, np.full(3, 0.01), np.full(3, 0.02), np.array([0, 0, 1.0]), np.full(3, 0.01), hover, 0.0
    )
    law.reset(f)
    r = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 1.0])
    x = law.full_state(f, 0.0)
    y = x[6:12].copy()
    nu = core.compute(r, y)
    out, sat, fl = np.empty((3, 6)), np.empty(6, dtype=bool), law.fl
    cases = {
        "law kernel (actuate)": lambda: law._kernel.actuate(
            x,
            nu,
            law._constants,
            fl.motor_floor,
            fl.max_tilt,
            fl.max_cond,
            law.lower,
            law.upper,
            law._act_e,
            law._act_gain,
            law._work,
            out,
            sat,
        ),  # fmt: skip
        "controller output": lambda: core.compute(r, y),
        "controller advance": lambda: core.commit(nu, nu),
        "nominal model step": core.nominal,
        "law.step": lambda: law.step(r, f),
    }
    n = core.controller.A.shape[0]
    print(f"per call, CPU us ({calls} calls; controller {n} states, nominal model "
          f"{core.nominal_model.A.shape[0]}):")  # fmt: skip
    for name, fn in cases.items():
        fn()
        t = time.process_time()
        for _ in range(calls):
            fn()
        print(f"  {name:<22}{(time.process_time() - t) / calls * 1e6:8.2f}")
    # the same law's source run as plain Python (the design path: hover beta, no numba)
    from companion.vehicles import trirotor as tr

    plain = max(1, calls // 50)
    t = time.process_time()
    for _ in range(plain):
        tr.output_derivative_terms(x, law.params, fl.motor_floor)
    per = (time.process_time() - t) / plain * 1e6
    print(f"  {'plain Python beta, drift':<22}{per:8.2f}   ({plain} calls, not compiled)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--cold", action="store_true", help="delete the kernels' cached code first")
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args(argv)
    if args.cold:
        startup(cold=True)
    startup(cold=False)
    per_call(args.calls)
    return 0


if __name__ == "__main__":
    sys.exit(main())
