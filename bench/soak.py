"""Soak run: fly for hours and watch memory and timing for growth and drift.

Flies the bundled plant (``ffb-sitl``, a child process on 127.0.0.1) with the
companion in this process (``CompanionRun``, the time series not recorded, as
``ffb companion`` does). Every ``--every-min`` simulated minutes (and at 1 and 5
minutes) it prints the resident memory (RSS) of both processes (the
companion's after ``malloc_trim``, see :func:`rss_mb`), the step cost
(p50/p99 of the control step, us, over the last interval; from the streamed
statistics), the wall time per step (lockstep: how fast the simulation runs)
and the deadline misses of the interval; at the end, the least-squares slope
of each over simulated time after the first 5 minutes, and the acceptance
figures (RSS growth after 5 minutes, p99 and misses of the last interval
against the first).

    python bench/soak.py                        # tri-rotor, 2 simulated hours, lockstep
    python bench/soak.py --vehicle quadrotor --hours 0.5
    python bench/soak.py --realtime --wall-seconds 28800   # overnight, real time
    python bench/soak.py --telemetry            # also publish on Zenoh (loopback)

The tri-rotor flies a level circle (the helix without climb: radius 1 m, a
turn every 20 s), the trainer the default square waves.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig  # noqa: E402
from companion.runtime.plant_process import PlantOptions, PlantProcess  # noqa: E402
from companion.runtime.run import CompanionRun  # noqa: E402
from companion.runtime.stats import LogHistogram  # noqa: E402
from companion.telemetry.bus import NullTelemetry, TelemetryBus  # noqa: E402
from companion.telemetry.config import TelemetryConfig  # noqa: E402
from companion.trajectories import DEFAULT_START, Helix, make_trajectory  # noqa: E402


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size of process ``pid`` (Linux ``/proc``), MB.

    For this process (the companion) the allocator's free pages are handed
    back first (glibc ``malloc_trim``): memory freed earlier (the design's) is
    otherwise reused without touching new pages and hides growth of tens of MB.
    """
    if pid == "self":
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for process {pid}")


@dataclass
class Row:
    """One report: at plant time ``t_s``, over the interval since the previous one."""

    t_s: float
    companion_mb: float
    plant_mb: float
    p50_us: float
    p99_us: float
    wall_per_step_us: float
    misses: int
    steps: int


class SoakProbe:
    """Telemetry stand-in: forwards everything to ``inner`` and reports at the marks.

    It watches the ``loop`` topic (every step): the step cost goes into a
    bounded histogram, and when plant time passes the next mark it takes a
    :class:`Row` (RSS of this process and of the plant).
    """

    def __init__(self, inner: Any, plant_pid: int, marks_s: list[float]) -> None:
        self.inner = inner
        self.plant_pid = plant_pid
        self.marks = list(marks_s)
        self.rows: list[Row] = []
        self._hist = LogHistogram()
        self._mark_hist = self._hist.copy()
        self._misses = 0
        self._steps = 0
        self._mark = (0.0, time.monotonic(), 0, 0)  # plant t, wall, steps, misses
        self.snapshots: dict[float, tuple[LogHistogram, int]] = {0.0: (self._hist.copy(), 0)}

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        self.inner.publish(topic, plant_time_s, **fields)
        if topic != "loop":
            return
        self._hist.add(max(float(fields["step_us"]), 1e-3))
        self._steps = int(fields["steps"])
        self._misses = int(fields["deadline_misses"])
        if self.marks and plant_time_s >= self.marks[0]:
            self.marks.pop(0)
            self._report(plant_time_s)

    def _report(self, t: float) -> None:
        now = time.monotonic()
        _, wall0, steps0, misses0 = self._mark
        window = self._hist.since(self._mark_hist)
        steps = self._steps - steps0
        row = Row(
            t_s=t,
            companion_mb=rss_mb(),
            plant_mb=self._plant_mb(),
            p50_us=window.quantile(0.5) or float("nan"),
            p99_us=window.quantile(0.99) or float("nan"),
            wall_per_step_us=(now - wall0) / max(steps, 1) * 1e6,
            misses=self._misses - misses0,
            steps=steps,
        )
        self.rows.append(row)
        self._mark = (t, now, self._steps, self._misses)
        self._mark_hist = self._hist.copy()
        self.snapshots[t] = (self._mark_hist, self._misses)
        print(
            f"{t / 60:8.1f}{row.companion_mb:12.1f}{row.plant_mb:10.1f}{row.p50_us:9.0f}"
            f"{row.p99_us:9.0f}{row.wall_per_step_us:12.0f}{row.misses:8d}{row.steps:9d}",
            flush=True,
        )

    def _plant_mb(self) -> float:
        """The plant's RSS, MB; NaN while there is none (a plant being restarted)."""
        try:
            return rss_mb(self.plant_pid)
        except (OSError, RuntimeError):
            return float("nan")

    def serve_design(self, summary: dict) -> None:
        self.inner.serve_design(summary)

    def close(self) -> None:
        self.inner.close()


def soak_trajectory(vehicle: str) -> Any:
    """The soak's flight: the tri-rotor's level circle (the helix without climb), the trainer's
    square waves."""
    if vehicle == "trirotor":
        return Helix(climb=0.0, start=DEFAULT_START)
    return make_trajectory("square", "quadrotor")


def slope_per_hour(rows: list[Row], attr: str, after_s: float = 300.0) -> float:
    """Least-squares slope of ``attr`` against plant time (per hour), rows after ``after_s``."""
    sel = [r for r in rows if r.t_s > after_s - 1.0]
    if len(sel) < 2:
        return float("nan")
    t = np.array([r.t_s / 3600.0 for r in sel])
    y = np.array([getattr(r, attr) for r in sel], dtype=float)
    return float(np.polyfit(t, y, 1)[0])


def marks(duration_s: float, every_s: float) -> list[float]:
    """Report times: 1 and 5 minutes, every ``every_s``, 10 minutes before the end, the end."""
    out = {60.0, 300.0, duration_s - 600.0, *np.arange(every_s, duration_s, every_s).tolist()}
    return sorted(m for m in out if 0 < m < duration_s - 1.0) + [duration_s - 0.5]


def window(probe: SoakProbe, start_s: float, end_s: float) -> tuple[float, int]:
    """p99 step cost (us) and deadline misses between the snapshots nearest two plant times."""

    def near(t: float) -> tuple[LogHistogram, int]:
        return probe.snapshots[min(probe.snapshots, key=lambda k: abs(k - t))]

    (h0, m0), (h1, m1) = near(start_s), near(end_s)
    return h1.since(h0).quantile(0.99) or float("nan"), m1 - m0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--vehicle", choices=("trirotor", "quadrotor"), default="trirotor", help="default trirotor"
    )
    p.add_argument("--hours", type=float, default=2.0, help="simulated hours, lockstep (default 2)")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument(
        "--wall-seconds",
        type=float,
        default=None,
        help="with --realtime: run this long (s of wall time = plant time); default --hours",
    )
    p.add_argument(
        "--every-min", type=float, default=10.0, help="report every N simulated minutes (10)"
    )
    p.add_argument(
        "--telemetry",
        action="store_true",
        help="publish telemetry on Zenoh as well (a peer listening on a free 127.0.0.1 port of "
        "its own); default: off",
    )
    args = p.parse_args(argv)
    if args.hours <= 0 or args.every_min <= 0:
        p.error("--hours and --every-min must be positive")
    if args.wall_seconds is not None and not args.realtime:
        p.error("--wall-seconds needs --realtime")
    duration = args.wall_seconds if args.wall_seconds is not None else args.hours * 3600.0
    if duration < 120:
        p.error("the soak needs at least 2 minutes of flight (the reports start at 1 minute)")
    lockstep = not args.realtime
    traj = soak_trajectory(args.vehicle)
    cfg = LoopConfig(
        vehicle=args.vehicle,
        duration_s=duration,
        lockstep=lockstep,
        record=False,
        first_state_timeout_s=60.0,
        failsafe=FailsafeConfig(state_timeout_s=2.0 if lockstep else 0.1),
    )
    inner = None
    if args.telemetry:  # a private loopback network: the soak never joins another run's hub
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        inner = TelemetryBus(f"soak-{os.getpid()}", TelemetryConfig.loopback(port, listen=True))
    opts = PlantOptions(vehicle=args.vehicle, lockstep=lockstep, initial_position=DEFAULT_START)
    load = os.getloadavg()
    print(
        f"soak: {args.vehicle}, {duration / 3600:.2f} simulated h, "
        f"{'lockstep' if lockstep else 'real time'}, telemetry {'on' if inner else 'off'}; "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores"
    )
    print(
        f"{'t min':>8}{'comp MB':>12}{'plant MB':>10}{'p50 us':>9}{'p99 us':>9}"
        f"{'wall/step':>12}{'misses':>8}{'steps':>9}"
    )
    stop = threading.Event()  # SIGINT/SIGTERM: end the flight early, still print the figures
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    t0 = time.monotonic()
    with PlantProcess(opts) as plant:
        if plant.proc is None:
            raise RuntimeError("the plant did not start")
        probe = SoakProbe(
            inner or NullTelemetry(), plant.proc.pid, marks(duration, 60 * args.every_min)
        )
        run = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj, telemetry=probe)
        res = run.run(stop_event=stop)
    probe.close()
    wall_s = time.monotonic() - t0
    rows = probe.rows
    print(
        f"\nflew {res.summary['loop']['steps']} steps in {wall_s:.0f} s of wall time "
        f"({duration / wall_s:.1f}x real time); failsafe events {res.summary['failsafe_events']}; "
        f"load average now {os.getloadavg()[0]:.2f}"
    )
    print("slopes after the first 5 minutes, per simulated hour:")
    for attr, unit in (
        ("companion_mb", "MB"),
        ("plant_mb", "MB"),
        ("p99_us", "us"),
        ("wall_per_step_us", "us"),
        ("misses", "misses per interval"),
    ):
        print(f"  {attr:<18}{slope_per_hour(rows, attr):+10.3f} {unit}")
    at5 = next((r for r in rows if r.t_s >= 299.0), None)
    if at5 is not None:
        grow = max(r.companion_mb for r in rows if r.t_s >= at5.t_s) - at5.companion_mb
        plant_grow = max(r.plant_mb for r in rows if r.t_s >= at5.t_s) - at5.plant_mb
        print(
            f"RSS growth after 5 min (max - value at 5 min): companion {grow:+.1f} MB "
            f"(acceptance < 10 MB), plant {plant_grow:+.1f} MB"
        )
    if duration >= 1200:
        p99_a, miss_a = window(probe, 0.0, 600.0)
        p99_b, miss_b = window(probe, duration - 600.0, duration)
        print(
            f"first 10 min: p99 step {p99_a:.0f} us, {miss_a} deadline misses; last 10 min: "
            f"p99 step {p99_b:.0f} us ({100 * (p99_b / p99_a - 1):+.1f} %), {miss_b} misses"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
