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

    python bench/bench_frame_path.py [--frames 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=5000, help="frames per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs; the median is reported")
    args = ap.parse_args(argv)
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
