"""State sent -> actuator command received, measured from outside the companion, before and after.

Run: ``python bench/bench_latency.py [--seconds 30] [--rounds 1] [--before REF] [--conditions idle,flood]``

The companion runs as a user types it: ``ffb companion --mavlink udpout:127.0.0.1:PORT``
in a child process (default threads, no pinning, the normal scheduler, telemetry on,
publishing to a Zenoh hub of its own on a free loopback port). This process plays
the plant: the bundled plant's real-time server (:class:`sitl_plant.server.PlantServer`,
the loop ``ffb-sitl`` runs, physics included) on ``udpin:127.0.0.1:PORT``, with stamps
added from outside its code: the time just before the write of the last datagram of
each state frame (on loopback the write puts it in the companion's socket), and for each
actuator command (matched to its frame by the ``time_usec`` it echoes) the kernel's
arrival time of its datagram in the plant's socket (``SO_TIMESTAMPNS``). Their
difference is the companion's latency, state received -> command sent: its wake-up,
its step, its send. The time the plant's own read of the command began is printed
beside it (``read``: it adds the plant's wake-up and schedule, which are not the
companion's). The first ``--warm-up`` seconds of every run are left out.

Conditions, taking turns with the sides: ``idle`` (nothing else on the companion's
port; the plant sends each state frame in one datagram, its default), ``split`` (idle,
the plant sending each of the frame's three messages in a datagram of its own,
``--no-frame-datagram``: the plant's default before), ``quiet`` (idle with ``--no-telemetry``: what telemetry costs the loop),
``flood`` (``bench/bench_flood.py`` at its default rate, 7500 datagrams/s of
foreign and junk MAVLink, in a process of its own aimed at the companion's port for
the whole run) and ``floor`` (no companion: a minimal Python responder answers each
frame at once with the hover trim, :func:`echo_responder`: what this machine gives
any Python process on the same two UDP sockets right now). Sides: ``before`` is the companion of git revision ``--before``
(exported with ``git archive``; its numba kernels are compiled by a discarded first
run), ``after`` this tree; the plant is this tree's on both. Beside every figure: the
load average and the machine's speed (:func:`machine_speed.machine_reference_ms`, CPU
ms of a fixed workload, lower is faster) timed before and after the run.

``--receive-cost``: the CPU the companion's receive path spends per flood datagram,
in this process (no scheduling in it). Targets: latency p99 < 300 us idle and < 500
us under the flood. Prints numbers;
asserts nothing. Loopback only.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine_speed import machine_reference_ms  # noqa: E402

from sitl_plant.plant import PlantConfig  # noqa: E402
from sitl_plant.server import PlantServer, ServerConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: the last revision before the real-time companion's latency work
BEFORE = "61ce019391848cc9f01f0b90253e50a2e7a47e02"
#: how long the companion may take from its start to its first packet (design, kernels), s
START_TIMEOUT_S = 240.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class RunFigures:
    """One run: latencies (us) of the frames answered after the warm-up, and the context.

    ``latency_us``: state frame written -> its command in the plant's socket (the kernel's
    arrival stamp); ``read_us``: -> the plant's read of it began (adds the plant's own
    wake-up and schedule)."""

    side: str
    condition: str
    latency_us: np.ndarray
    read_us: np.ndarray
    frames: int
    answered: int
    reference_ms: float
    load: float
    flood: dict[str, Any] = field(default_factory=dict)
    companion: dict[str, Any] = field(default_factory=dict)


#: Linux's SO_TIMESTAMPNS / SCM_TIMESTAMPNS (the ``socket`` module does not name them)
SO_TIMESTAMPNS = 35


class KernelStampedSocket:
    """The plant's UDP socket, read with ``recvmsg`` so that each datagram comes with the
    kernel's arrival time (``SO_TIMESTAMPNS``, CLOCK_REALTIME ns) in :attr:`last_ns`; any
    other attribute is the socket's own."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self._sock = sock
        self.last_ns = 0

    def recvfrom(self, bufsize: int) -> tuple[bytes, Any]:
        data, ancdata, _flags, addr = self._sock.recvmsg(bufsize, 64)
        for level, kind, raw in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= 16:
                sec, nsec = struct.unpack_from("qq", raw)
                self.last_ns = sec * 1_000_000_000 + nsec
        return data, addr

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sock, name)


class StampedPlant:
    """The plant's real-time server with the outside stamps (see the module docstring)."""

    def __init__(
        self, vehicle: str, port: int, rate_hz: int, duration_s: float, frame_datagram: bool
    ) -> None:
        self.server = PlantServer(
            PlantConfig(vehicle=vehicle),
            ServerConfig(
                connection=f"udpin:127.0.0.1:{port}",
                control_rate_hz=rate_hz,
                duration_s=duration_s,
                frame_datagram=frame_datagram,
            ),
            on_frame=self._on_frame,
        )
        self.sent_ns: dict[int, int] = {}  # frame time_usec -> its last datagram's write
        self.answered_ns: dict[int, int] = {}  # time_usec -> first command for it received
        self.sent_wall_ns: dict[int, int] = {}  # the write again, CLOCK_REALTIME ns
        self.arrived_ns: dict[int, int] = {}  # the command's arrival in the kernel, REALTIME
        self.on_first_frame: Any = None
        self._last_write = self._last_write_wall = 0
        peers = self.server.link._peers  # udpin: the plant reads its socket through it
        stamped_sock = KernelStampedSocket(peers.sock)
        peers.sock = stamped_sock
        conn = self.server.link.conn  # every datagram of the plant is written by it
        write = conn.write

        def stamped_write(buf: bytes) -> None:
            self._last_write_wall = time.time_ns()
            self._last_write = time.perf_counter_ns()
            write(buf)

        conn.write = stamped_write
        receive = self.server.receive_waiting

        def stamped_receive() -> list:
            t = time.perf_counter_ns()
            commands = receive()
            for c in commands:
                self.answered_ns.setdefault(c.time_usec, t)
                self.arrived_ns.setdefault(c.time_usec, stamped_sock.last_ns)
            return commands

        self.server.receive_waiting = stamped_receive  # type: ignore[method-assign]

    def _on_frame(self, time_usec: int, _y: Any, _act: Any) -> None:
        self.sent_ns[time_usec] = self._last_write
        self.sent_wall_ns[time_usec] = self._last_write_wall
        if self.on_first_frame is not None:
            hook, self.on_first_frame = self.on_first_frame, None
            hook()

    def latencies_us(self, after_us: int) -> tuple[np.ndarray, np.ndarray, int, int]:
        """(latencies to the plant's read us, to the command's arrival in the plant's socket
        us, frames, answered) of the frames stamped after ``after_us``."""
        frames = [t for t in self.sent_ns if t >= after_us]
        answered = [t for t in frames if t in self.answered_ns]
        read = [(self.answered_ns[t] - self.sent_ns[t]) / 1e3 for t in answered]
        arrived = [(self.arrived_ns[t] - self.sent_wall_ns[t]) / 1e3 for t in answered]
        return np.asarray(read), np.asarray(arrived), len(frames), len(answered)


def _stop_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM to ``proc``'s process group (started by this bench), then SIGKILL."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(grace_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(5)


def one_run(
    tree: Path, side: str, condition: str, args: argparse.Namespace, tmp: Path
) -> RunFigures:
    """One companion run of ``tree`` against the stamped plant; ``condition`` idle or flood."""
    port = free_port()
    total_s = args.warm_up + args.seconds
    plant = StampedPlant(args.vehicle, port, args.rate_hz, total_s, condition != "split")
    summary_path = tmp / f"summary-{side}-{condition}.json"
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [
        str(Path(sys.executable).parent / "ffb"),
        "companion",
        "--vehicle",
        args.vehicle,
        "--rate-hz",
        str(args.rate_hz),
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--duration",
        str(total_s + 30),
        "--connect-timeout",
        str(START_TIMEOUT_S),
        "--zenoh-endpoint",
        f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}",
        "--json",
        str(summary_path),
    ]
    if condition == "quiet":  # idle, telemetry off
        cmd.append("--no-telemetry")
    if condition == "floor":  # no companion: the minimal responder
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--echo-to",
            str(port),
            "--vehicle",
            args.vehicle,
            "--seconds",
            str(total_s + 30),
        ]
        env = dict(os.environ, PYTHONPATH=str(REPO))
    log = open(tmp / f"companion-{side}-{condition}.log", "w")  # noqa: SIM115 (closed below)
    companion = subprocess.Popen(
        cmd, cwd=tmp, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    flood_proc: subprocess.Popen | None = None
    flood_out = tmp / f"flood-{side}-{condition}.json"

    def start_flood() -> None:
        nonlocal flood_proc
        peer = plant.server.link.peer
        flood_proc = subprocess.Popen(
            [
                sys.executable,
                str(REPO / "bench" / "bench_flood.py"),
                "--port",
                str(peer[1]),
                "--seconds",
                str(total_s + 1),
                "--max-count",
                str(int(7500 * (total_s + 2))),
                "--json",
            ],
            cwd=tmp,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
            stdout=open(flood_out, "w"),  # noqa: SIM115 (the child owns it)
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )

    if condition == "flood":
        plant.on_first_frame = start_flood
    guard = threading.Timer(START_TIMEOUT_S + total_s + 30, plant.server.stop.set)
    guard.start()
    ref = machine_reference_ms()
    try:
        plant.server.run()
    finally:
        guard.cancel()
        load = os.getloadavg()[0]
        ref = max(ref, machine_reference_ms())
        _stop_group(companion)
        log.close()
        if flood_proc is not None:
            _stop_group(flood_proc)
    read, lat, frames, answered = plant.latencies_us(int(args.warm_up * 1e6))
    flood = {}
    if flood_out.exists() and flood_out.stat().st_size:
        flood = json.loads(flood_out.read_text().strip().splitlines()[-1])
    companion_summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return RunFigures(
        side, condition, lat, read, frames, answered, ref, load, flood, companion_summary
    )


def echo_responder(port: int, vehicle: str, seconds: float) -> None:
    """The floor: a minimal Python stand-in for the companion (no control law, no
    telemetry) that answers every state frame's FFB_ACTUATOR_STATE at once with
    HIL_ACTUATOR_CONTROLS at the vehicle's hover trim, echoing its ``time_usec``."""
    from mavlink_defs import load_dialect
    from sitl_plant.vehicles import vehicle_spec

    d = load_dialect()
    spec = vehicle_spec(vehicle)
    trim = [u / s for u, s in zip(spec.u_trim, spec.scale)]
    controls = trim + [0.0] * (16 - len(trim))
    mav = d.MAVLink(None, srcSystem=1, srcComponent=191)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.connect(("127.0.0.1", port))
        sock.settimeout(0.5)
        hb = mav.heartbeat_encode(d.MAV_TYPE_ONBOARD_CONTROLLER, d.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        sock.send(hb.pack(mav))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            except ConnectionRefusedError:  # the plant has not bound yet, or has gone
                sock.send(hb.pack(mav))
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "FFB_ACTUATOR_STATE":
                    msg = mav.hil_actuator_controls_encode(
                        m.time_usec, controls, d.MAV_MODE_FLAG_SAFETY_ARMED, 0
                    )
                    sock.send(msg.pack(mav))


def receive_cost(passes: int = 3) -> None:
    """CPU of the companion's receive path per flood datagram, in this process: the
    pool of ``bench_flood.py`` (default mix) sent in bursts of 100 to a
    :class:`MavlinkLink` on loopback, which reads them as its loop's poll does."""
    from bench_flood import FloodConfig, build_pool

    from companion.runtime.config import LinkConfig
    from companion.runtime.link import MavlinkLink

    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plant,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        plant.bind(("127.0.0.1", 0))
        tx.bind(("127.0.0.1", 0))
        plant.settimeout(10)
        link = MavlinkLink(LinkConfig(connection=f"udpout:127.0.0.1:{plant.getsockname()[1]}"))
        link.open()
        try:
            addr = plant.recvfrom(65535)[1]  # the companion's HEARTBEAT: its address
            pool = build_pool(FloodConfig(port=addr[1]))
            print(f"receive path, {len(pool)} flood datagrams per pass (CPU us per datagram):")
            for k in range(passes):
                cpu = 0.0
                for i in range(0, len(pool), 100):
                    for _kind, frame in pool[i : i + 100]:
                        tx.sendto(frame, addr)
                    t0 = time.process_time()
                    while link.poll(0.0, time.monotonic) or link._more_queued(link._conn):
                        pass
                    cpu += time.process_time() - t0
                print(
                    f"   pass {k + 1}: {cpu / len(pool) * 1e6:5.1f} us "
                    f"(reference {machine_reference_ms():.1f} ms, load {os.getloadavg()[0]:.1f})"
                )
            print(f"   link counters: {link.counters.rejections()}")
        finally:
            link.close()


def _export(ref: str, into: Path) -> Path:
    from revisions import export_revision

    into.mkdir()
    return export_revision(ref, into)


def _line(r: RunFigures) -> str:
    lat = r.latency_us
    if lat.size == 0:
        return f"   {r.side:<7}{r.condition:<7} no command answered ({r.frames} frames)"
    loop = r.companion.get("loop", {})
    flood = f", flood {r.flood.get('achieved_rate_hz', 0):.0f}/s" if r.flood else ""
    read = r.read_us
    return (
        f"   {r.side:<7}{r.condition:<7}{np.percentile(lat, 50):8.0f}{np.percentile(lat, 99):8.0f}"
        f"{lat.max():9.0f}{np.percentile(read, 50):8.0f}{np.percentile(read, 99):8.0f}"
        f"{r.answered:>9d}/{r.frames:<6d}"
        f"{loop.get('p99_step_us', float('nan')):9.0f}{loop.get('deadline_misses', -1):8d}"
        f"{r.reference_ms:8.1f}{r.load:7.1f}{flood}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--vehicle", choices=("trirotor", "quadrotor"), default="trirotor")
    ap.add_argument("--rate-hz", type=int, default=250)
    ap.add_argument("--seconds", type=float, default=30.0, help="measured length of a run, s")
    ap.add_argument("--warm-up", type=float, default=3.0, help="left out at a run's start, s")
    ap.add_argument("--rounds", type=int, default=1, help="runs per side and condition")
    ap.add_argument("--before", default=BEFORE, help="git revision of the 'before' side")
    ap.add_argument("--after-only", action="store_true", help="this tree only")
    ap.add_argument(
        "--conditions",
        default="idle,flood",
        help="comma-separated, of idle, split (idle, the plant sending each message in a "
        "datagram of its own), flood, quiet (idle with --no-telemetry) and floor (a minimal "
        "responder instead of the companion)",
    )
    ap.add_argument("--echo-to", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument(
        "--receive-cost",
        action="store_true",
        help="only the receive path's CPU per flood datagram, in this process",
    )
    args = ap.parse_args(argv)
    if args.receive_cost:
        receive_cost()
        return 0
    if args.echo_to is not None:  # the floor's responder, a child of this bench
        echo_responder(args.echo_to, args.vehicle, args.seconds)
        return 0
    conditions = tuple(c.strip() for c in args.conditions.split(","))
    if not conditions or set(conditions) - {"idle", "split", "flood", "quiet", "floor"}:
        ap.error(
            f"--conditions {args.conditions!r}: expected some of idle, split, flood, quiet, floor"
        )
    print(
        f"state frame sent -> actuator command received, {args.vehicle} at {args.rate_hz} Hz, "
        f"{args.seconds:g} s per run after {args.warm_up:g} s warm-up; companion as typed "
        f"(child process); before = {args.before[:12]}, after = this tree"
    )
    runs: list[RunFigures] = []
    with tempfile.TemporaryDirectory(prefix="bench_latency_") as tmp_name:
        tmp = Path(tmp_name)
        trees = {"after": REPO}
        if not args.after_only:
            trees = {"before": _export(args.before, tmp / "before"), **trees}
        prime = argparse.Namespace(**{**vars(args), "seconds": 2.0, "warm_up": 1.0})
        primed = trees if set(conditions) - {"floor"} else {}
        for side, tree in primed.items():  # numba caches of a fresh tree; the design's imports
            (tmp / f"prime-{side}").mkdir()
            one_run(tree, side, "prime", prime, tmp / f"prime-{side}")
        for k in range(args.rounds):
            for condition in conditions:
                sides = list(trees) if k % 2 == 0 else list(reversed(trees))
                if condition == "floor":  # no companion: one side
                    sides = ["after"]
                for side in sides:
                    run_dir = tmp / f"{side}-{condition}-{k}"
                    run_dir.mkdir()
                    runs.append(one_run(trees[side], side, condition, args, run_dir))
                    print(_line(runs[-1]), flush=True)
    print(
        f"\n   {'side':<7}{'cond.':<7}{'p50 us':>8}{'p99 us':>8}{'max us':>9}"
        f"{'read p50':>8}{'p99':>8}{'answered/frames':>16}{'step p99':>9}{'misses':>8}{'ref ms':>8}{'load':>7}"
    )
    for r in runs:
        print(_line(r))
    print("\n   pooled over the rounds (p50 / p99 / max us; median reference ms and load):")
    for side in ("before", "after"):
        for condition in conditions:
            sel = [r for r in runs if r.side == side and r.condition == condition]
            if not sel:
                continue
            lat = np.concatenate([r.latency_us for r in sel])
            if lat.size == 0:
                continue
            target = 500 if condition == "flood" else 300
            print(
                f"   {side:<7}{condition:<7}{np.percentile(lat, 50):6.0f} / "
                f"{np.percentile(lat, 99):5.0f} / {lat.max():6.0f}   target p99 < {target}   "
                f"(reference {statistics.median(r.reference_ms for r in sel):.1f} ms, "
                f"load {statistics.median(r.load for r in sel):.1f})"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
