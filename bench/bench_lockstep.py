"""Benchmark of one lockstep closed loop, link included: real-time factor per core, CPU per frame.

The tri-rotor helix (or the trainer's square waves) at 250 Hz control and 1 kHz
physics, with ``ffb-sitl --lockstep --frame-datagram``'s options, as
``ffb demo --lockstep --no-telemetry`` and every campaign run fly (the state
timeout is 5 s, as in a campaign, so that a pause of a loaded machine is not a
failsafe). The plant is hosted either way (``--plant-host``):

* ``memory`` (a campaign's default): in this process, behind the in-memory
  MAVLink pipe; one thread runs both sides, so the loop's CPU is the frame's.
  The plant's part is the time spent in its answers.
* ``process``: ``ffb-sitl`` as a child process over UDP on 127.0.0.1; the
  plant's CPU per frame is its own log line, the companion's is its loop's.

Prints per run and as the median of ``--repeat`` runs (the first run of a
process pays the kernels' loading and is reported, not counted, with
``memory``):

* the plant's and the companion's CPU per frame (4 RK4 physics steps, receive,
  send; the control step, receive, send);
* per core: simulated s per CPU s of both loops together (the figure a campaign
  scales with: one run per core, the start-up paid once per worker), and the
  same with the companion's whole session (design and link opening included);
* wall speed: simulated s per wall s (start-up included).

Target: >= 20x real time per core (tri-rotor, paper uncertainty). Asserts nothing.
CPU times are ``time.process_time``; the load average is printed, since a
loaded machine inflates them.

The machine's own speed is measured too: a fixed pure-Python reference workload
(struct packing, float arithmetic, numpy item stores, as the loop's glue) is
timed before and after every run (its CPU ms, the slower of the two). A shared
or virtual machine can change speed within seconds (another tenant on the same
physical core); a slow reference marks a run made in such a period, and the
summary gives the runs near the fastest reference of the process and the
others apart.

With ``--before REF`` the runs are made side by side: git revision ``REF`` of
this repository (exported with ``git archive``) and this tree, each in worker
processes of its own (the product from its tree, this file's benchmark code
and machine reference on both), each side with its own numba cache warmed
first. In every round each vehicle is flown by both sides in turn (the order
alternating from round to round), ``--repeat`` runs per worker after an
uncounted first run, each run between two machine references. The summary per
vehicle and side compares the runs of the same reference class only: those near
the fastest reference of the whole benchmark (either side), and apart the others.

    python bench/bench_lockstep.py [--seconds 25] [--vehicle trirotor|quadrotor|both]
                                   [--plant-host memory|process|both]
                                   [--uncertainty paper] [--repeat 3]
                                   [--before REF [--rounds 6]]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if "--worker" in sys.argv:  # a side's worker: the product from its PYTHONPATH, bench/ from here
    sys.path.append(_ROOT)
else:
    sys.path.insert(0, _ROOT)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the ffb CLI: before numpy loads BLAS

from bench.machine_speed import REFERENCES, machine_reference_ms  # noqa: E402
from bench.revisions import REPO, run_worker  # noqa: E402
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
    vehicle: str,
    seconds: float,
    uncertainty: str,
    disturbance: str,
    extra: list[str],
    in_process: bool,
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
        with PlantProcess(opts, log_path=log_path, in_process=in_process) as plant:
            cpu0 = time.process_time()
            res = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run()
            session_cpu = time.process_time() - cpu0
            hosted = plant.hosted
        text = "" if in_process else Path(log_path).read_text()
    finally:
        os.unlink(log_path)
    steps = res.summary["loop"]["steps"]
    loop_cpu = _LOOP_CPU[-1]
    if hosted is not None:  # one thread runs both: the plant's part is its answers' time
        frames, plant_s = hosted.frames, hosted.busy_s
        plant_us = plant_s / max(frames, 1) * 1e6
        loop_cpu -= plant_s
        session_cpu -= plant_s
    else:
        m = re.search(r"(\d+) frames.*?; (\d+) us CPU per frame", text)
        frames, plant_us = (int(m.group(1)), float(m.group(2))) if m else (0, float("nan"))
    return {
        "steps": steps,
        "sim_s": steps / cfg.rate_hz,
        "companion_cpu_us": session_cpu / max(steps, 1) * 1e6,
        "companion_loop_us": loop_cpu / max(steps, 1) * 1e6,
        "plant_cpu_us": plant_us,
        "frames": frames,
    }


def timed_run(args: argparse.Namespace, vehicle: str, in_process: bool) -> dict[str, float]:
    extra = [] if args.one_datagram_per_message else ["--frame-datagram"]
    t0 = time.monotonic()
    r = one_run(vehicle, args.seconds, args.uncertainty, args.disturbance, extra, in_process)
    r["wall_s"] = time.monotonic() - t0
    return r


#: a run counts as made at the machine's best speed seen when its reference is within
#: this factor of the fastest reference of the process
BEST_SPEED_FACTOR = 1.25


def _speed_summary(results: list[dict[str, float]]) -> str:
    """The median frame cost of the runs made near the fastest reference of the process
    and of the others (all runs may have been made in a slow period: then the fastest
    reference itself is slow, which its value shows)."""
    fastest = min(REFERENCES)
    limit = BEST_SPEED_FACTOR * fastest
    groups = (
        (
            f"runs near the fastest reference ({fastest:.1f} ms)",
            [r for r in results if r["reference_ms"] <= limit],
        ),
        ("runs with a slower reference", [r for r in results if r["reference_ms"] > limit]),
    )
    parts = []
    for label, group in groups:
        if group:
            frame = statistics.median(r["frame_cpu_us"] for r in group)
            ref = statistics.median(r["reference_ms"] for r in group)
            parts.append(
                f"{label}: {len(group)}, reference median {ref:.1f} ms, {frame:.0f} us per "
                f"frame = {1e6 / (250.0 * frame):.1f}x"
            )
    return "; ".join(parts)


def measured_runs(args: argparse.Namespace, vehicle: str, in_process: bool) -> list[dict]:
    """``--repeat`` runs, each between two machine references (the slower one is its
    ``reference_ms``), with the per-frame and per-core figures and the load average."""
    results = []
    before = machine_reference_ms()
    for _ in range(args.repeat):
        r = timed_run(args, vehicle, in_process)
        after = machine_reference_ms()  # also the next run's "before"
        r["reference_ms"] = max(before, after)
        before = after
        r["load"] = os.getloadavg()[0]
        r["frame_cpu_us"] = r["plant_cpu_us"] + r["companion_loop_us"]
        r["per_core"] = 1e6 / (250.0 * r["frame_cpu_us"])
        r["per_core_session"] = 1e6 / (250.0 * (r["plant_cpu_us"] + r["companion_cpu_us"]))
        r["wall_x"] = r["sim_s"] / r["wall_s"]
        results.append(r)
    return results


def _run_line(r: dict, prefix: str = "  run") -> str:
    return (
        f"{prefix}: {r['sim_s']:.1f} s simulated in {r['wall_s']:.2f} s wall "
        f"({r['wall_x']:.1f}x, start-up and design included); plant {r['plant_cpu_us']:.0f} us "
        f"+ companion loop {r['companion_loop_us']:.0f} us CPU per frame "
        f"= {r['per_core']:.1f}x real time per core (companion session "
        f"{r['companion_cpu_us']:.0f} us: {r['per_core_session']:.1f}x); machine "
        f"reference {r['reference_ms']:.1f} ms, load {r['load']:.2f}"
    )


def bench_vehicle(args: argparse.Namespace, vehicle: str, host: str) -> None:
    """``--repeat`` runs of one vehicle: each run's figures, then the medians."""
    in_process = host == "memory"
    print(
        f"lockstep {vehicle}, plant host {host}, {args.seconds:g} s, 250 Hz control / 1 kHz "
        f"physics, uncertainty {args.uncertainty}, disturbance {args.disturbance}"
    )
    if in_process and not _WARMED.get(vehicle):
        r = timed_run(args, vehicle, in_process)
        _WARMED[vehicle] = True
        print(
            f"  first run in this process: {r['wall_s']:.2f} s wall (loading the compiled "
            "kernels included; not counted)"
        )
    results = measured_runs(args, vehicle, in_process)
    for r in results:
        print(_run_line(r))

    def med(key: str) -> float:
        return statistics.median(r[key] for r in results)

    print(
        f"median of {len(results)}: plant {med('plant_cpu_us'):.0f} us + companion loop "
        f"{med('companion_loop_us'):.0f} us = {med('frame_cpu_us'):.0f} us CPU per frame, "
        f"{med('per_core'):.1f}x real time per core (target >= 20x); with the companion's "
        f"whole session ({med('companion_cpu_us'):.0f} us per frame) {med('per_core_session'):.1f}x; "
        f"{med('wall_x'):.1f}x wall; load average {os.getloadavg()[0]:.2f}"
    )
    print(f"  by the machine's speed: {_speed_summary(results)}")


_WARMED: dict[str, bool] = {}


def worker(args: argparse.Namespace) -> dict:
    """A side's worker: an uncounted first run, then the measured runs of one vehicle."""
    in_process = args.plant_host == "memory"
    first = timed_run(args, args.vehicle, in_process)
    return {
        "code": str(Path(sys.modules["companion"].__file__).resolve().parents[1]),
        "first_wall_s": first["wall_s"],
        "runs": measured_runs(args, args.vehicle, in_process),
    }


def _side_summary(runs: list[dict], fastest: float) -> dict[str, dict[str, float]]:
    """Per reference class (``near``: within :data:`BEST_SPEED_FACTOR` of ``fastest``,
    ``slower``): the count and the medians of the runs' figures."""
    out = {}
    limit = BEST_SPEED_FACTOR * fastest
    for cls, sel in (
        ("near", [r for r in runs if r["reference_ms"] <= limit]),
        ("slower", [r for r in runs if r["reference_ms"] > limit]),
    ):
        if sel:
            out[cls] = {
                "n": len(sel),
                **{
                    k: statistics.median(r[k] for r in sel)
                    for k in (
                        "reference_ms", "load", "plant_cpu_us", "companion_loop_us",
                        "frame_cpu_us", "per_core",
                    )
                },
            }  # fmt: skip
    return out


def side_by_side(args: argparse.Namespace, vehicles: tuple[str, ...]) -> None:
    """``--before``: both sides' workers in turn, then the summary by reference class."""
    host = "memory" if args.plant_host == "both" else args.plant_host
    common = ["--seconds", repr(args.seconds), "--uncertainty", args.uncertainty]
    common += ["--disturbance", args.disturbance, "--plant-host", host]
    common += ["--repeat", str(args.repeat)]
    if args.one_datagram_per_message:
        common.append("--one-datagram-per-message")
    print(
        f"lockstep side by side: before {args.before}, after {REPO}; plant host {host}, "
        f"{args.seconds:g} s, uncertainty {args.uncertainty}, disturbance {args.disturbance}, "
        f"{args.rounds} rounds x {args.repeat} runs per side and vehicle",
        flush=True,
    )
    runs: dict[tuple[str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="ffb-bench-lockstep-trees-") as tmp:
        # here, not at the top: a worker imports bench/ of its own side's tree, which may
        # predate side_trees
        from bench.revisions import side_trees

        trees, envs = side_trees(args.before, Path(tmp))
        for side, tree in trees.items():
            for vehicle in vehicles:  # numba compiles here, once per side, untimed
                warm = ["--vehicle", vehicle, *common[:-2], "--repeat", "1", "--seconds", "2"]
                run_worker(__file__, tree, warm, envs[side], timeout=1800)
        order = ["before", "after"]
        for k in range(args.rounds):
            for vehicle in vehicles:
                for side in order if k % 2 == 0 else order[::-1]:
                    argv = ["--vehicle", vehicle, *common]
                    res = run_worker(__file__, trees[side], argv, envs[side], timeout=1800)
                    runs.setdefault((vehicle, side), []).extend(res["runs"])
                    for r in res["runs"]:
                        print(_run_line(r, f"  round {k + 1} {vehicle} {side:6s}"), flush=True)
    fastest = min(r["reference_ms"] for rs in runs.values() for r in rs)
    print(
        f"\nby reference class (near: reference <= {BEST_SPEED_FACTOR:g} x the fastest, "
        f"{fastest:.2f} ms, of all runs); medians; CPU per frame = plant + companion loop"
    )
    print(
        f"  {'vehicle':<10}{'class':<8}{'side':<8}{'runs':>5}{'ref ms':>8}{'load':>6}"
        f"{'plant us':>10}{'loop us':>9}{'frame us':>10}{'x/core':>8}{'after/before':>14}"
    )
    for vehicle in vehicles:
        sums = {side: _side_summary(runs[(vehicle, side)], fastest) for side in order}
        for cls in ("near", "slower"):
            for side in order:
                f = sums[side].get(cls)
                if f is None:
                    continue
                b = sums["before"].get(cls)
                ratio = (
                    f"{f['frame_cpu_us'] / b['frame_cpu_us']:.3f}" if side == "after" and b else ""
                )
                print(
                    f"  {vehicle:<10}{cls:<8}{side:<8}{f['n']:>5d}{f['reference_ms']:>8.2f}"
                    f"{f['load']:>6.2f}{f['plant_cpu_us']:>10.1f}{f['companion_loop_us']:>9.1f}"
                    f"{f['frame_cpu_us']:>10.1f}{f['per_core']:>8.1f}{ratio:>14}"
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
        "--plant-host",
        choices=("memory", "process", "both"),
        default="both",
        help="the plant in this process behind the in-memory pipe, as a child over UDP, or both",
    )
    ap.add_argument(
        "--one-datagram-per-message",
        action="store_true",
        help="plant sends one UDP datagram per message (default: one per frame, as ffb demo)",
    )
    ap.add_argument("--before", default=None, help="git revision of a 'before' side")
    ap.add_argument("--rounds", type=int, default=6, help="with --before: rounds of both sides")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    vehicles = ("trirotor", "quadrotor") if args.vehicle == "both" else (args.vehicle,)
    if args.before is not None:
        side_by_side(args, vehicles)
        return 0
    hosts = ("memory", "process") if args.plant_host == "both" else (args.plant_host,)
    for vehicle in vehicles:
        for host in hosts:
            bench_vehicle(args, vehicle, host)
    return 0


if __name__ == "__main__":
    sys.exit(main())
