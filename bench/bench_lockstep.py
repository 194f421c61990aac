"""Benchmark of one lockstep closed loop, link included: real-time factor per core, CPU per frame.

The tri-rotor helix (or the trainer's square waves) at 250 Hz control and 1 kHz
physics, ``ffb-sitl --lockstep --frame-datagram`` as a child process and the
companion's session here, over MAVLink on 127.0.0.1, as ``ffb demo --lockstep
--no-telemetry`` and every campaign run fly (the state timeout is 5 s, as in a
campaign, so that a pause of a loaded machine is not a failsafe). Prints per run
and as the median of ``--repeat`` runs:

* the plant's CPU per frame (its own log line: 4 RK4 physics steps, receive, send);
* the companion's CPU per control step: of its loop alone (``Loop.run``), and of
  its whole session (imports of the design library, the controller design and
  the link's opening included), divided by the steps;
* per core: simulated s per CPU s of the plant's loop + the companion's loop
  together (the figure a campaign scales with: one run per core, the start-up
  paid once per worker), and the same with the companion's whole session;
* wall speed: simulated s per wall s (start-up included; both processes take turns).

Target: >= 20x real time per core (tri-rotor, paper uncertainty). Asserts nothing.
CPU times are taken with ``time.process_time`` (companion) and the plant's own
``time.process_time`` per frame; the load average is printed, since a loaded
machine inflates both.

    python bench/bench_lockstep.py [--seconds 25] [--vehicle trirotor|quadrotor|both]
                                   [--uncertainty paper] [--repeat 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the ffb CLI: before numpy loads BLAS

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig  # noqa: E402
from companion.runtime.loop import Loop  # noqa: E402
from companion.runtime.plant_process import PlantOptions, PlantProcess  # noqa: E402
from companion.runtime.run import CompanionRun  # noqa: E402
from companion.trajectories import (  # noqa: E402
    DEFAULT_START,
    default_trajectory_name,
    make_trajectory,
)

_LOOP_CPU: list[float] = []
_loop_run = Loop.run


def _timed_loop_run(self: Loop):
    """``Loop.run`` with its CPU time appended to ``_LOOP_CPU``."""
    c0 = time.process_time()
    try:
        return _loop_run(self)
    finally:
        _LOOP_CPU.append(time.process_time() - c0)


Loop.run = _timed_loop_run  # type: ignore[method-assign]


def one_run(
    vehicle: str, seconds: float, uncertainty: str, disturbance: str, extra: list[str]
) -> dict[str, float]:
    """One lockstep run; returns wall and CPU figures."""
    cfg = LoopConfig(
        vehicle=vehicle,
        duration_s=seconds,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=5.0),
    )
    traj = make_trajectory(default_trajectory_name(vehicle), vehicle)
    with tempfile.NamedTemporaryFile(suffix=".log", delete=False) as fh:
        log_path = fh.name
    opts = PlantOptions(
        vehicle=vehicle,
        lockstep=True,
        uncertainty=uncertainty,
        disturbance=disturbance,
        initial_position=DEFAULT_START,
        extra=["--log-level", "INFO", *extra],
    )
    try:
        with PlantProcess(opts, log_path=log_path) as plant:
            cpu0 = time.process_time()
            res = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run()
            companion_cpu = time.process_time() - cpu0
        text = Path(log_path).read_text()
    finally:
        os.unlink(log_path)
    m = re.search(r"(\d+) frames.*?; (\d+) us CPU per frame", text)
    frames, plant_us = (int(m.group(1)), float(m.group(2))) if m else (0, float("nan"))
    steps = res.summary["loop"]["steps"]
    return {
        "steps": steps,
        "sim_s": steps / cfg.rate_hz,
        "companion_cpu_us": companion_cpu / max(steps, 1) * 1e6,
        "companion_loop_us": _LOOP_CPU[-1] / max(steps, 1) * 1e6,
        "plant_cpu_us": plant_us,
        "frames": frames,
    }


def timed_run(
    vehicle: str, seconds: float, uncertainty: str, disturbance: str, extra: list[str]
) -> dict[str, float]:
    t0 = time.monotonic()
    r = one_run(vehicle, seconds, uncertainty, disturbance, extra)
    r["wall_s"] = time.monotonic() - t0
    return r


def bench_vehicle(args: argparse.Namespace, vehicle: str) -> None:
    """``--repeat`` runs of one vehicle: each run's figures, then the medians."""
    print(
        f"lockstep {vehicle}, {args.seconds:g} s, 250 Hz control / 1 kHz physics, "
        f"uncertainty {args.uncertainty}, disturbance {args.disturbance}"
    )
    extra = [] if args.one_datagram_per_message else ["--frame-datagram"]
    results = []
    for _ in range(args.repeat):
        r = timed_run(vehicle, args.seconds, args.uncertainty, args.disturbance, extra)
        r["frame_cpu_us"] = r["plant_cpu_us"] + r["companion_loop_us"]
        r["per_core"] = 1e6 / (250.0 * r["frame_cpu_us"])
        r["per_core_session"] = 1e6 / (250.0 * (r["plant_cpu_us"] + r["companion_cpu_us"]))
        r["wall_x"] = r["sim_s"] / r["wall_s"]
        results.append(r)
        print(
            f"  run: {r['sim_s']:.1f} s simulated in {r['wall_s']:.2f} s wall "
            f"({r['wall_x']:.1f}x, start-up and design included); plant {r['plant_cpu_us']:.0f} us "
            f"+ companion loop {r['companion_loop_us']:.0f} us CPU per frame "
            f"= {r['per_core']:.1f}x real time per core (companion session "
            f"{r['companion_cpu_us']:.0f} us: {r['per_core_session']:.1f}x)"
        )

    def med(key: str) -> float:
        return statistics.median(r[key] for r in results)

    print(
        f"median of {len(results)}: plant {med('plant_cpu_us'):.0f} us + companion loop "
        f"{med('companion_loop_us'):.0f} us = {med('frame_cpu_us'):.0f} us CPU per frame, "
        f"{med('per_core'):.1f}x real time per core (target >= 20x); with the companion's "
        f"whole session ({med('companion_cpu_us'):.0f} us per frame) {med('per_core_session'):.1f}x; "
        f"{med('wall_x'):.1f}x wall; load average {os.getloadavg()[0]:.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=25.0, help="simulated seconds per run")
    ap.add_argument("--vehicle", choices=("trirotor", "quadrotor", "both"), default="trirotor")
    ap.add_argument("--uncertainty", default="paper", help="ffb-sitl --uncertainty (default paper)")
    ap.add_argument("--disturbance", default="none", choices=("paper", "none"))
    ap.add_argument(
        "--repeat", type=int, default=3, help="runs per vehicle; the median is reported"
    )
    ap.add_argument(
        "--one-datagram-per-message",
        action="store_true",
        help="plant sends one UDP datagram per message (default: one per frame, as ffb demo)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    vehicles = ("trirotor", "quadrotor") if args.vehicle == "both" else (args.vehicle,)
    for vehicle in vehicles:
        bench_vehicle(args, vehicle)
    return 0


if __name__ == "__main__":
    sys.exit(main())
