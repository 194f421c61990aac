"""Benchmark of the plant as ArduPilot's JSON physics: CPU per step, steps per second.

Two parts, each printing numbers (asserts nothing):

* ``handle``: the plant's CPU per physics step of :class:`JsonPhysics.handle` in this
  process, no socket (decode, PWM map, one plant step, sensor model, JSON reply), for
  the trainer and the tri-rotor (PWM of the hover trim, hovering 1 m up), nominal and
  with the paper's uncertainty.
* ``arducopter``: real ArduCopter SITL (``FFB_FIRMWARE_DIR/arducopter-sitl``) on the
  plant at each ``--speedup``: the :class:`JsonPhysicsServer` runs in a thread of this
  process (its CPU is that thread's clock), ArduCopter ``-I 1`` in a fresh temporary
  directory; after ``--warm-up`` s, over ``--seconds`` s of wall time: steps per wall
  second, ArduCopter's real-time factor (physics time per wall time), the plant's and
  ArduCopter's CPU per step. The vehicle is the trainer at rest (a disarmed ArduCopter drives no
  motion; the tri-rotor would fall and freeze, which is cheaper and says nothing).

    python bench/bench_ardupilot_json.py [--part handle|arducopter|both]
        [--speedups 1,5,10] [--seconds 10] [--warm-up 4]

The machine is shared: the load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from sitl_plant.backends.ardupilot_json import (
    JsonPhysics,
    JsonPhysicsServer,
    JsonServerConfig,
    ServoPacket,
    encode_servo_packet,
    json_port,
)
from sitl_plant.plant import PlantConfig
from sitl_plant.uncertainty import UncertaintySpec
from sitl_plant.vehicles import vehicle_spec

RATE_HZ = 1200
INSTANCE = 1


def trim_pwm(vehicle: str) -> list[int]:
    """The 16 PWM values (us) of the vehicle's trim through its output map."""
    spec = vehicle_spec(vehicle)
    pwm = [0] * 16
    for o, u, s in zip(spec.vehicle.outputs, spec.u_trim, spec.scale):
        pwm[o.channel - 1] = round(o.pwm(u / s))
    return pwm


def bench_handle(steps: int = 5000) -> None:
    print(f"JsonPhysics.handle, {steps} steps at {RATE_HZ} Hz, load {os.getloadavg()[0]:.2f}")
    for vehicle in ("quadrotor", "trirotor"):
        pwm = trim_pwm(vehicle)
        for label, unc in (
            ("nominal", None),
            ("paper uncertainty", UncertaintySpec.paper(vehicle)),
        ):
            start = (0.0, 0.0, 1.0) if vehicle == "trirotor" else None  # hovering, in the air
            ph = JsonPhysics(PlantConfig(vehicle=vehicle, uncertainty=unc, initial_position=start))
            packets = [
                encode_servo_packet(ServoPacket(RATE_HZ, k, tuple(pwm))) for k in range(steps + 1)
            ]
            ph.handle(packets[0])  # builds the plant (kernels loaded)
            t0 = time.process_time()
            for data in packets[1:]:
                ph.handle(data)
            cpu = (time.process_time() - t0) / steps
            print(
                f"  {vehicle:9s} {label:17s}: {cpu * 1e6:6.1f} us CPU per step "
                f"(at most {1 / cpu:7.0f} steps/s, {1 / cpu / RATE_HZ:5.1f}x real time at {RATE_HZ} Hz)"
            )


def _arducopter(ap: Path, workdir: Path, speedup: float) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [
            str(ap / "arducopter"),
            "--model",
            "JSON:127.0.0.1",
            "--speedup",
            str(speedup),
            "--defaults",
            str(ap / "copter.parm"),
            "-w",
            "-I",
            str(INSTANCE),
            "--serial0",
            "udpclient:127.0.0.1:14651",
            "--serial1",
            "none",
            "--serial2",
            "none",
        ],
        cwd=workdir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (``/proc/PID/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_arducopter(speedups: list[float], seconds: float, warm_up: float) -> None:
    root = os.environ.get("FFB_FIRMWARE_DIR")
    ap = Path(root) / "arducopter-sitl" if root else None
    if ap is None or not (ap / "arducopter").is_file():
        print("arducopter: skipped (set FFB_FIRMWARE_DIR to a directory holding arducopter-sitl/)")
        return
    print(f"ArduCopter on the JSON physics (trainer at rest), {seconds:.0f} s per speedup")
    for speedup in speedups:
        physics = JsonPhysics(PlantConfig(vehicle="quadrotor"))
        server = JsonPhysicsServer(physics, JsonServerConfig(port=json_port(9002, INSTANCE)))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        clock = time.pthread_getcpuclockid(thread.ident)  # type: ignore[arg-type]
        with tempfile.TemporaryDirectory() as tmp:
            proc = _arducopter(ap, Path(tmp), speedup)
            try:
                time.sleep(warm_up)
                s0, p0, c0, a0, w0 = (
                    physics.counters.steps,
                    physics.time_s,
                    time.clock_gettime(clock),
                    process_cpu_s(proc.pid),
                    time.monotonic(),
                )
                time.sleep(seconds)
                s1, p1, c1, a1, w1 = (
                    physics.counters.steps,
                    physics.time_s,
                    time.clock_gettime(clock),
                    process_cpu_s(proc.pid),
                    time.monotonic(),
                )
            finally:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
                server.stop.set()
                thread.join(10)
        steps = max(s1 - s0, 1)
        print(
            f"  --speedup {speedup:g}: {steps / (w1 - w0):7.0f} steps per wall s, "
            f"{(p1 - p0) / (w1 - w0):5.2f}x real time, CPU per step: plant {(c1 - c0) / steps * 1e6:6.1f} us, "
            f"ArduCopter {(a1 - a0) / steps * 1e6:6.1f} us (rate {physics.rate_hz} Hz, "
            f"load {os.getloadavg()[0]:.2f})"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--part", choices=("handle", "arducopter", "both"), default="both")
    p.add_argument("--speedups", default="1,5,10")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--warm-up", type=float, default=4.0)
    args = p.parse_args()
    if args.part in ("handle", "both"):
        bench_handle()
    if args.part in ("arducopter", "both"):
        bench_arducopter([float(s) for s in args.speedups.split(",")], args.seconds, args.warm_up)


if __name__ == "__main__":
    main()
