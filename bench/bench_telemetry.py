"""Telemetry benchmarks: encoding, publish cost on the loop thread, latency, recorder throughput.

Run: ``python bench/bench_telemetry.py [--quick]`` after ``pip install -e '.[bench]'``
(the CBOR comparison needs ``cbor2``). Loopback only
(``tcp/127.0.0.1`` on free ports, multicast scouting off). Prints numbers;
asserts nothing. Targets: publish p99 < 20 us on the loop thread;
the recorder keeps up with 20,000 messages/s.

1. Encoding: JSON vs MessagePack vs CBOR, encode + decode time and size of a
   ``state`` payload with realistic (full-precision) floats.
2. Publish cost: a loop paced at 500 Hz (sleeping between steps like the real
   loop) publishes state, reference, error, actuators and loop each step;
   every ``publish()`` call is timed. Four cases: no subscriber, a recorder in
   another process, a subscriber that sleeps 50 ms in its callback (stalled),
   and a recorder on the bus's own session in the loop's process (as
   ``ffb demo --record``: it runs on the publisher thread, sharing the GIL).
3. End-to-end latency publish() -> subscriber callback (wall clock, same host)
   from the recorder case.
4. Recorder throughput: another process publishes ``state`` at a fixed rate
   for a few seconds; the recorder (MCAP writer, this process) counts
   messages, gaps and how long after the last publish it caught up.
5. publish() -> subscriber callback in another process, every option side by side:
   the loop's topics at 250 Hz, before (the publisher thread woken by the first
   publish() of each step) and after (woken by ``bus.flush()`` at the end of the
   step, as the control loop does now), the thread polling every 1 ms
   (``wake_on_publish=False``), the subscriber's callback on Zenoh's own thread,
   Zenoh's express flag and real-time priority, its low-latency transport, the
   unix socket transport, and the floors: Zenoh's own put() from the loop thread
   (no bus: encode and put at each publish()), and a bare TCP and a bare unix
   stream socket pair between the same two processes, written from the loop thread. The
   cases take turns, with the machine's speed (bench_lockstep's reference
   workload) and load average beside each. Target: p99 < 300 us, nothing
   dropped, publish() p99 < 20 us.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import socket
import statistics
import struct
import sys
import tempfile
import threading
import time
import timeit
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.telemetry import schema  # noqa: E402
from companion.telemetry.bus import TelemetryBus  # noqa: E402
from companion.telemetry.config import (  # noqa: E402
    TelemetryConfig,
    open_session,
    peer_config_dict,
)
from companion.telemetry.recorder import Recorder  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def state_fields(rng: random.Random) -> dict:
    def v(n: int, scale: float) -> list[float]:
        return [rng.uniform(-scale, scale) for _ in range(n)]

    return dict(
        attitude=v(3, 0.5),
        rates=v(3, 2.0),
        position=v(3, 10.0),
        velocity=v(3, 3.0),
        actuator_state=[rng.uniform(400, 700) for _ in range(3)] + v(3, 0.3),
    )


def step_fields(k: int, rng: random.Random) -> dict[str, dict]:
    ch = ["x", "y", "z", "roll", "pitch", "yaw"]
    names = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
    return {
        "state": state_fields(rng),
        "reference": dict(channels=ch, r=[rng.random() for _ in ch]),
        "error": dict(
            channels=ch,
            e=[rng.random() * 1e-3 for _ in ch],
            model_match=[rng.random() * 1e-4 for _ in ch],
        ),
        "actuators": dict(
            names=names,
            command=[rng.uniform(400, 700) for _ in names],
            normalised=[rng.random() for _ in names],
            saturated=[False] * 6,
            saturated_steps=0,
        ),
        "loop": dict(
            steps=k,
            step_us=80.0 + rng.random(),
            period_us=2000.0 + rng.random(),
            jitter_us=rng.random() * 20,
            deadline_misses=0,
            rx_messages=3 * k,
            rx_rejected=0,
            tx_messages=k,
            failsafe=False,
        ),
    }


# ------------------------------------------------------------- 1. encoding


def bench_encoding(n: int) -> None:
    import cbor2
    import msgpack

    rng = random.Random(1)
    payload = schema.make_payload(123456, 12.345678, time.time(), state_fields(rng))
    codecs = {
        "JSON (json, compact)": (
            lambda p: json.dumps(p, separators=(",", ":")).encode(),
            json.loads,
        ),
        "MessagePack (msgpack)": (
            lambda p: msgpack.packb(p, use_bin_type=True),
            lambda b: msgpack.unpackb(b, raw=False),
        ),
        "CBOR (cbor2)": (cbor2.dumps, cbor2.loads),
    }
    print("\n1. Encoding of one state payload (encode / decode per message, size)")
    for name, (enc, dec) in codecs.items():
        data = enc(payload)
        assert dec(data) == payload
        te = min(timeit.repeat(lambda: enc(payload), number=n, repeat=3)) / n * 1e6
        td = min(timeit.repeat(lambda: dec(data), number=n, repeat=3)) / n * 1e6
        print(
            f"   {name:<24} encode {te:6.2f} us  decode {td:6.2f} us  total {te + td:6.2f} us  size {len(data):4d} B"
        )


# ------------------------------------------------- subscriber processes


def _subscriber_proc(
    port: int, mode: str, ready: mp.Event, stop: mp.Event, out: mp.Queue, path: str
) -> None:
    cfg = TelemetryConfig.loopback(port, listen=False)
    lat: list[float] = []
    if mode == "record":
        rec = Recorder(path, cfg).start()
        sess = open_session(cfg)
        sub = sess.declare_subscriber(
            schema.subscription_key(None),
            lambda s: lat.append(time.time() - schema.decode(s.payload.to_bytes())["wall"]),
        )
        ready.set()
        stop.wait()
        summary = rec.stop()
        sub.undeclare()
        sess.close()
        out.put(
            {"latency": lat, "count": summary.gaps.total, "missing": summary.gaps.total_missing}
        )
    else:  # stalled: sleeps 50 ms in every callback
        sess = open_session(cfg)
        n = [0]

        def slow(_s: object) -> None:
            n[0] += 1
            time.sleep(0.05)

        sub = sess.declare_subscriber(schema.subscription_key(None), slow)
        ready.set()
        stop.wait()
        sub.undeclare()
        sess.close()
        out.put({"latency": [], "count": n[0], "missing": -1})


# --------------------------------------------------- 2./3. publish cost


def paced_loop(
    bus: TelemetryBus, steps: int, rate_hz: float, flushes: list[float] | None = None
) -> list[float]:
    """Run ``steps`` steps at ``rate_hz``, sleeping between them; publish() durations in s.

    With ``flushes`` (a list), each step ends with ``bus.flush()`` as the control loop's
    does before it waits, and its durations (s) are appended there.
    """
    rng = random.Random(2)
    pre = [step_fields(k, rng) for k in range(min(steps, 500))]
    durations = []
    dt = 1.0 / rate_hz
    t0 = time.perf_counter()
    for k in range(steps):
        fields = pre[k % len(pre)]
        t = k * dt
        for topic, f in fields.items():
            a = time.perf_counter_ns()
            bus.publish(topic, t, **dict(f))
            durations.append((time.perf_counter_ns() - a) * 1e-9)
        if flushes is not None:
            a = time.perf_counter_ns()
            bus.flush()
            flushes.append((time.perf_counter_ns() - a) * 1e-9)
        nxt = t0 + (k + 1) * dt
        delay = nxt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    return durations


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def bench_publish(steps: int) -> None:
    print(f"\n2. publish() cost on the loop thread: 500 Hz loop, 5 topics per step, {steps} steps")
    ctx = mp.get_context("spawn")
    for mode in ("none", "record", "stalled", "in-process"):
        port = free_port()
        bus = TelemetryBus("bench-1", TelemetryConfig.loopback(port, listen=True))
        proc = None
        local = None
        stop = ctx.Event()
        out = ctx.Queue()
        with tempfile.TemporaryDirectory() as tmp:
            if mode == "in-process":  # as ffb demo --record: the recorder on the bus's own session
                local = Recorder(Path(tmp) / "local.mcap", session=bus.session).start()
            elif mode != "none":
                ready = ctx.Event()
                proc = ctx.Process(
                    target=_subscriber_proc,
                    args=(port, mode, ready, stop, out, str(Path(tmp) / "b.mcap")),
                )
                proc.start()
                ready.wait(20)
                time.sleep(1.0)
            d = paced_loop(bus, steps, 500.0)
            time.sleep(0.5)
            st = bus.stats()
            res = None
            if proc is not None:
                stop.set()
                res = out.get(timeout=30)
                proc.join(10)
            bus.close(timeout_s=1.0)
            if local is not None:
                got = local.stop(design_wait_s=0.0).gaps.total
                res = {"count": got, "latency": [], "missing": 0}
        print(
            f"   subscriber {mode:<10} p50 {pct(d, 50) * 1e6:6.2f} us  p99 {pct(d, 99) * 1e6:6.2f} us  "
            f"p99.9 {pct(d, 99.9) * 1e6:7.2f} us  max {max(d) * 1e6:8.1f} us  "
            f"(sent {st.sent}, dropped in queue {st.dropped}"
            + (f", subscriber got {res['count']})" if res else ")")
        )
        if mode == "record" and res and res["latency"]:
            lat = res["latency"]
            print(
                f"\n3. End-to-end latency publish() -> subscriber (other process, loopback TCP): "
                f"p50 {pct(lat, 50) * 1e3:.3f} ms  p99 {pct(lat, 99) * 1e3:.3f} ms  "
                f"({len(lat)} messages; recorder got {res['count']}, missing {res['missing']})\n"
            )


# ------------------------------------- 5. publish -> subscriber, the options side by side


@dataclass(frozen=True)
class LatencyCase:
    """One way of getting the loop's telemetry to a subscriber in another process.

    ``transport``: a key of :data:`TRANSPORTS` (Zenoh sessions) or ``bare-tcp`` /
    ``bare-unix`` (a plain socket written from the loop thread: the kernel's floor);
    ``bus``: :class:`TelemetryConfig` fields; ``indirect``: the subscriber's callback
    on a thread of its own (zenoh-python's default) rather than on Zenoh's; ``flush``:
    every step ends with ``bus.flush()``, as the control loop's does (without it, the
    first publish() of each step wakes the publisher thread, as before flush());
    ``loop_thread_put``: no bus, each publish() encodes and puts on the loop thread
    (:class:`_LoopThreadZenohBus`: Zenoh's own floor, without the publisher thread).
    """

    label: str
    name: str
    transport: str
    bus: tuple[tuple[str, Any], ...] = ()
    indirect: bool = True
    flush: bool = True
    loop_thread_put: bool = False


#: Zenoh transports: endpoint kind and extra session configuration (both sides).
TRANSPORTS: dict[str, tuple[str, dict[str, Any]]] = {
    "tcp": ("tcp", {}),
    "tcp-lowlatency": (
        "tcp",
        {"transport": {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}},
    ),
    "unix": ("unix", {}),
}

LATENCY_CASES = (
    LatencyCase("before: woken by publish() (TCP)", "before", "tcp", flush=False),
    LatencyCase("after: woken by flush() (TCP)", "default", "tcp"),
    LatencyCase("flush(), thread SCHED_BATCH", "batch", "tcp", (("batch_thread", True),)),
    LatencyCase(
        "publish(), thread SCHED_BATCH",
        "batch-publish",
        "tcp",
        (("batch_thread", True),),
        flush=False,
    ),
    LatencyCase(
        "drain polled every 1 ms", "poll", "tcp", (("wake_on_publish", False),), flush=False
    ),
    LatencyCase("callback on Zenoh's thread", "direct", "tcp", indirect=False),
    LatencyCase("express", "express", "tcp", (("express", True),)),
    LatencyCase(
        "express, priority real_time",
        "realtime",
        "tcp",
        (("express", True), ("priority", "real_time")),
    ),
    LatencyCase("Zenoh low-latency transport", "lowlat", "tcp-lowlatency"),
    LatencyCase("unix socket transport", "unix", "unix"),
    LatencyCase(
        "unix, express, Zenoh's thread", "unix-x", "unix", (("express", True),), indirect=False
    ),
    LatencyCase(
        "floor: Zenoh put(), loop thread",
        "zenoh-put",
        "tcp",
        flush=False,
        loop_thread_put=True,
    ),
    LatencyCase("floor: bare TCP socket pair", "bare-tcp", "bare-tcp"),
    LatencyCase("floor: bare unix socket pair", "bare-unix", "bare-unix"),
)

#: bytes of one message on a bare socket: wall time (f64), case index, sequence, padding
#: to the size of a telemetry payload
BARE_MESSAGE = struct.Struct("<dii240x")


def _zenoh_session(transport: str, address: str, *, listen: bool) -> Any:
    """A loopback Zenoh peer for ``transport`` at ``address`` (port or socket path):
    multicast and gossip scouting off, one explicit endpoint."""
    import zenoh

    kind, extra = TRANSPORTS[transport]
    ep = f"tcp/127.0.0.1:{address}" if kind == "tcp" else f"unixsock-stream/{address}"
    d = peer_config_dict([ep] if listen else [], [] if listen else [ep])
    d["scouting"]["gossip"]["enabled"] = False
    d.update(extra)
    return zenoh.open(zenoh.Config.from_json5(json.dumps(d)))


def _read_bare(sock: socket.socket, on_message: Any) -> None:
    """Read :data:`BARE_MESSAGE` records from ``sock`` until it closes."""
    size, buf = BARE_MESSAGE.size, b""
    while True:
        try:
            chunk = sock.recv(65536)
        except OSError:
            return
        if not chunk:
            return
        now = time.time()
        buf += chunk
        while len(buf) >= size:
            on_message(now, *BARE_MESSAGE.unpack_from(buf))
            buf = buf[size:]


def _latency_subscriber(
    addresses: dict[str, str], ready: mp.Event, ask: mp.Queue, out: mp.Queue
) -> None:
    """Another process: one subscriber per case (vehicle id ``lat-<case>``); latency =
    receive wall time - the payload's ``wall``. Bare sockets: connected to the parent's."""
    import zenoh

    cases = [c for c in LATENCY_CASES if c.transport in addresses]
    lat: dict[str, list[float]] = {c.name: [] for c in cases}
    seqs: dict[tuple[str, str], list[int]] = {}
    sessions = {
        t: _zenoh_session(t, a, listen=False) for t, a in addresses.items() if t in TRANSPORTS
    }

    def handler(case: str) -> Any:
        got = lat[case]

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.time()
            p = schema.decode(sample.payload.to_bytes())
            got.append(now - p["wall"])
            seqs.setdefault((case, str(sample.key_expr)), []).append(p["seq"])

        return on_sample

    subs = [
        sessions[c.transport].declare_subscriber(
            schema.subscription_key(f"lat-{c.name}"),
            zenoh.handlers.Callback(handler(c.name), indirect=c.indirect),
        )
        for c in cases
        if c.transport in TRANSPORTS
    ]
    names = [c.name for c in LATENCY_CASES]

    def on_bare(now: float, wall: float, index: int, seq: int) -> None:
        lat[names[index]].append(now - wall)
        seqs.setdefault((names[index], "bare"), []).append(seq)

    readers = []
    for t in ("bare-tcp", "bare-unix"):
        if t not in addresses:
            continue
        if t == "bare-tcp":
            sock = socket.create_connection(("127.0.0.1", int(addresses[t])))
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.connect(addresses[t])
        th = threading.Thread(target=_read_bare, args=(sock, on_bare), daemon=True)
        th.start()
        readers.append((sock, th))
    ready.set()
    expected = ask.get()  # the parent sends the number of messages it sent per case
    end = time.monotonic() + 20
    while time.monotonic() < end and any(len(lat[c]) < n for c, n in expected.items()):
        time.sleep(0.01)
    for sub in subs:
        sub.undeclare()
    for sess in sessions.values():
        sess.close()
    for sock, _th in readers:
        sock.close()
    gaps = {c: 0 for c in expected}
    for (c, _key), v in seqs.items():
        gaps[c] += max(v) + 1 - len(set(v))
    out.put({"latency": lat, "gaps": gaps})


class _BareSocketBus:
    """A bus stand-in for :func:`paced_loop`: each publish() is one send of
    :data:`BARE_MESSAGE` on a connected stream socket, from the loop thread."""

    def __init__(self, sock: socket.socket, index: int) -> None:
        self.sock, self.index, self.sent, self.dropped = sock, index, 0, 0

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        self.sock.sendall(BARE_MESSAGE.pack(time.time(), self.index, self.sent))
        self.sent += 1


class _LoopThreadZenohBus:
    """A bus stand-in for :func:`paced_loop`: each publish() encodes the payload and puts
    it on the topic's Zenoh publisher (the bus's key, encoding and QoS defaults) from the
    loop thread itself: Zenoh's latency without the bus's queue and publisher thread."""

    def __init__(self, session: Any, vehicle_id: str) -> None:
        import zenoh

        self.encode = schema.payload_encoder()
        self.publishers = {
            name: session.declare_publisher(
                schema.key(vehicle_id, name),
                encoding=zenoh.Encoding(schema.ENCODING),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            for name in schema.TOPICS
        }
        self.seq = dict.fromkeys(schema.TOPICS, 0)
        self.sent, self.dropped = 0, 0

    def publish(self, topic: str, plant_time_s: float, /, **fields: Any) -> None:
        seq = self.seq[topic]
        self.seq[topic] = seq + 1
        self.publishers[topic].put(self.encode(seq, plant_time_s, time.time(), fields))
        self.sent += 1

    def close(self) -> None:
        for pub in self.publishers.values():
            pub.undeclare()


def _accept_bare(kind: str, tmp: str) -> tuple[str, socket.socket]:
    """A listening bare socket of ``kind`` on loopback; (address for the child, socket)."""
    if kind == "bare-tcp":
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        address = str(srv.getsockname()[1])
    else:
        address = os.path.join(tmp, "bare.sock")
        srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        srv.bind(address)
    srv.listen(1)
    return address, srv


def bench_latency(seconds: float, rounds: int, rate_hz: float = 250.0) -> None:
    """The loop's topics at ``rate_hz`` (state, reference, error, actuators every step,
    loop at 10 Hz) to a subscriber in another process, every option of
    :data:`LATENCY_CASES`. The cases take turns, ``rounds`` times ``seconds`` each, so
    that a change in the shared machine's load falls on all of them; the machine's
    speed is timed around every turn."""
    from bench_lockstep import machine_reference_ms

    print(
        f"\n5. publish() -> subscriber callback in another process (loopback), {rate_hz:.0f} Hz "
        f"loop, {rounds} turns of {seconds:g} s per case; reference = the machine's speed "
        "(bench_lockstep's pure-Python workload, CPU ms, lower is faster; median of the turns)"
    )
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="bench_telemetry_") as tmp:
        addresses: dict[str, str] = {}
        sessions: dict[str, Any] = {}
        for t, (kind, _extra) in TRANSPORTS.items():
            addresses[t] = str(free_port()) if kind == "tcp" else os.path.join(tmp, f"{t}.sock")
            sessions[t] = _zenoh_session(t, addresses[t], listen=True)
        servers = {}
        for kind in ("bare-tcp", "bare-unix"):
            addresses[kind], servers[kind] = _accept_bare(kind, tmp)
        ready, ask, out = ctx.Event(), ctx.Queue(), ctx.Queue()
        proc = ctx.Process(target=_latency_subscriber, args=(addresses, ready, ask, out))
        proc.start()
        bare = {}
        for kind, srv in servers.items():
            srv.settimeout(30)
            bare[kind] = srv.accept()[0]
            if kind == "bare-tcp":
                bare[kind].setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        names = [c.name for c in LATENCY_CASES]
        durations: dict[str, list[float]] = {n: [] for n in names}
        flushes: dict[str, list[float]] = {n: [] for n in names}
        refs: dict[str, list[float]] = {n: [] for n in names}
        loads: dict[str, list[float]] = {n: [] for n in names}
        sent = {n: 0 for n in names}
        dropped = dict(sent)
        bare_buses: dict[str, _BareSocketBus] = {}
        try:
            ready.wait(30)
            time.sleep(1.0)
            for _ in range(rounds):
                for index, case in enumerate(LATENCY_CASES):
                    if case.transport in bare:  # one per case: its sequence runs on
                        bus: Any = bare_buses.setdefault(
                            case.name, _BareSocketBus(bare[case.transport], index)
                        )
                    elif case.loop_thread_put:
                        bus = _LoopThreadZenohBus(sessions[case.transport], f"lat-{case.name}")
                    else:
                        cfg = TelemetryConfig(**dict(case.bus))
                        bus = TelemetryBus(
                            f"lat-{case.name}", cfg, session=sessions[case.transport]
                        )
                    ref = machine_reference_ms()
                    durations[case.name] += paced_loop(
                        bus,
                        int(seconds * rate_hz),
                        rate_hz,
                        flushes[case.name] if case.flush and case.transport in TRANSPORTS else None,
                    )
                    refs[case.name].append(max(ref, machine_reference_ms()))
                    loads[case.name].append(os.getloadavg()[0])
                    if isinstance(bus, TelemetryBus):
                        bus.close(timeout_s=5.0)
                        st = bus.stats()
                        sent[case.name] += st.sent
                        dropped[case.name] += st.dropped
                    elif isinstance(bus, _LoopThreadZenohBus):
                        bus.close()
                        sent[case.name] += bus.sent
                    else:
                        sent[case.name] = bus.sent
                    time.sleep(0.2)
            ask.put(sent)
            res = out.get(timeout=60)
        finally:
            proc.join(30)
            if proc.is_alive():
                proc.kill()
            for sock in (*bare.values(), *servers.values()):
                sock.close()
            for sess in sessions.values():
                sess.close()
    for case in LATENCY_CASES:
        lat = np.asarray(res["latency"].get(case.name, [])) * 1e6
        d, f = durations[case.name], flushes[case.name]
        flush = f" flush() p99 {pct(f, 99) * 1e6:5.1f} us" if f else ""
        print(
            f"   {case.label:<34} latency p50 {pct(lat, 50):5.0f} us  p99 {pct(lat, 99):6.0f} us  "
            f"max {lat.max():6.0f} us | publish() p50 {pct(d, 50) * 1e6:4.1f} us  "
            f"p99 {pct(d, 99) * 1e6:5.1f} us{flush} | sent {sent[case.name]}, received {len(lat)}, "
            f"gaps {res['gaps'].get(case.name, 0)}, bus drops {dropped[case.name]} | reference "
            f"{statistics.median(refs[case.name]):.1f} ms, load {statistics.median(loads[case.name]):.1f}"
        )


# ------------------------------------------------- 4. recorder throughput


def _publisher_proc(port: int, rate: float, seconds: float, go: mp.Event, out: mp.Queue) -> None:
    bus = TelemetryBus(
        "bench-rate", TelemetryConfig.loopback(port, listen=False, queue_size=1_000_000)
    )
    rng = random.Random(3)
    pre = [state_fields(rng) for _ in range(200)]
    go.wait(20)
    time.sleep(1.0)
    n = int(rate * seconds)
    batch = max(1, int(rate / 1000))  # wake every ~1 ms
    t0 = time.perf_counter()
    k = 0
    while k < n:
        for _ in range(min(batch, n - k)):
            bus.publish("state", k * 1e-3, **pre[k % 200])
            k += 1
        delay = t0 + k / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    t_pub = time.perf_counter() - t0
    bus.close(timeout_s=30)
    out.put({"n": n, "t_pub": t_pub, "dropped": bus.stats().dropped, "t_end": time.time()})


def bench_recorder(rates: list[float], seconds: float) -> None:
    print(
        f"4. Recorder throughput (state messages, publisher in another process, {seconds:.0f} s per rate)"
    )
    ctx = mp.get_context("spawn")
    for rate in rates:
        port = free_port()
        with tempfile.TemporaryDirectory() as tmp:
            rec = Recorder(
                Path(tmp) / "rate.mcap", TelemetryConfig.loopback(port, listen=True)
            ).start()
            go, out = ctx.Event(), ctx.Queue()
            proc = ctx.Process(target=_publisher_proc, args=(port, rate, seconds, go, out))
            proc.start()
            go.set()
            res = out.get(timeout=seconds + 120)
            deadline = time.time() + 30
            while rec.snapshot().gaps.total < res["n"] and time.time() < deadline:
                time.sleep(0.01)
            caught_up = time.time() - res["t_end"]
            proc.join(10)
            summary = rec.stop()
            size = (Path(tmp) / "rate.mcap").stat().st_size
        got = summary.gaps.total
        achieved = res["n"] / res["t_pub"]
        lag = (
            f"caught up {max(caught_up, 0.0):5.2f} s after the publisher closed"
            if got >= res["n"]
            else "did NOT keep up (publisher closed with messages unsent)"
        )
        print(
            f"   target {rate:8.0f}/s  published {achieved:8.0f}/s  recorded {got}/{res['n']}  "
            f"gaps {summary.gaps.total_missing}  bus drops {res['dropped']}  {lag}  file {size / 1e6:.1f} MB"
        )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="fewer iterations")
    ap.add_argument(
        "--only",
        choices=("encoding", "publish", "recorder", "latency"),
        default=None,
        help="run one section only",
    )
    ap.add_argument(
        "--latency-seconds", type=float, default=2.0, help="length of one latency turn, s"
    )
    ap.add_argument("--latency-rounds", type=int, default=5, help="turns per latency case")
    args = ap.parse_args()
    if args.only in (None, "encoding"):
        bench_encoding(2000 if args.quick else 20000)
    if args.only in (None, "publish"):
        bench_publish(1000 if args.quick else 5000)
    if args.only in (None, "recorder"):
        bench_recorder([5000, 10000, 20000, 30000], 2.0 if args.quick else 4.0)
    if args.only in (None, "latency"):
        bench_latency(args.latency_seconds, 2 if args.quick else args.latency_rounds)


if __name__ == "__main__":
    main()
