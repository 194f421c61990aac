"""Benchmark of the per-frame plumbing of the lockstep loop, control law and physics excluded.

Each side's work for one state frame, measured in one process over real UDP
sockets on 127.0.0.1 (the other side is a bare socket), CPU time per frame
(``time.process_time``, the median frame: robust to other processes' load):

* companion ``poll``: one state-frame datagram (ATTITUDE, LOCAL_POSITION_NED,
  FFB_ACTUATOR_STATE) received, decoded, filtered, converted to a
  :class:`~companion.runtime.link.StateFrame` (``MavlinkLink.poll``);
* companion ``step``: :meth:`Loop._process` on that frame with the tri-rotor law's
  step replaced by a stored result (validation, reference, failsafe, send,
  statistics, recording; telemetry off);
* plant ``poll``: one HIL_ACTUATOR_CONTROLS datagram received and validated
  (``PlantServer.poll``);
* plant ``publish``: the next state frame observed, packed and sent, and the
  housekeeping after it (``publish_frame`` + ``housekeeping``), without physics.

The bare sockets' own sends and receives are outside the timed sections.

With ``--lockstep`` it measures whole lockstep flights instead, the plant in this
process behind the in-memory MAVLink pipe (a campaign run's frame, paper
uncertainty, 250 Hz control, 1 kHz physics, telemetry off): the CPU of
``Loop.run`` per frame (both sides: one thread runs them) beside the machine's
reference workload (``bench/machine_speed.py``, ms) of each run, then one more
flight with each item of the frame path timed (``time.thread_time`` around the
calls; the timers add their own cost, which the flight's total shows) to say where
the frame's time goes (a tree with the loop's lockstep way, ``Loop._lockstep_frame``,
flies its plain frames there: the general way's items then show only its other
frames). Each
flight also digests what each side sends per frame: the state frames' and the
commands' message ids, sender ids and payloads (the sequence numbers and CRCs
count the wall-clock HEARTBEATs in between, so they are left out), and the
summary's figures; in the flight the datagrams are only kept, the digest is made
after it. ``--before REF`` runs the same in new processes on git revision
``REF`` (exported with ``git archive``, its own numba cache) and on this tree in
turn, and says whether the digests agree.

    python bench/bench_frame_path.py [--frames 5000] [--repeat 3]
    python bench/bench_frame_path.py --lockstep [--seconds 10] [--repeat 5]
                                     [--vehicle trirotor|quadrotor] [--before REF] [--rounds 2]
    python bench/bench_frame_path.py --plant-answer [--frames 5000] [--repeat 3]
                                     [--vehicle trirotor|quadrotor] [--before REF] [--rounds 2]

With ``--plant-answer`` it measures the plant's side of a lockstep frame alone
(:func:`plant_answer`): a plant in this process answered through the memory pipe
by commands packed beforehand, the CPU of each answer (command in, checked, one
control period advanced, the next state frame packed and sent).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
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
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the ffb CLI: before numpy loads BLAS

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig  # noqa: E402
from companion.runtime.controller import build_law  # noqa: E402
from companion.runtime.link import MavlinkLink  # noqa: E402
from companion.runtime.loop import Loop  # noqa: E402
from companion.trajectories import make_trajectory  # noqa: E402
from companion.vehicles.profile import load_profile  # noqa: E402
from mavlink_defs import load_dialect  # noqa: E402
from mavlink_defs.fastencode import MessageCodec, pack_v2  # noqa: E402
from sitl_plant.plant import PlantConfig  # noqa: E402
from sitl_plant.protocol import state_frame_bytes  # noqa: E402
from sitl_plant.server import PlantServer, ServerConfig  # noqa: E402

PERIOD_US = 4000
#: A hovering tri-rotor's published state (paper frames) and actuator states.
STATE = [0.01, -0.02, 0.03, 0.1, -0.1, 0.05, 0.2, 0.3, 1.0, 0.01, 0.02, -0.03]
ACTUATORS = [400.0, 400.0, 400.0, 0.0, 0.0, 0.0]


class _StoredStep:
    """The tri-rotor law with its step replaced by one stored result (the plumbing alone)."""

    def __init__(self, law, frame) -> None:
        self._law = law
        law.reset(frame)
        self._res = law.step(law.measured_output(frame), frame)
        self._res.settle()

    def __getattr__(self, name):
        return getattr(self._law, name)

    def reset(self, frame) -> None:
        """Nothing to restart."""

    def step(self, r, frame):
        """The stored result."""
        return self._res


def _median_us(cpu_s: list[float]) -> float:
    """The median of per-frame CPU times (s) in us: robust to the other processes' load."""
    return statistics.median(cpu_s) * 1e6


def _bound_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def bench_companion(frames: int) -> tuple[float, float]:
    """Companion CPU per frame, us: (poll, step)."""
    dialect = load_dialect()
    plant = _bound_socket()
    link = MavlinkLink(LinkConfig(connection=f"udpout:127.0.0.1:{plant.getsockname()[1]}"))
    law, _ = build_law(load_profile("trirotor"), "ffb", 1 / 250)
    cfg = LoopConfig(
        vehicle="trirotor", lockstep=True, failsafe=FailsafeConfig(state_timeout_s=5.0)
    )
    traj = make_trajectory("helix", "trirotor")
    link.open()
    _, addr = plant.recvfrom(65535)  # the first HEARTBEAT
    mav = dialect.MAVLink(None, 1, 1)
    poll_cpu: list[float] = []
    step_cpu: list[float] = []
    loop = None
    for k in range(frames + 1):
        mav.seq = (3 * k) % 256
        plant.sendto(state_frame_bytes(dialect, mav, k * PERIOD_US, STATE, ACTUATORS, 1, 0), addr)
        c0 = time.process_time()
        got = link.poll(0.5)
        c1 = time.process_time()
        assert len(got) == 1, got
        frame = got[0]
        if loop is None:  # frame 0 sets up the loop (not timed)
            loop = Loop(cfg, link, _StoredStep(law, frame), traj)
            loop._t0_us = frame.time_usec
            loop._process(frame)
            plant.recvfrom(65535)
            continue
        c2 = time.process_time()
        loop._process(frame)
        c3 = time.process_time()
        plant.recvfrom(65535)  # the command
        poll_cpu.append(c1 - c0)
        step_cpu.append(c3 - c2)
    link.close()
    plant.close()
    return _median_us(poll_cpu), _median_us(step_cpu)


def bench_plant(frames: int) -> tuple[float, float]:
    """Plant CPU per frame, us: (poll, publish)."""
    dialect = load_dialect()
    probe = _bound_socket()
    port = probe.getsockname()[1]
    probe.close()
    server = PlantServer(
        PlantConfig(vehicle="trirotor"),
        ServerConfig(connection=f"udpin:127.0.0.1:{port}", lockstep=True, frame_datagram=True),
    )
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.connect(("127.0.0.1", port))
    codec = MessageCodec.of(dialect, "HIL_ACTUATOR_CONTROLS")
    controls = [0.5, 0.5, 0.5, 0.0, 0.0, 0.0] + [0.0] * 10
    poll_cpu: list[float] = []
    publish_cpu: list[float] = []
    for k in range(frames + 1):
        payload = codec.payload.pack(k * PERIOD_US, 0, *controls, 128)
        companion.send(pack_v2(codec, payload, k % 256, 1, 191))
        c0 = time.process_time()
        commands = server.poll(0.5)
        c1 = time.process_time()
        assert len(commands) == 1, commands
        server.k += 1
        server.publish_frame()
        server.housekeeping(force_status=True)
        c2 = time.process_time()
        while True:  # the frame (and, once a second, HEARTBEAT and status)
            companion.setblocking(k == 0)
            try:
                companion.recv(65535)
            except BlockingIOError:
                break
            if k == 0:
                break
        if k:
            poll_cpu.append(c1 - c0)
            publish_cpu.append(c2 - c1)
    companion.close()
    server.link.close()
    return _median_us(poll_cpu), _median_us(publish_cpu)


#: The timed items of a lockstep frame: (label, module, attribute path). The plant's answer
#: runs inside the companion's send (the memory pipe calls it), physics, packing and the
#: command's check inside the plant's answer; the nominal response is read in the statistics.
#: ``A|B`` in module and path: the first of the alternatives the measured tree has (the
#: function was renamed or moved between revisions).
ITEMS = (
    ("plant answer (all of it)", "sitl_plant.inprocess", "InProcessPlant._on_receive"),
    ("  physics (4 RK4 steps)", "sitl_plant.plant", "Plant.advance"),
    (
        "  state frame packing",
        "sitl_plant.server|sitl_plant.protocol",
        "state_frame_bytes|StateFramePacker.pack_source",
    ),
    (
        "  command check",
        "sitl_plant.server|sitl_plant.protocol",
        "awaited_command|AwaitedCommand.take",
    ),
    ("companion receive (poll)", "companion.runtime.link", "MavlinkLink.poll"),
    ("  state frame parse", "companion.runtime.link", "MavlinkLink._whole_frame"),
    (
        "companion lockstep receive, parse, check",
        "companion.runtime.link|companion.runtime.link",
        "MavlinkLink.lockstep_frame|MavlinkLink.poll",
    ),
    (
        "lockstep way, all of it (plant answer inside)",
        "companion.runtime.loop|companion.runtime.loop",
        "Loop._lockstep_frame|Loop._process",
    ),
    ("law step (general way)", "companion.vehicles.laws", "{law}.step"),
    ("nominal response", "companion.runtime.controller", "FfFbCore.nominal"),
    ("failsafe validate", "companion.runtime.failsafe", "Failsafe.validate"),
    ("reference", "companion.trajectories.{traj_module}", "{traj}.reference"),
    ("statistics", "companion.runtime.summary", "RunStatistics.add"),
    ("recording", "companion.runlog", "RunLogBuilder.add"),
    ("command send (plant answer inside)", "companion.runtime.link", "MavlinkLink.send_actuators"),
)
#: Message ids digested per frame: ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE, HIL_ACTUATOR_CONTROLS.
FRAME_IDS = (30, 32, 47000, 93)


class _WireDigest:
    """What each side of a memory pipe sends per frame: a digest of every state frame's and
    command's (message id, sender, payload), without sequence numbers and CRCs.

    In flight each datagram is only kept (its side and bytes, one list append inside the
    timed flight); they are digested when the flight is over (:meth:`close`)."""

    def __init__(self) -> None:
        from mavlink_defs import memory

        self.hashes = {"in": hashlib.sha256(), "out": hashlib.sha256()}
        self.counts = {"in": 0, "out": 0}
        self._write = write = memory.MemoryConnection.write
        sent: list[tuple[str, bytes]] = []
        self._sent = sent
        keep = sent.append

        def recording_write(conn, buf):
            keep((conn._side, bytes(buf)))
            return write(conn, buf)

        memory.MemoryConnection.write = recording_write  # type: ignore[method-assign]
        self._memory = memory

    def add(self, side: str, data: bytes) -> None:
        i = 0
        while i + 12 <= len(data) and data[i] == 0xFD:  # MAVLink 2 frames, unsigned
            n = data[i + 1]
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if msg_id in FRAME_IDS:
                self.hashes[side].update(data[i + 5 : i + 10] + data[i + 10 : i + 10 + n])
                self.counts[side] += 1
            i += 12 + n

    def close(self) -> dict[str, str]:
        self._memory.MemoryConnection.write = self._write  # type: ignore[method-assign]
        for side, data in self._sent:
            self.add(side, data)
        self._sent.clear()
        return {
            f"{side} ({self.counts[side]} messages)": h.hexdigest()[:16]
            for side, h in self.hashes.items()
        }


def _timed_items(vehicle: str, traj) -> tuple[dict[str, list[float]], list]:
    """Wrap each of :data:`ITEMS` with a timer (the thread's CPU time: on a loaded machine
    wall time would count the other processes' turns; the summed seconds per item)."""
    law = "TriRotorLaw" if vehicle == "trirotor" else "QuadrotorLaw"
    cls = type(traj)
    spent: dict[str, list[float]] = {}
    undo = []
    for label, modules, paths in ITEMS:
        for module, path in zip(modules.split("|"), paths.split("|")):
            module = module.format(traj_module=cls.__module__.rsplit(".", 1)[-1])
            path = path.format(law=law, traj=cls.__name__)
            owner = importlib.import_module(module)
            *outer, name = path.split(".")
            for part in outer:
                owner = getattr(owner, part, None)
            if owner is not None and hasattr(owner, name):
                break
        else:
            raise AttributeError(f"{label.strip()}: none of {paths} in {modules}")
        original = getattr(owner, name)
        cell = spent.setdefault(label, [0.0])

        def timed(*a, _f=original, _cell=cell, **k):
            t0 = time.thread_time()
            try:
                return _f(*a, **k)
            finally:
                _cell[0] += time.thread_time() - t0

        setattr(owner, name, timed)
        undo.append((owner, name, original))
    return spent, undo


def _lockstep_flight(vehicle: str, seconds: float, traj, split: bool) -> dict:
    """One lockstep flight with the plant in process: CPU per frame, digests, item times."""
    from companion.runtime.config import LinkConfig
    from companion.runtime.loop import Loop
    from companion.runtime.plant_process import PlantOptions, PlantProcess
    from companion.runtime.run import CompanionRun
    from companion.trajectories import DEFAULT_START

    cfg = LoopConfig(
        vehicle=vehicle,
        duration_s=seconds,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=5.0),
    )
    opts = PlantOptions(
        vehicle=vehicle,
        lockstep=True,
        uncertainty="paper",
        disturbance="none",
        initial_position=DEFAULT_START,
        extra=["--frame-datagram"],
    )
    loop_cpu: list[float] = []
    run = Loop.run

    def timed_run(self):
        c0 = time.process_time()
        try:
            return run(self)
        finally:
            loop_cpu.append(time.process_time() - c0)

    Loop.run = timed_run  # type: ignore[method-assign]
    spent, undo = _timed_items(vehicle, traj) if split else ({}, [])
    wire = _WireDigest()
    try:
        with PlantProcess(opts, in_process=True) as plant:
            res = CompanionRun(cfg, LinkConfig(connection=plant.connection), traj).run()
    finally:
        digests = wire.close()
        Loop.run = run  # type: ignore[method-assign]
        for owner, name, original in undo:
            setattr(owner, name, original)
    steps = res.summary["loop"]["steps"]
    figures = {k: res.summary[k] for k in ("channels", "actuators", "failsafe_events")}
    figures["actuators"] = {k: v for k, v in figures["actuators"].items() if "us" not in k}
    text = json.dumps(figures, sort_keys=True, default=repr)
    digests["summary"] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return {
        "steps": steps,
        "frame_us": loop_cpu[-1] / max(steps, 1) * 1e6,
        "items_us": {k: v[0] / max(steps, 1) * 1e6 for k, v in spent.items()},
        "digests": digests,
    }


def lockstep(args: argparse.Namespace) -> dict:
    """``--repeat`` timed flights and one split flight in this process (the code on sys.path)."""
    from bench.machine_speed import machine_reference_ms
    from companion.trajectories import default_trajectory_name

    traj = make_trajectory(default_trajectory_name(args.vehicle), args.vehicle)
    _lockstep_flight(args.vehicle, 1.0, traj, False)  # loads the compiled kernels: not counted
    runs = []
    before = machine_reference_ms()
    for _ in range(args.repeat):
        r = _lockstep_flight(args.vehicle, args.seconds, traj, False)
        after = machine_reference_ms()
        r["reference_ms"] = max(before, after)
        before = after
        runs.append(r)
    split = _lockstep_flight(args.vehicle, args.seconds, traj, True)
    split["reference_ms"] = max(before, machine_reference_ms())
    digests = {json.dumps(r["digests"], sort_keys=True) for r in [*runs, split]}
    return {
        "code": str(Path(sys.modules["companion"].__file__).resolve().parents[1]),
        "runs": runs,
        "split": split,
        "digests": sorted(digests),
        "load": os.getloadavg()[0],
    }


def _print_lockstep(side: str, r: dict) -> None:
    runs = r["runs"]
    fastest = min(x["reference_ms"] for x in runs)
    near = [x for x in runs if x["reference_ms"] <= 1.25 * fastest]
    frame = statistics.median(x["frame_us"] for x in near)
    ref = statistics.median(x["reference_ms"] for x in near)
    print(
        f"  {side}: {frame:.0f} us CPU per frame = {1e6 / (250.0 * frame):.1f}x real time per "
        f"core (median of the {len(near)} of {len(runs)} runs near the fastest reference, "
        f"reference median {ref:.1f} ms; every run: "
        + ", ".join(f"{x['frame_us']:.0f} us ({x['reference_ms']:.1f} ms)" for x in runs)
        + f"); load {r['load']:.2f}"
    )
    sp = r["split"]
    print(
        f"    by item (one flight with timers, {sp['frame_us']:.0f} us per frame with them, "
        f"reference {sp['reference_ms']:.1f} ms):"
    )
    for label, us in sp["items_us"].items():
        print(f"      {label:40s} {us:6.1f} us")
    for d in r["digests"]:
        print(f"    digests: {d}")


def plant_answer(args: argparse.Namespace) -> dict:
    """The plant's answer alone: a lockstep plant hosted in this process
    (:class:`sitl_plant.inprocess.InProcessPlant`, paper uncertainty, ``--frame-datagram``)
    answered through the memory pipe by commands packed beforehand (the hover trim,
    echoing each frame's stamp), ``--frames`` frames per run: the thread's CPU time of
    each ``write`` of a command, in which the plant checks it, advances one control
    period and packs and sends the next state frame. Median and mean per run, us."""
    from bench.machine_speed import machine_reference_ms
    from mavlink_defs import memory
    from mavlink_defs.fixedframes import FixedFrames
    from sitl_plant.inprocess import InProcessPlant

    dialect = load_dialect()
    command = FixedFrames(dialect, ("HIL_ACTUATOR_CONTROLS",))
    frame = FixedFrames(dialect, ("ATTITUDE", "LOCAL_POSITION_NED", "FFB_ACTUATOR_STATE"))
    stamp_at = frame.payload_at[2]
    runs = []
    reference = machine_reference_ms()
    for _ in range(args.repeat + 1):  # the first loads the compiled kernels: not counted
        name = memory.new_pipe_name()
        plant = InProcessPlant(
            ["--vehicle", args.vehicle, "--lockstep", "--mavlink", memory.LISTEN_PREFIX + name,
             "--uncertainty", "paper", "--frame-datagram"]
        )  # fmt: skip
        spec = plant.server.spec
        controls = [u / s for u, s in zip(spec.u_trim, spec.scale)]
        controls += [0.0] * (16 - len(controls))
        pipe = memory.MemoryConnection(memory.CONNECT_PREFIX + name, 1, 191)
        stamp = 0
        pipe.write(command.pack(0, 1, 191, [(0, 0, *controls, 128)]) or b"")  # starts the run
        cpu = []
        for k in range(1, args.frames + 1):
            while pipe.inbox:
                data = pipe.inbox.popleft()
                values = frame.unpack(data)
                if values is not None:
                    stamp = values[stamp_at]
            data = command.pack(k % 256, 1, 191, [(stamp, 0, *controls, 128)]) or b""
            c0 = time.thread_time()
            pipe.write(data)
            cpu.append(time.thread_time() - c0)
        frames = plant.frames
        plant.close()
        pipe.close()
        if frames != args.frames + 1:
            raise SystemExit(f"the plant answered {frames - 1} of {args.frames} commands")
        after = machine_reference_ms()
        runs.append(
            {
                "median_us": _median_us(cpu),
                "mean_us": statistics.fmean(cpu) * 1e6,
                "reference_ms": max(reference, after),
            }
        )
        reference = after
    return {
        "code": str(Path(sys.modules["sitl_plant"].__file__).resolve().parents[1]),
        "runs": runs[1:],
        "load": os.getloadavg()[0],
    }


def _plant_answer_main(args: argparse.Namespace) -> int:
    from bench.revisions import run_worker, side_trees

    def show(side: str, r: dict) -> None:
        med = statistics.median(x["median_us"] for x in r["runs"])
        print(
            f"  {side}: {med:.1f} us CPU per plant answer (median of {len(r['runs'])} runs' "
            f"median frames of {args.frames}; every run: "
            + ", ".join(
                f"{x['median_us']:.1f} (mean {x['mean_us']:.1f}; reference {x['reference_ms']:.1f} ms)"
                for x in r["runs"]
            )
            + f" us); load {r['load']:.2f}"
        )

    print(f"plant answer bench ({args.vehicle}, the plant alone, memory pipe)")
    if args.before is None:
        show("this tree", plant_answer(args))
        return 0
    argv = ["--plant-answer", "--vehicle", args.vehicle, "--frames", str(args.frames)]
    argv += ["--repeat", str(args.repeat)]
    with tempfile.TemporaryDirectory(prefix="ffb-bench-answer-trees-") as tmp:
        trees, envs = side_trees(args.before, Path(tmp))
        order = ["before", "after"]
        for k in range(args.rounds):
            for side in order if k % 2 == 0 else order[::-1]:
                show(side, run_worker(__file__, trees[side], argv, envs[side], timeout=900))
    return 0


def _lockstep_main(args: argparse.Namespace) -> int:
    from bench.revisions import REPO, run_worker, side_trees

    argv = ["--lockstep", "--vehicle", args.vehicle, "--seconds", repr(args.seconds)]
    argv += ["--repeat", str(args.repeat)]
    if args.before is None:
        _print_lockstep("this tree", lockstep(args))
        return 0
    with tempfile.TemporaryDirectory(prefix="ffb-bench-frame-trees-") as tmp:
        trees, envs = side_trees(args.before, Path(tmp))
        for side, tree in trees.items():
            warm = ["--lockstep", "--vehicle", args.vehicle, "--seconds", "0.5", "--repeat", "1"]
            run_worker(__file__, tree, warm, envs[side], timeout=1800)  # numba compiles: untimed
        print(f"lockstep frame bench ({args.vehicle}): before {args.before}, after {REPO}")
        digests: dict[str, set[str]] = {side: set() for side in trees}
        order = ["before", "after"]
        for k in range(args.rounds):
            for side in order if k % 2 == 0 else order[::-1]:
                r = run_worker(__file__, trees[side], argv, envs[side], timeout=1800)
                _print_lockstep(side, r)
                digests[side].update(r["digests"])
    same = digests["before"] == digests["after"] and len(digests["after"]) == 1
    print(
        "wire digests (state frames and commands without sequence numbers and CRCs) and "
        "summary figures: " + ("the same on both sides" if same else "DIFFER")
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=5000, help="frames per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs; the median is reported")
    ap.add_argument("--lockstep", action="store_true", help="whole in-memory lockstep flights")
    ap.add_argument(
        "--plant-answer", action="store_true", help="the plant's answer alone (memory pipe)"
    )
    ap.add_argument("--vehicle", choices=("trirotor", "quadrotor"), default="trirotor")
    ap.add_argument("--seconds", type=float, default=10.0, help="--lockstep: s per flight")
    ap.add_argument(
        "--before", default=None, help="--lockstep, --plant-answer: git revision of a 'before' side"
    )
    ap.add_argument("--rounds", type=int, default=2, help="--before: turns per side")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(plant_answer(args) if args.plant_answer else lockstep(args)))
        return 0
    if args.plant_answer:
        return _plant_answer_main(args)
    if args.lockstep:
        return _lockstep_main(args)
    comp = [bench_companion(args.frames) for _ in range(args.repeat)]
    plant = [bench_plant(args.frames) for _ in range(args.repeat)]

    def med(rows, i):
        return statistics.median(r[i] for r in rows)

    cp, cs, pp, pb = med(comp, 0), med(comp, 1), med(plant, 0), med(plant, 1)
    print(
        f"per-frame plumbing, CPU us per frame (median frame; median of {args.repeat} runs "
        f"of {args.frames} frames)"
    )
    print(f"  companion: poll {cp:6.1f} + step {cs:6.1f} = {cp + cs:6.1f} us (law excluded)")
    print(f"  plant:     poll {pp:6.1f} + publish {pb:6.1f} = {pp + pb:6.1f} us (physics excluded)")
    print(f"  total {cp + cs + pp + pb:6.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
