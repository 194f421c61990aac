"""Benchmark of the SITL plant: simulated seconds per wall second.

1. Physics alone at 1 kHz (the full plant step, nominal and with the paper's
   uncertainty: compiled, the same model interpreted, and as one ``Plant.advance``
   per 250 Hz control period), both vehicles.
2. Lockstep over loopback UDP at 250 Hz: ``ffb-sitl --lockstep`` as a child
   process, a pymavlink client here answering every state frame.

Targets (2-core machine): physics trainer >= 50x, tri-rotor >= 20x real time;
lockstep >= 5x real time. Prints the numbers; asserts nothing.

    python bench/bench_sitl.py [--seconds S]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time

from sitl_plant.loopback import FrameClient
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import UncertaintySpec
from sitl_plant.vehicles import vehicle_spec


def bench_plant(
    vehicle: str, seconds: float, model_error: bool, per_call: int = 1, compiled: bool = True
) -> float:
    """Full plant step (uncertainty filter, saturation, RK4, ground check) holding trim,
    ``per_call`` steps per call (1: ``Plant.step``, else ``Plant.advance``, as the server's
    control period), the model compiled or interpreted.

    The paper's uncertainty acts on the trim-relative input, so holding trim
    keeps the vehicle flying (a disturbance would make the open-loop
    tri-rotor crash and freeze, which would flatter the number).
    """
    spec = vehicle_spec(vehicle)
    cfg = PlantConfig(
        vehicle=vehicle,
        physics_rate_hz=1000,
        uncertainty=UncertaintySpec.paper(vehicle) if model_error else None,
    )
    plant = Plant(cfg, compiled=compiled)
    u, n = list(spec.u_trim), round(seconds * 1000)
    t0 = time.perf_counter()
    if per_call == 1:
        for _ in range(n):
            plant.step(u)
    else:
        for _ in range(n // per_call):
            plant.advance(u, per_call)
    wall = time.perf_counter() - t0
    assert not plant.crashed
    return seconds / wall


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve_and_answer(
    vehicle: str, options: list[str]
) -> tuple[list[tuple[float, int]], float, str]:
    """Run ``ffb-sitl`` with ``options`` as a child; answer every frame with the trim.

    Returns (wall time, frame stamp) per frame, the client's CPU seconds, and the
    plant's final log line ("plant stopped ...").
    """
    port = _free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl_plant.cli",
            "--vehicle",
            vehicle,
            "--log-level",
            "INFO",
            "--mavlink",
            f"udpin:127.0.0.1:{port}",
        ]
        + options,
        stderr=subprocess.PIPE,
        text=True,
    )
    spec = vehicle_spec(vehicle)
    trim = [u / s for u, s in zip(spec.u_trim, spec.scale)]
    client = FrameClient(f"udpout:127.0.0.1:{port}")
    frames: list[tuple[float, int]] = []
    cpu0 = time.process_time()
    try:
        while proc.poll() is None:
            if not frames:
                client.hello()
            f = client.next_frame(timeout=0.5)
            if f is None:
                continue
            frames.append((time.perf_counter(), f.time_usec))
            client.answer(f.time_usec, trim)
        client_cpu = time.process_time() - cpu0
    finally:
        client.close()
        if proc.poll() is None:
            proc.terminate()
        err = proc.communicate(timeout=10)[1]
    summary = next(
        (line.split(": ", 1)[-1] for line in err.splitlines() if "plant stopped" in line), "?"
    )
    return frames, client_cpu, summary


def bench_lockstep(
    vehicle: str, seconds: float, rate: int = 250, frame_datagram: bool = False
) -> tuple[float, int, str]:
    """Lockstep with the paper's uncertainty: simulated s per wall s, frames, CPU note."""
    frames, client_cpu, summary = _serve_and_answer(
        vehicle,
        [
            "--lockstep",
            "--control-rate-hz",
            str(rate),
            "--duration",
            str(seconds),
            "--uncertainty",
            "paper",
        ]
        + (["--frame-datagram"] if frame_datagram else ["--no-frame-datagram"]),
    )
    wall = frames[-1][0] - frames[0][0]
    sim = (frames[-1][1] - frames[0][1]) / 1e6
    note = f"plant: {summary.rsplit(';', 1)[-1].strip()}, client: {client_cpu / len(frames) * 1e6:.0f} us CPU per frame"
    return sim / wall, len(frames), note


def bench_realtime(vehicle: str, seconds: float, rate: int = 250) -> str:
    """Real-time mode: frames per wall second, late frames at the client, the plant's own summary."""
    frames, _, summary = _serve_and_answer(
        vehicle, ["--control-rate-hz", str(rate), "--duration", str(seconds)]
    )
    stamps = [w for w, _ in frames]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    wall = stamps[-1] - stamps[0]
    late = sum(g > 2.0 / rate for g in gaps)
    return (
        f"{(len(stamps) - 1) / wall:.1f} frames per wall s (target {rate}), "
        f"{late} inter-frame gaps > 2 periods at the client; plant: {summary}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per measurement")
    args = ap.parse_args()
    s = args.seconds
    print(f"SITL plant benchmark, {s:g} simulated s per case (x = simulated s per wall s)")
    for vehicle, target in (("quadrotor", 50), ("trirotor", 20)):
        print(
            f"  physics 1 kHz {vehicle:9s}: "
            f"plant step {bench_plant(vehicle, s, False):6.1f}x, "
            f"with paper uncertainty {bench_plant(vehicle, s, True):6.1f}x  (target >= {target}x)"
        )
        print(
            f"    {vehicle:9s} with paper uncertainty: interpreted model "
            f"{bench_plant(vehicle, s / 10, True, compiled=False):6.1f}x, compiled advance of 4 steps "
            f"(one control period) {bench_plant(vehicle, s, True, per_call=4):7.1f}x"
        )
    for vehicle in ("quadrotor", "trirotor"):
        for batched in (False, True):
            speed, frames, note = bench_lockstep(vehicle, s, frame_datagram=batched)
            how = "1 datagram per frame  " if batched else "1 datagram per message"
            print(
                f"  lockstep UDP 250 Hz {vehicle:9s} ({how}, paper uncertainty): "
                f"{speed:6.1f}x over {frames} frames  (target >= 5x)\n      {note}"
            )
    for vehicle in ("quadrotor", "trirotor"):
        print(f"  real time 250 Hz {vehicle:9s}: {bench_realtime(vehicle, s)}")
    print(
        f"  load average during the run: {os.getloadavg()[0]:.2f} (2 cores shared with other work)"
    )


if __name__ == "__main__":
    main()
