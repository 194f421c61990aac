"""Benchmark: does Python's garbage collector stall the real-time plant loop (``ffb-sitl``)?

A generation-2 collection stops every thread of its process for as long as it traverses
the process's tracked objects (measured: about 0.5 us per object on this machine, more
under load). In a real-time loop paced at 250 Hz that is a gap between two state frames;
past the companion's 100 ms state timeout it is a failsafe.

Each run is a worker process (as ``ffb-sitl`` is its own process) that first creates
``--live-millions`` million small live objects (a stand-in for a process that holds much:
a plant embedded in a larger program), then runs :class:`sitl_plant.server.PlantServer`
in real time (the tri-rotor, 250 Hz frames, 1 kHz physics, ``udpin`` on 127.0.0.1) for
``--seconds`` of plant time, answered by a stand-in companion in this process
(:class:`sitl_plant.loopback.FrameClient`, zero setpoints: the timing is what counts, not
the flight). Printed per run:

* the longest wall-time gap between two consecutive state frames, in the plant's own
  loop (``on_frame``) and as the companion received them, and the 99.9th percentile;
* the generation-2 collections during the loop: how many, the longest (ms);
* the load average (the machine is shared: every figure beside it).

With ``--before REF`` the same runs are made against git revision ``REF`` of this
repository (exported) and this tree, alternating, each side with its own numba cache.
Asserts nothing.

    python bench/bench_plant_gc.py [--seconds 60] [--live-millions 2] [--repeat 1]
                                   [--before REF]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _gaps_ms(times: list[float]) -> tuple[float, float]:
    """The longest gap and the 99.9th percentile gap between consecutive ``times`` (ms)."""
    gaps = sorted(b - a for a, b in zip(times, times[1:], strict=False))
    if not gaps:
        return 0.0, 0.0
    return 1e3 * gaps[-1], 1e3 * gaps[min(len(gaps) - 1, int(0.999 * len(gaps)))]


def _longest_at(times: list[float]) -> int:
    """The index of the time that ends the longest gap of ``times`` (0: fewer than two)."""
    return max(range(1, len(times)), key=lambda i: times[i] - times[i - 1], default=0)


def worker(port: int, seconds: float, live_millions: float) -> dict:
    """One real-time plant run in this process; its figures (and the tree it imported)."""
    import gc

    import sitl_plant
    from sitl_plant.plant import PlantConfig
    from sitl_plant.server import PlantServer, ServerConfig

    live = [[i] for i in range(round(live_millions * 1e6))]
    frames: list[float] = []
    cpu: list[float] = []
    pauses: list[tuple[float, float]] = []
    started = [0.0]

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if info["generation"] != 2:
            return
        if phase == "start":
            started[0] = time.monotonic()
        else:
            pauses.append((started[0], time.monotonic()))

    def on_frame(_t: int, _y: object, _a: object) -> None:
        frames.append(time.monotonic())
        cpu.append(time.process_time())

    server = PlantServer(
        PlantConfig(vehicle="trirotor"),
        ServerConfig(connection=f"udpin:127.0.0.1:{port}", duration_s=seconds),
        on_frame=on_frame,
    )
    gc.callbacks.append(on_gc)
    server.run()
    gc.callbacks.remove(on_gc)
    t0 = frames[0] if frames else 0.0
    in_loop = [p for p in pauses if p[0] >= t0]
    longest, p999 = _gaps_ms(frames)
    k = _longest_at(frames)
    return {
        "code": str(Path(sitl_plant.__file__).resolve().parents[1]),
        "frames": len(frames),
        "plant_gap_ms": longest,
        "plant_gap_p999_ms": p999,
        "plant_gap_at_s": frames[k] - t0 if k else 0.0,
        "plant_gap_cpu_ms": 1e3 * (cpu[k] - cpu[k - 1]) if k else 0.0,
        "gen2": len(in_loop),
        "gen2_max_ms": max((1e3 * (b - a) for a, b in in_loop), default=0.0),
        "live_objects": len(live),
    }


def companion(port: int, seconds: float, arrivals: list[float], stop: threading.Event) -> None:
    """Answer every state frame of the plant on ``port`` with zero setpoints."""
    from sitl_plant.loopback import FrameClient

    client = FrameClient(f"udpout:127.0.0.1:{port}")
    end = time.monotonic() + seconds + 120.0
    try:
        while not stop.is_set() and time.monotonic() < end:
            if not arrivals:
                client.hello()
            frame = client.next_frame(0.5)
            if frame is None:
                continue
            arrivals.append(time.monotonic())
            client.answer(frame.time_usec, [0.0] * 6)
    finally:
        client.close()


def run(tree: Path, env: dict[str, str], seconds: float, live_millions: float) -> dict:
    from bench.revisions import run_worker

    port = _free_port()
    arrivals: list[float] = []
    stop = threading.Event()
    t = threading.Thread(target=companion, args=(port, seconds, arrivals, stop), daemon=True)
    t.start()
    try:
        argv = ["--port", str(port), "--seconds", str(seconds)]
        argv += ["--live-millions", str(live_millions)]
        result = run_worker(__file__, tree, argv, env, timeout=seconds * 3 + 300)
    finally:
        stop.set()
        t.join(5)
    result["companion_gap_ms"], result["companion_gap_p999_ms"] = _gaps_ms(arrivals[1:])
    result["load"] = os.getloadavg()[0]
    return result


def _line(side: str, r: dict) -> str:
    return (
        f"{side:>6}: {r['frames']} frames; longest gap plant {r['plant_gap_ms']:.1f} ms "
        f"(p99.9 {r['plant_gap_p999_ms']:.1f}; at {r['plant_gap_at_s']:.1f} s, process CPU "
        f"{r['plant_gap_cpu_ms']:.1f} ms in it), companion {r['companion_gap_ms']:.1f} ms "
        f"(p99.9 {r['companion_gap_p999_ms']:.1f}); gen-2 collections in the loop {r['gen2']}, "
        f"longest {r['gen2_max_ms']:.1f} ms; {r['live_objects']} live objects; "
        f"load {r['load']:.2f}"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--live-millions", type=float, default=2.0)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--before", default=None, help="git revision to compare with")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args.port, args.seconds, args.live_millions)))
        return
    from bench.revisions import REPO, side_trees

    print(
        f"real-time plant, tri-rotor, {args.seconds:g} s per run, "
        f"{args.live_millions:g} million live objects in the plant's process"
    )
    with tempfile.TemporaryDirectory(prefix="ffb_bench_gc_") as tmp:
        if args.before:
            trees, envs = side_trees(args.before, Path(tmp))
        else:
            trees = {"this": REPO}
            envs = {"this": dict(os.environ, PYTHONPATH=str(REPO))}
        for k in range(args.repeat):
            sides = list(trees) if k % 2 == 0 else list(reversed(trees))
            for side in sides:
                r = run(trees[side], envs[side], args.seconds, args.live_millions)
                print(_line(side, r), flush=True)


if __name__ == "__main__":
    main()
