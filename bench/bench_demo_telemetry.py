"""What telemetry costs a lockstep demo's flight, before and after side by side.

    python bench/bench_demo_telemetry.py [--before REF] [--rounds 3] [--flights 4] [--seconds 25]

Each side (git revision ``--before`` of this repository, default ``main``, and this
tree) flies in a worker process of its own (its tree first on the path, its own numba
cache, warmed by an untimed first flight): ``ffb demo --lockstep``'s flight (the
tri-rotor helix, the plant in process behind the in-memory MAVLink pipe), alternately
with telemetry off and with a live :class:`TelemetryBus` (a loopback Zenoh peer on a
free port, nobody subscribed: as a demo typed without a monitor), ``--flights`` of
each. Per flight the process CPU (every thread: the loop, the bus's publisher thread,
Zenoh's threads) and the wall time; the figure is the CPU telemetry adds to a flight
(on minus off, the medians of the side), with the minimum of each beside it (the
least disturbed flight on a shared machine). The sides alternate per round, with the
machine's reference workload (``bench/machine_speed.py``, ms) and the load average.
Prints numbers; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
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

from bench.machine_speed import machine_reference_ms  # noqa: E402
from bench.revisions import REPO, run_worker  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def worker(args: argparse.Namespace) -> dict:
    """``--flights`` flights each way in this process (the code on ``sys.path``)."""
    from companion.commands import demo
    from companion.telemetry.bus import TelemetryBus
    from companion.telemetry.config import TelemetryConfig

    opts = demo.parse_demo_arguments(["demo", "--lockstep", "--duration", f"{args.seconds:g}"])
    cfg = demo.loop_config(opts)
    extra, start = demo.plant_model_options(opts)
    traj = demo.trajectory_from_args(opts)

    def fly(bus) -> tuple[float, float]:
        w, c = time.perf_counter(), time.process_time()
        demo.run_scenario(
            cfg,
            uncertainty="none",
            disturbance="none",
            seed=opts.seed,
            label="nominal",
            telemetry=bus,
            trajectory=traj,
            plant_extra=tuple(extra),
            initial_position=start,
            in_process=True,
        )
        return time.process_time() - c, time.perf_counter() - w

    bus = TelemetryBus("trirotor-1", TelemetryConfig.loopback(_free_port(), listen=True))
    try:
        fly(None)  # loads the kernels: not counted
        off, on = [], []
        for _ in range(args.flights):
            off.append(fly(None))
            on.append(fly(bus))
    finally:
        bus.close()
    st = bus.stats()
    import companion

    return {
        "code": str(Path(companion.__file__).resolve().parents[1]),
        "off": off,
        "on": on,
        "sent_per_flight": st.sent / args.flights,
        "dropped": st.dropped,
        "load": os.getloadavg()[0],
    }


def _line(side: str, r: dict) -> str:
    off_cpu = [c for c, _ in r["off"]]
    on_cpu = [c for c, _ in r["on"]]
    med_off, med_on = statistics.median(off_cpu), statistics.median(on_cpu)
    return (
        f"  {side:6s}: flight CPU off {med_off:.3f} s (min {min(off_cpu):.3f}), on "
        f"{med_on:.3f} s (min {min(on_cpu):.3f}): telemetry adds {med_on - med_off:.3f} s "
        f"(min to min {min(on_cpu) - min(off_cpu):.3f}); wall off "
        f"{statistics.median(w for _, w in r['off']):.2f} s, on "
        f"{statistics.median(w for _, w in r['on']):.2f} s; {r['sent_per_flight']:.0f} messages sent per flight, "
        f"{r['dropped']} dropped; machine reference {r['reference_ms']:.1f} ms, load {r['load']:.2f}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--before", default="main", help="git revision of the 'before' side")
    ap.add_argument("--rounds", type=int, default=3, help="worker processes per side (default 3)")
    ap.add_argument("--flights", type=int, default=4, help="flights each way per worker")
    ap.add_argument("--seconds", type=float, default=25.0, help="flight, s (default 25)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    print(
        f"lockstep demo flight ({args.seconds:g} s, plant in process), telemetry off / on: "
        f"before {args.before}, after {REPO}"
    )
    with tempfile.TemporaryDirectory(prefix="ffb-bench-demo-telemetry-") as tmp:
        # here, not at the top: a worker imports bench/ of its own side's tree, which may
        # predate side_trees
        from bench.revisions import side_trees

        trees, envs = side_trees(args.before, Path(tmp))
        results: dict[str, list[dict]] = {side: [] for side in trees}
        order = ["before", "after"]
        for k in range(args.rounds):
            for side in order if k % 2 == 0 else order[::-1]:
                env = dict(envs[side])
                env.setdefault("OPENBLAS_NUM_THREADS", "1")
                before_ms = machine_reference_ms()
                argv_w = ["--flights", str(args.flights), "--seconds", f"{args.seconds:g}"]
                r = run_worker(__file__, trees[side], argv_w, env, timeout=1800)
                r["reference_ms"] = max(before_ms, machine_reference_ms())
                results[side].append(r)
                print(_line(side, r), flush=True)
    for side, runs in results.items():
        merged = {
            "off": [f for r in runs for f in r["off"]],
            "on": [f for r in runs for f in r["on"]],
            "sent_per_flight": statistics.median(r["sent_per_flight"] for r in runs),
            "dropped": sum(r["dropped"] for r in runs),
            "reference_ms": statistics.median(r["reference_ms"] for r in runs),
            "load": statistics.median(r["load"] for r in runs),
        }
        print(_line(side, merged).replace(f"  {side:6s}:", f"  {side:6s} all:", 1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
