"""Chaos soak: a real-time flight with every fault at once, bounded, loopback only.

The companion (this process: :class:`~companion.runtime.loop.Loop` with Zenoh
telemetry) flies the bundled plant (``ffb-sitl`` child, real time) for
``--minutes`` (default 30) while:

* a CPU hog (a child process spinning) takes one core;
* the plant's link loses ``--loss`` (10 %) of the packets both ways (``--link-loss``);
* the plant is restarted every ``--restart-every-s`` (300 s): stopped, and a new
  ``ffb-sitl`` started on the same port (its time starts again at 0);
* the recorder (``ffb record``, a child process subscribed over Zenoh) is stalled
  with SIGSTOP for ``--stall-s`` (10 s) every ``--stall-every-s`` (420 s), then SIGCONT;
* a foreign sender (``bench/bench_flood.py``) floods the companion's own UDP port
  with ``--flood-multiple`` x 750 datagrams/s of foreign and junk MAVLink.

With ``--realtime-priority N`` the companion's loop thread and the plant's main thread
run under ``SCHED_FIFO`` at N, the recorder at N - 10 (as a flight computer would run
them); the hog and the flood keep the normal scheduler, so they still compete for the
cores, and the companion's telemetry (Zenoh) threads keep it too.

A flight ends as link lost only after 60 s without any state (a restarted plant
can take long to start on a loaded machine); it still prints its figures.
It prints every minute of plant time the companion's memory (RSS after
``malloc_trim``, bench/soak.py) and the step cost, then: the companion's memory
growth after the warm-up (max after it minus the value at its end; 5 min, or
1 min for runs under 10 min), step p99 of the first and the last 5 minutes,
failsafe entries and exits, the messages published (per topic, the bus's
sequence numbers) against those recorded, with every gap in the recording and
whether it falls in a recorder stall, and the actuator commands sent with any
non-finite value. Every process started here is stopped by its PID at the end
(also on failure or Ctrl-C). Asserts nothing.

    python bench/chaos.py                      # 30 minutes, the default faults
    python bench/chaos.py --minutes 2 --restart-every-s 50 --stall-every-s 40
    python bench/chaos.py --realtime-priority 20   # loop and plant under SCHED_FIFO
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_load import start_flood  # noqa: E402
from soak import SoakProbe, rss_mb, soak_trajectory, window  # noqa: E402

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig  # noqa: E402
from companion.runtime.controller import build_law  # noqa: E402
from companion.runtime.link import MavlinkLink  # noqa: E402
from companion.runtime.loop import Loop, result_of  # noqa: E402
from companion.runtime.plant_process import PlantOptions, PlantProcess, free_udp_port  # noqa: E402
from companion.runtime.realtime import apply_realtime_priority, current_policy  # noqa: E402
from companion.telemetry import foxglove_scene, schema  # noqa: E402
from companion.telemetry.bus import TelemetryBus  # noqa: E402
from companion.telemetry.config import TelemetryConfig  # noqa: E402
from companion.telemetry.recorder import iter_mcap  # noqa: E402
from companion.trajectories import DEFAULT_START  # noqa: E402

#: The flood generator runs at most this long per process (its own bound); it is restarted.
FLOOD_SEGMENT_S = 300.0
#: No state at all for this long (s of wall time) ends the flight as link lost.
LOST_LINK_ABORT_S = 60.0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen | None, sig: int = signal.SIGTERM, timeout: float = 10.0) -> str:
    """Stop a child by its PID (and its process group when it leads one); returns its stdout."""
    if proc is None:
        return ""
    if proc.poll() is not None:
        out, _ = proc.communicate()
        return out or ""
    own_group = os.getpgid(proc.pid) == proc.pid

    def send(s: int) -> None:
        try:
            os.killpg(proc.pid, s) if own_group else os.kill(proc.pid, s)
        except ProcessLookupError:
            pass

    send(signal.SIGCONT)  # a stalled child cannot act on the signal
    send(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        send(signal.SIGKILL)
        out, _ = proc.communicate()
    return out or ""


class Faults(threading.Thread):
    """Restarts the plant, stalls the recorder and keeps the flood going, on wall time from
    the loop's first step; records when each fault happened (``time.time()`` s)."""

    def __init__(self, args, loop: Loop, plant: PlantProcess, recorder, probe, flood_port: int):
        super().__init__(daemon=True, name="chaos-faults")
        self.args, self.loop, self.plant, self.recorder = args, loop, plant, recorder
        self.probe, self.flood_port = probe, flood_port
        self.done = threading.Event()
        self.stalls: list[tuple[float, float]] = []
        self.restarts: list[float] = []
        self.floods: list[subprocess.Popen] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # reported; the flight goes on without further faults
            self.error = exc

    def _run(self) -> None:
        a = self.args
        while self.loop.steps == 0 and not self.done.wait(0.05):
            pass
        t0 = time.monotonic()
        end = t0 + 60.0 * a.minutes
        next_restart = t0 + a.restart_every_s
        next_stall = t0 + a.stall_every_s
        next_flood = t0
        while not self.done.is_set():
            now = time.monotonic()
            if now >= end:
                return
            if a.flood_multiple > 0 and now >= next_flood:
                seconds = min(FLOOD_SEGMENT_S, end - now)
                self.floods.append(
                    start_flood(self.flood_port, a.flood_multiple, seconds, seed=len(self.floods))
                )
                next_flood = now + seconds
            if now >= next_restart:
                self.restarts.append(time.time())
                self.plant.stop()
                self.plant.start()  # a new ffb-sitl on the same port
                if self.plant.proc is not None:
                    self.probe.plant_pid = self.plant.proc.pid
                    plant_priority(a.realtime_priority, self.plant.proc.pid)
                next_restart = now + a.restart_every_s
            if now >= next_stall and now + a.stall_s < end:
                t_stop = time.time()
                os.killpg(self.recorder.pid, signal.SIGSTOP)
                self.done.wait(a.stall_s)
                os.killpg(self.recorder.pid, signal.SIGCONT)
                self.stalls.append((t_stop, time.time()))
                next_stall = now + a.stall_every_s
            self.done.wait(0.1)


def plant_priority(priority: int | None, pid: int) -> None:
    """``--realtime-priority``: the plant's main thread (its physics loop) under ``SCHED_FIFO``."""
    if priority is not None:
        apply_realtime_priority(priority, pid)


def recorder_priority(priority: int | None):
    """``--realtime-priority N``: the recorder process (every thread, Zenoh's included) under
    ``SCHED_FIFO`` at ``max(1, N - 10)``, below the loop and the plant (a ``preexec_fn``)."""
    if priority is None:
        return None
    below = max(1, priority - 10)
    return lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(below))


def recorded_messages(path: Path, vehicle: str) -> dict[str, list[tuple[int, int]]]:
    """Per telemetry topic of ``vehicle``: ``(seq, publish wall ns)`` of every recorded message."""
    topics: dict[int, str] = {}
    out: dict[str, list[tuple[int, int]]] = {}
    for kind, rec in iter_mcap(path):
        if kind == "channel":
            if rec.topic.startswith(foxglove_scene.TOPIC_PREFIX):
                continue
            vid, topic = schema.parse_key(rec.topic)
            if vid == vehicle and topic != schema.DESIGN_TOPIC:
                topics[rec.id] = topic
        elif kind == "message" and rec.channel_id in topics:
            out.setdefault(topics[rec.channel_id], []).append((rec.sequence, rec.publish_time))
        elif kind == "truncated":
            print(f"  recording cut short: {rec}")
    return out


def gaps(
    seen: list[tuple[int, int]], published: int, stalls: list[tuple[float, float]], slack_s: float
) -> tuple[int, int, int]:
    """Messages missing from one topic's recording: (in a stall, outside any, at the end).

    A gap between recorded ``seq`` a and b (published at wall times ta, tb) counts as in a
    stall when ``[ta, tb]`` overlaps a stall widened by ``slack_s`` (the queue the recorder
    drains after SIGCONT).
    """
    inside = outside = 0
    seen = sorted(seen)
    prev_seq, prev_t = -1, None
    for seq, t_ns in seen:
        missing = seq - prev_seq - 1
        if missing > 0:
            ta = prev_t / 1e9 if prev_t is not None else t_ns / 1e9
            tb = t_ns / 1e9
            if any(ta <= b + slack_s and tb >= a - slack_s for a, b in stalls):
                inside += missing
            else:
                outside += missing
        prev_seq, prev_t = seq, t_ns
    tail = max(0, published - 1 - prev_seq)
    return inside, outside, tail


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--minutes", type=float, default=30.0, help="run time, min (default 30)")
    p.add_argument("--vehicle", choices=("trirotor", "quadrotor"), default="trirotor")
    p.add_argument("--loss", type=float, default=0.1, help="link loss both ways (default 0.1)")
    p.add_argument("--restart-every-s", type=float, default=300.0, help="plant restarts (300)")
    p.add_argument("--stall-every-s", type=float, default=420.0, help="recorder stalls (420)")
    p.add_argument("--stall-s", type=float, default=10.0, help="length of a stall, s (10)")
    p.add_argument(
        "--flood-multiple", type=float, default=2.0, help="flood x 750 datagrams/s (2; 0: none)"
    )
    p.add_argument("--no-hog", action="store_true", help="no CPU hog")
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        metavar="N",
        help="SCHED_FIFO priority N for the companion's loop thread and the plant's main thread, "
        "N - 10 for the recorder (the hog and the flood keep the normal scheduler); needs root "
        "or CAP_SYS_NICE",
    )
    p.add_argument("--keep", metavar="DIR", default=None, help="keep the recording in DIR")
    args = p.parse_args(argv)
    if not 1.0 <= args.minutes <= 24 * 60:
        p.error("--minutes must be in [1, 1440]")
    duration = 60.0 * args.minutes
    workdir = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ffb-chaos-"))
    workdir.mkdir(parents=True, exist_ok=True)
    mcap = workdir / "chaos.mcap"
    vid = f"chaos-{os.getpid()}"
    load = os.getloadavg()
    print(
        f"chaos: {args.vehicle}, {args.minutes:g} min real time; loss {args.loss:g}, plant "
        f"restart every {args.restart_every_s:g} s, recorder stalled {args.stall_s:g} s every "
        f"{args.stall_every_s:g} s, flood {args.flood_multiple:g} x 750/s, CPU hog "
        f"{'off' if args.no_hog else 'on'}; load average {load[0]:.2f} {load[1]:.2f} "
        f"{load[2]:.2f} on {os.cpu_count()} cores; scheduling "
        + (f"SCHED_FIFO {args.realtime_priority}" if args.realtime_priority else "normal")
    )
    tel_port = free_tcp_port()
    bus = TelemetryBus(vid, TelemetryConfig.loopback(tel_port, listen=True))
    procs: dict[str, subprocess.Popen | None] = {"recorder": None, "hog": None}
    plant = PlantProcess(
        PlantOptions(
            vehicle=args.vehicle,
            lockstep=False,
            initial_position=DEFAULT_START,
            extra=["--link-loss", repr(args.loss), "--link-seed", "7"],
        ),
        port=free_udp_port(),
    )
    link = MavlinkLink(LinkConfig(connection=plant.connection))
    faults: Faults | None = None
    sent = Counter()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        procs["recorder"] = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "record", "--out", str(mcap), "--vehicle", vid]
            + ["--zenoh-endpoint", f"tcp/127.0.0.1:{tel_port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
            preexec_fn=recorder_priority(args.realtime_priority),
        )
        first = procs["recorder"].stdout.readline() if procs["recorder"].stdout else ""
        if "recording" not in first:
            raise RuntimeError(f"the recorder did not start: {first!r}")
        if not args.no_hog:
            spin = f"import time\nend = time.monotonic() + {duration + 120.0}\n"
            spin += "while time.monotonic() < end:\n    pass\n"
            procs["hog"] = subprocess.Popen([sys.executable, "-c", spin], start_new_session=True)
        law, _ = build_law(args.vehicle, "ffb", 1 / 250)
        traj = soak_trajectory(args.vehicle)
        cfg = LoopConfig(
            vehicle=args.vehicle,
            duration_s=duration,
            lockstep=False,
            record=False,
            first_state_timeout_s=60.0,
            # a restarted plant's Python start-up can take tens of seconds on a loaded machine
            lost_link_abort_s=LOST_LINK_ABORT_S,
            failsafe=FailsafeConfig(state_timeout_s=0.1),
        )
        link.open()
        flood_port = int(link.local_address()[1])
        send = link.send_actuators

        def checked_send(normalised, time_usec):
            sent["commands"] += 1
            if not all(math.isfinite(v) for v in normalised.tolist()):
                sent["non_finite"] += 1
            send(normalised, time_usec)

        link.send_actuators = checked_send  # type: ignore[method-assign]
        plant.start()
        assert plant.proc is not None
        plant_priority(args.realtime_priority, plant.proc.pid)
        every = [60.0 * k for k in range(1, int(args.minutes) + 1)]
        marks = sorted({*every, 300.0, duration - 300.0} - {duration}) + [duration - 0.5]
        probe = SoakProbe(bus, plant.proc.pid, [m for m in marks if 0 < m <= duration])
        print(
            f"{'t min':>8}{'comp MB':>12}{'plant MB':>10}{'p50 us':>9}{'p99 us':>9}"
            f"{'wall/step':>12}{'misses':>8}{'steps':>9}"
        )
        loop = Loop(cfg, link, law, traj, telemetry=probe, stop_event=stop)
        faults = Faults(args, loop, plant, procs["recorder"], probe, flood_port)
        faults.start()  # before the loop thread's priority: the faults' children keep the normal one
        if args.realtime_priority is not None:
            apply_realtime_priority(args.realtime_priority)  # this (the loop's) thread only
            print(f"companion loop thread: {current_policy()}")
        t_start = time.monotonic()
        try:
            res = loop.run()
        except Exception as exc:  # a lost link, a crash: the figures of the run so far
            failed = result_of(exc)
            if failed is None:
                raise
            res = failed
        wall_s = time.monotonic() - t_start
    finally:
        if faults is not None:
            faults.done.set()
            faults.join(30)
            for f in faults.floods:
                _stop(f)
        link.close()
        plant.stop()
        _stop(procs["hog"], signal.SIGKILL)
        bus_stats = bus.stats()
        bus.close()
        report = _stop(procs["recorder"], signal.SIGINT, timeout=30)
    assert faults is not None
    rows = probe.rows
    print(
        f"\nflew {res.summary['loop']['steps']} steps in {wall_s:.0f} s; ended "
        f"{res.summary['ended']} ({res.summary['reason']}); load average now "
        + " ".join(f"{v:.2f}" for v in os.getloadavg())
    )
    if faults.error is not None:
        print(f"the fault thread failed: {faults.error!r}")
    print(
        f"faults: {len(faults.restarts)} plant restarts, {len(faults.stalls)} recorder stalls, "
        f"{len(faults.floods)} flood segments; link {res.counters.get('rx_rejected', 0)} "
        f"datagrams rejected (foreign {res.counters.get('rx_foreign', 0)}, bad data "
        f"{res.counters.get('bad_data', 0)}); plant restarts seen {loop.plant_restarts}, "
        f"engagements {loop.engagements} (the trajectory from t = 0 on each)"
    )
    warm = 300.0 if duration >= 600.0 else 60.0
    at = next((r for r in rows if r.t_s >= warm - 1.0), None)
    if at is not None:
        grow = max(r.companion_mb for r in rows if r.t_s >= at.t_s) - at.companion_mb
        print(
            f"companion RSS growth after {warm / 60:.0f} min of warm-up: {grow:+.1f} MB "
            f"({at.companion_mb:.1f} MB then, {rss_mb():.1f} MB at the end)"
        )
    head = min(300.0, duration)
    p99_a, miss_a = window(probe, 0.0, head)
    p99_b, miss_b = window(probe, max(0.0, duration - 300.0), duration)
    print(
        f"step p99: first {head / 60:.0f} min {p99_a:.0f} us ({miss_a} deadline misses), last "
        f"{head / 60:.0f} min {p99_b:.0f} us ({miss_b} deadline misses)"
    )
    kinds = Counter(e.kind for e in res.events)
    entries, exits = kinds["failsafe_enter"], kinds["failsafe_leave"]
    causes = Counter(e.reason for e in res.events if e.kind == "failsafe_enter")
    print(
        f"failsafe: {entries} entries, {exits} exits"
        f"{' (in failsafe at the end)' if loop.failsafe.active else ''}; causes "
        + ", ".join(f"{c} x{n}" for c, n in causes.most_common())
    )
    print(
        f"actuator commands sent: {sent['commands']}, with a non-finite value: {sent['non_finite']}"
    )
    published = {t: n for t, n in bus_stats.seq.items() if n}
    recorded = recorded_messages(mcap, vid) if mcap.exists() else {}
    print(
        f"telemetry: {sum(published.values())} messages published (bus sent {bus_stats.sent}, "
        f"dropped from its queue {bus_stats.dropped}), "
        f"{sum(len(v) for v in recorded.values())} recorded"
    )
    print(
        f"  {'topic':<12}{'published':>11}{'recorded':>10}{'in stalls':>11}{'outside':>9}{'tail':>6}"
    )
    for topic in sorted(published):
        ins, outs, tail = gaps(recorded.get(topic, []), published[topic], faults.stalls, 1.0)
        print(
            f"  {topic:<12}{published[topic]:>11}{len(recorded.get(topic, [])):>10}{ins:>11}"
            f"{outs:>9}{tail:>6}"
        )
    if report.strip():
        print("recorder: " + " ".join(report.split()))
    print(f"recording: {mcap}" if args.keep else f"(work files in {workdir})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
