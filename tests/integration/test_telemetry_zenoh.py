"""Telemetry over real Zenoh sessions on loopback (tcp/127.0.0.1, multicast scouting off)."""

from __future__ import annotations

import argparse
import io
import random
import re
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from companion.telemetry import schema
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig, open_session
from companion.telemetry.monitor import run_monitor
from companion.telemetry.recorder import Recorder, read_mcap

pytestmark = pytest.mark.timeout(60)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def wait_subscribed(session: zenoh.Session, key_expr: str, timeout_s: float = 10.0) -> bool:
    """True once ``session`` knows a subscriber matching ``key_expr`` (the subscription arrived)."""
    probe = session.declare_publisher(key_expr)
    try:
        return wait_until(lambda: probe.matching_status.matching, timeout_s)
    finally:
        probe.undeclare()


def topic_fields(k: int, n_ch: int = 3) -> dict[str, dict[str, Any]]:
    """Fields of every topic for step ``k`` (distinct values per step)."""
    ch = ["roll", "pitch", "yaw", "x", "y", "z"][:n_ch]
    x = 0.001 * k
    return {
        "state": dict(
            attitude=[x, -x, 2 * x],
            rates=[0.1, 0.2, 0.3],
            position=[1.0, 2.0, x],
            velocity=[0.0, 0.0, 0.5],
            actuator_state=[500.0 + k, 501.0, 502.0, 0.06, 0.06, 0.06],
        ),
        "reference": dict(channels=ch, r=[x] * n_ch),
        "error": dict(channels=ch, e=[x / 10] * n_ch, model_match=[x / 100] * n_ch),
        "actuators": dict(
            names=["V1", "V2", "V3", "V4"],
            command=[1.0, 2.0, 3.0, float(k)],
            normalised=[1 / 24, 2 / 24, 3 / 24, k / 24],
            saturated=[False, False, False, k % 2 == 0],
            saturated_steps=k // 2,
        ),
        "loop": dict(
            steps=k,
            step_us=80.0,
            period_us=2000.0,
            jitter_us=3.0,
            deadline_misses=0,
            rx_messages=3 * k,
            rx_rejected=0,
            rx_foreign=0,
            rx_other_target=0,
            rx_rejected_signing=0,
            bad_data=0,
            tx_messages=k,
            failsafe=False,
        ),
        "vehicle": dict(
            time_usec=4000 * k,
            commands_accepted=k,
            commands_rejected=0,
            commands_clamped=0,
            packets_malformed=0,
            failsafe_entries=0,
            flags=0,
        ),
        "events": dict(kind="saturation", detail=f"step {k}", count=k),
    }


@pytest.fixture
def port() -> int:
    return free_port()


def test_two_sessions_round_trip_every_topic_and_design_query(port: int) -> None:
    hub = open_session(TelemetryConfig.loopback(port, listen=True))
    got: list[tuple[str, str, dict[str, Any]]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        with lock:
            got.append((str(s.key_expr), str(s.encoding), schema.decode(s.payload.to_bytes())))

    sub = hub.declare_subscriber(schema.subscription_key(), on_sample)
    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=False))
    try:
        summary = {
            "vehicle": "trirotor",
            "mode": "ffb",
            "gamma": 2.61,
            "loop_rate_hz": 500.0,
            "margins": {"gain_db": [6.1, 6.2]},
            "actuator_limits": [[0.0, 1047.2]] * 3,
        }
        bus.serve_design(summary)
        assert wait_subscribed(bus.session, schema.key("tri-1", "state"))
        fields = topic_fields(7)
        t_before = time.time()
        for topic, f in fields.items():
            bus.publish(topic, 0.014, **f)
        assert wait_until(lambda: len(got) >= len(fields))
        by_key = {k: (enc, p) for k, enc, p in got}
        assert set(by_key) == {f"ffb/tri-1/{t}" for t in schema.TOPICS}
        for topic, f in fields.items():
            enc, p = by_key[f"ffb/tri-1/{topic}"]
            assert enc == schema.ENCODING
            assert schema.validate(topic, p) == []
            assert {k: p[k] for k in f} == f
            assert p["seq"] == 0 and p["t"] == 0.014 and p["schema"] == schema.SCHEMA_VERSION
            assert t_before <= p["wall"] <= time.time()
        replies = list(hub.get("ffb/tri-1/design", timeout=5.0))
        oks = [r.ok for r in replies if r.ok is not None]
        assert len(oks) == 1
        assert str(oks[0].key_expr) == "ffb/tri-1/design"
        assert str(oks[0].encoding) == "application/json"
        assert schema.decode_design(oks[0].payload.to_bytes()) == summary
        # A wildcard query finds it too; an unknown vehicle gets no answer.
        assert len([r for r in hub.get("ffb/*/design", timeout=5.0) if r.ok]) == 1
        assert [r for r in hub.get("ffb/nobody/design", timeout=1.0) if r.ok] == []
    finally:
        bus.close()
        sub.undeclare()
        hub.close()


def test_default_hub_election_joins_peers(port: int) -> None:
    """Without explicit endpoints the first session listens on the hub, the others connect."""
    cfg = TelemetryConfig(hub_endpoint=f"tcp/127.0.0.1:{port}")
    a = open_session(cfg)
    b = open_session(cfg)
    c = open_session(cfg)
    try:
        got: list[str] = []
        sub = c.declare_subscriber("ffb/**", lambda s: got.append(str(s.key_expr)))
        assert wait_until(lambda: len(b.info.peers_zid()) >= 1 and len(c.info.peers_zid()) >= 1)
        assert wait_until(lambda: len(c.info.peers_zid()) >= 2)  # gossip: c also connects to b
        assert wait_subscribed(b, "ffb/b/events")
        b.put("ffb/b/events", b"x")
        assert wait_until(lambda: got == ["ffb/b/events"])
        sub.undeclare()
    finally:
        for s in (c, b, a):
            s.close()


def _paced_loop(
    bus: TelemetryBus, steps: int, rate_hz: float, pad: list[float]
) -> tuple[list[float], list[float]]:
    """A 5-topic loop paced by sleeping; returns publish() durations and step periods (s)."""
    fields = [topic_fields(k) for k in range(50)]
    durations, periods = [], []
    dt = 1.0 / rate_hz
    t0 = last = time.perf_counter()
    for k in range(steps):
        for topic in ("state", "reference", "error", "actuators", "loop"):
            f = dict(fields[k % 50][topic])
            if topic == "state":
                f["pad"] = pad
            a = time.perf_counter()
            bus.publish(topic, k * dt, **f)
            durations.append(time.perf_counter() - a)
        delay = t0 + (k + 1) * dt - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        now = time.perf_counter()
        periods.append(now - last)
        last = now
    return durations, periods


@pytest.mark.timeout(90)
def test_stalled_subscriber_changes_nothing_in_loop_timing(port: int) -> None:
    """publish() costs the same with a subscriber that sleeps 20 ms in its callback.

    State messages carry a 4000-float pad (about 36 kB) so that Zenoh's buffers
    fill within the run and the reliable/BLOCK publisher thread really is
    held back (the bus then drops, counted). Bounds are generous: a publish()
    that waited on the network even once would take >= 20 ms.
    """
    pad = [0.123456789] * 4000
    steps, rate = 800, 400.0  # 2 s per case

    def run_case(stalled: bool) -> tuple[list[float], list[float], Any, int]:
        hub = open_session(TelemetryConfig.loopback(port, listen=True))
        received = [0]

        def slow(_s: zenoh.Sample) -> None:
            received[0] += 1
            time.sleep(0.02)

        sub = hub.declare_subscriber(schema.subscription_key(), slow) if stalled else None
        bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=False, queue_size=256))
        try:
            assert wait_until(lambda: bool(bus.session.info.peers_zid()))
            if stalled:
                assert wait_subscribed(bus.session, schema.key("tri-1", "state"))
            d, p = _paced_loop(bus, steps, rate, pad)
            time.sleep(0.2)
            stats = bus.stats()
        finally:
            if sub is not None:
                sub.undeclare()
            bus.close(timeout_s=1.0)
            hub.close()
        return d, p, stats, received[0]

    d_free, p_free, st_free, _ = run_case(stalled=False)
    d_stall, p_stall, st_stall, n_rx = run_case(stalled=True)
    sent_total = steps * 4 + int(steps / rate * 10)
    # The stall was real: the subscriber saw a small part, the bus had to drop.
    assert n_rx < sent_total / 5
    assert st_stall.dropped > 0 and st_free.dropped == 0
    # ... and the loop did not notice.
    p99_free, p99_stall = np.percentile(d_free, 99), np.percentile(d_stall, 99)
    assert max(d_stall) < 0.010, f"a publish() call took {max(d_stall) * 1e3:.1f} ms"
    assert p99_stall < max(5 * p99_free, 500e-6), (p99_free, p99_stall)
    assert abs(np.mean(p_stall) - np.mean(p_free)) < 0.1 / rate  # same loop period within 10 %


def test_recorder_reports_exact_gaps_when_messages_are_dropped_on_purpose(
    port: int, tmp_path: Path
) -> None:
    """A raw publisher skips chosen sequence numbers; the recorder names exactly those."""
    path = tmp_path / "gaps.mcap"
    rec = Recorder(path, TelemetryConfig.loopback(port, listen=True)).start()
    pub_sess = open_session(TelemetryConfig.loopback(port, listen=False))
    skip = {"state": {17, 18, 19, 500, 1998}, "loop": {0, 1, 2, 3, 4, 50}, "error": set()}
    n = {"state": 2000, "loop": 100, "error": 300}
    pubs = {
        t: pub_sess.declare_publisher(
            schema.key("tri-9", t),
            encoding=zenoh.Encoding(schema.ENCODING),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        for t in n
    }
    try:
        assert wait_subscribed(pub_sess, schema.key("tri-9", "state"))
        for topic, count in n.items():
            f = topic_fields(1)[topic]
            for seq in range(count):
                if seq not in skip[topic]:
                    pubs[topic].put(
                        schema.encode(schema.make_payload(seq, seq * 0.002, time.time(), f))
                    )
        expected_total = sum(n[t] - len(skip[t]) for t in n)
        assert wait_until(lambda: rec.snapshot().gaps.total >= expected_total)
    finally:
        for p in pubs.values():
            p.undeclare()
        pub_sess.close()
        summary = rec.stop(design_wait_s=0.1)
    tracks = summary.gaps.tracks
    assert tracks[("tri-9", "state")].gaps == [(17, 19), (500, 500), (1998, 1998)]
    assert tracks[("tri-9", "state")].count == 1995 and tracks[("tri-9", "state")].last == 1999
    # Losing the first messages is not a gap (the stream starts at seq 5); 50 is.
    assert tracks[("tri-9", "loop")].first == 5 and tracks[("tri-9", "loop")].gaps == [(50, 50)]
    assert tracks[("tri-9", "error")].gaps == [] and tracks[("tri-9", "error")].count == 300
    assert (
        "gaps: 5 missing: 17-19, 500, 1998" in summary.report()
        and "gaps: 1 missing: 50" in summary.report()
    )
    # The file holds the same (recomputed from it, not from the recorder's counters).
    back = read_mcap(path)
    assert back.gaps.tracks[("tri-9", "state")].gaps == [(17, 19), (500, 500), (1998, 1998)]
    assert back.gaps.total == summary.gaps.total


@pytest.mark.timeout(90)
def test_two_vehicles_on_one_network_seen_apart_by_monitor_and_recorder(
    port: int, tmp_path: Path
) -> None:
    """Two publishers (standing in for two companions) share one network with a recorder and a monitor."""
    path = tmp_path / "two.mcap"
    hub_cfg = TelemetryConfig(
        hub_endpoint=f"tcp/127.0.0.1:{port}"
    )  # default election: first listens
    rec = Recorder(path, hub_cfg).start()
    buses = {vid: TelemetryBus(vid, hub_cfg) for vid in ("tri-1", "quad-2")}
    buses["tri-1"].serve_design({"vehicle": "trirotor", "mode": "ffb"})
    buses["quad-2"].serve_design({"vehicle": "quadrotor", "mode": "fb"})
    out = io.StringIO()
    monitor = threading.Thread(
        target=run_monitor, args=(hub_cfg,), kwargs=dict(duration_s=3.0, once=True, out=out)
    )
    steps = 300
    try:
        for b in buses.values():
            assert wait_until(lambda b=b: bool(b.session.info.peers_zid()))
        monitor.start()
        time.sleep(0.8)
        for k in range(steps):
            for i, (vid, b) in enumerate(buses.items()):
                f = topic_fields(k + 1000 * i)
                for topic in ("state", "error", "actuators", "loop"):
                    b.publish(topic, k * 0.005, **f[topic])
            time.sleep(0.002)
        monitor.join(10)
        per_vehicle = steps * 3 + 15  # loop at 10 Hz over 1.5 s of plant time
        assert wait_until(lambda: rec.snapshot().gaps.total >= 2 * per_vehicle)
    finally:
        for b in buses.values():
            b.close()
        summary = rec.stop()
    counts = summary.counts()
    for vid in ("tri-1", "quad-2"):
        assert (
            counts[(vid, "state")] == steps
            and counts[(vid, "error")] == steps
            and counts[(vid, "loop")] == 15
        )
    assert summary.gaps.total_missing == 0
    assert summary.designs == {
        "tri-1": {"vehicle": "trirotor", "mode": "ffb"},
        "quad-2": {"vehicle": "quadrotor", "mode": "fb"},
    }
    back = read_mcap(path)
    assert back.vehicles() == ["quad-2", "tri-1"]
    # Keyed apart: each vehicle's stream carries only its own values.
    assert back.of("tri-1", "actuators")[-1]["command"][3] == float(steps - 1)
    assert back.of("quad-2", "actuators")[-1]["command"][3] == float(steps - 1 + 1000)
    text = out.getvalue()
    assert "2 vehicle(s)" in text and "vehicle tri-1" in text and "vehicle quad-2" in text
    quad_block = text[text.index("vehicle quad-2") : text.index("vehicle tri-1")]
    assert "V4 " in quad_block and "fb" not in quad_block.split("\n")[0]


def test_monitor_cli_once_prints_snapshot(port: int, capsys: pytest.CaptureFixture[str]) -> None:
    from companion.cli import main

    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=True))
    stop = threading.Event()
    th = _feed(bus, stop)
    try:
        rc = main(
            ["monitor", "--once", "--duration", "1.5", "--zenoh-endpoint", f"tcp/127.0.0.1:{port}"]
        )
    finally:
        stop.set()
        th.join()
        bus.close()
    text = capsys.readouterr().out
    assert rc == 0
    assert "1 vehicle(s)" in text and "vehicle tri-1" in text and "error e=r-y   roll +" in text
    assert "\x1b[" not in text  # --once: plain text


def test_random_order_of_topics_still_round_trips(port: int) -> None:
    """Topics interleaved at random keep their own sequence numbers."""
    hub = open_session(TelemetryConfig.loopback(port, listen=True))
    seqs: dict[str, list[int]] = {t: [] for t in schema.TOPICS}
    sub = hub.declare_subscriber(
        schema.subscription_key("r-1"),
        lambda s: seqs[schema.parse_key(str(s.key_expr))[1]].append(
            schema.decode(s.payload.to_bytes())["seq"]
        ),
    )
    bus = TelemetryBus("r-1", TelemetryConfig.loopback(port, listen=False, rates_hz={"loop": None}))
    rng = random.Random(5)
    sent = {t: 0 for t in schema.TOPICS}
    try:
        assert wait_subscribed(bus.session, schema.key("r-1", "state"))
        for k in range(600):
            topic = rng.choice(sorted(schema.TOPICS))
            bus.publish(topic, k * 0.001, **topic_fields(k)[topic])
            sent[topic] += 1
        assert wait_until(lambda: sum(map(len, seqs.values())) >= 600)
    finally:
        bus.close()
        sub.undeclare()
        hub.close()
    for t in schema.TOPICS:
        assert seqs[t] == list(range(sent[t]))


def _feed(bus: TelemetryBus, stop: threading.Event, topic: str = "error") -> threading.Thread:
    def run() -> None:
        k = 0
        while not stop.is_set():
            bus.publish(topic, k * 0.01, **topic_fields(k)[topic])
            k += 1
            time.sleep(0.01)

    th = threading.Thread(target=run)
    th.start()
    return th


def test_zenoh_config_file_is_used_as_given(port: int, tmp_path: Path) -> None:
    """--zenoh-config FILE: a standard JSON5 file (here: peer listening on a free loopback port)."""
    cfg_file = tmp_path / "peer.json5"
    cfg_file.write_text(
        f"// test peer\n{{ mode: 'peer', listen: {{ endpoints: ['tcp/127.0.0.1:{port}'] }},\n"
        "  scouting: { multicast: { enabled: false } } }\n"
    )
    got: list[str] = []
    bus = TelemetryBus("file-1", TelemetryConfig(zenoh_config_file=str(cfg_file)))
    other = open_session(TelemetryConfig.loopback(port, listen=False))
    sub = other.declare_subscriber("ffb/file-1/*", lambda s: got.append(str(s.key_expr)))
    try:
        assert wait_subscribed(bus.session, schema.key("file-1", "events"))
        bus.publish("events", 0.0, kind="link_restored", detail="", count=1)
        assert wait_until(lambda: got == ["ffb/file-1/events"])
    finally:
        sub.undeclare()
        other.close()
        bus.close()


def test_documented_example_config_keeps_multicast_off() -> None:
    import json

    doc = (Path(__file__).resolve().parents[2] / "docs" / "telemetry.md").read_text()
    block = re.search(r"```json5\n(.*?)```", doc, re.S)
    assert block is not None
    cfg = zenoh.Config.from_json5(block.group(1))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("mode")) == "client"
    assert all(ep.startswith("tcp/") for ep in json.loads(cfg.get_json("connect/endpoints")))


def test_record_cli_writes_and_reports(
    port: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from companion.cli import main

    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=True))
    stop = threading.Event()
    th = _feed(bus, stop)
    out = tmp_path / "cli.mcap"
    try:
        rc = main(
            [
                "record",
                "--out",
                str(out),
                "--duration",
                "1.0",
                "--vehicle",
                "tri-1",
                "--zenoh-endpoint",
                f"tcp/127.0.0.1:{port}",
            ]
        )
    finally:
        stop.set()
        th.join()
        bus.close()
    text = capsys.readouterr().out
    assert rc == 0
    back = read_mcap(out)
    n = back.gaps.tracks[("tri-1", "error")].count
    assert n >= 20 and back.gaps.total_missing == 0
    assert re.search(rf"\n  error +{n} messages  seq \d+\.\.\d+  gaps: none\n", text), text


def test_record_cli_split_by_duration_gives_readable_parts_and_loses_nothing(
    port: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--split-duration 1.5 over 4 s: 3 parts, each a complete file; sequences continue across cuts."""
    from companion.cli import main

    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=True))
    bus.serve_design({"vehicle": "trirotor"})
    stop = threading.Event()
    th = _feed(bus, stop)
    out = tmp_path / "split.mcap"
    try:
        rc = main(
            ["record", "--out", str(out), "--duration", "4.0", "--split-duration", "1.5"]
            + ["--vehicle", "tri-1", "--zenoh-endpoint", f"tcp/127.0.0.1:{port}"]
        )
    finally:
        stop.set()
        th.join()
        bus.close()
    assert rc == 0
    parts = sorted(tmp_path.glob("split-*.mcap"))
    assert [p.name for p in parts] == ["split-0001.mcap", "split-0002.mcap", "split-0003.mcap"]
    assert not out.exists()
    seqs = []
    for p in parts:
        back = read_mcap(p)  # each part on its own
        assert not back.truncated and back.designs == {"tri-1": {"vehicle": "trirotor"}}, p
        track = back.gaps.tracks[("tri-1", "error")]
        assert track.count > 0 and back.gaps.total_missing == 0, p
        seqs.append([m.payload["seq"] for m in back.messages if m.topic == "error"])
    for before, after in zip(seqs, seqs[1:]):
        assert after[0] == before[-1] + 1  # no message lost or repeated at a cut
    assert "and 2 more parts" in capsys.readouterr().out


def test_record_split_options_refuse_bad_values(tmp_path: Path) -> None:
    from companion.commands.telemetry import byte_size

    assert byte_size("500M") == 500 << 20 and byte_size("4096") == 4096
    for bad in ("0", "-1k", "lots"):
        with pytest.raises(argparse.ArgumentTypeError):
            byte_size(bad)
    with pytest.raises(ValueError, match="split_duration_s must be positive"):
        Recorder(tmp_path / "x.mcap", split_duration_s=0.0)


def test_monitor_live_mode_redraws_with_ansi(port: int) -> None:
    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=True))
    stop = threading.Event()
    th = _feed(bus, stop)
    out = io.StringIO()
    try:
        run_monitor(
            TelemetryConfig.loopback(port, listen=False), duration_s=1.2, refresh_s=0.2, out=out
        )
    finally:
        stop.set()
        th.join()
        bus.close()
    frames = out.getvalue().split("\x1b[H\x1b[2J")
    assert frames[0] == "" and 4 <= len(frames) - 1 <= 7
    assert "vehicle tri-1" in frames[-1]


def test_record_cli_killed_mid_run_leaves_readable_file(port: int, tmp_path: Path) -> None:
    """SIGKILL an `ffb record` process: the file reads back up to its last complete chunk."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "killed.mcap"
    bus = TelemetryBus("tri-1", TelemetryConfig.loopback(port, listen=True))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "record",
            "--out",
            str(out),
            "--zenoh-endpoint",
            f"tcp/127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
    )
    try:
        assert wait_subscribed(bus.session, schema.key("tri-1", "state"), 20)
        k = 0
        # Publish until at least 4 chunks (128 kB each) are on disk.
        while (not out.exists() or out.stat().st_size < 4 * 128 * 1024) and k < 200_000:
            for _ in range(50):
                bus.publish("state", k * 0.002, **topic_fields(k)["state"])
                k += 1
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        bus.close()
    rec = read_mcap(out)
    assert rec.truncated
    seqs = [m.payload["seq"] for m in rec.messages]
    assert len(seqs) > 1000
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # gap-free prefix
    assert all(schema.validate("state", m.payload) == [] for m in rec.messages)


def slowed_recorder(path: Path, port: int, per_message_s: float) -> Recorder:
    """A listening recorder whose every write takes ``per_message_s`` longer (a slow disk)."""
    rec = Recorder(path, TelemetryConfig.loopback(port, listen=True))
    write = rec._write

    def slow_write(*args: Any, **kwargs: Any) -> None:
        time.sleep(per_message_s)
        write(*args, **kwargs)

    rec._write = slow_write  # type: ignore[method-assign]
    return rec.start()


def test_close_returns_once_a_slow_recorder_has_every_message(port: int, tmp_path: Path) -> None:
    """Closing right after the last publish loses nothing: close waits for the recorder's answer.

    The recorder needs about 1.5 s for the 3000 messages, long after the bus
    has put the last one to Zenoh; without the barrier the tail is still in
    flight (or dropped by the closing session) when close returns (measured:
    2746 of 3000 recorded).
    """
    rec = slowed_recorder(tmp_path / "slow.mcap", port, 0.0005)
    bus = TelemetryBus("tri-5", TelemetryConfig.loopback(port, listen=False))
    try:
        assert wait_subscribed(bus.session, schema.key("tri-5", "state"))
        f = topic_fields(1)["state"]
        for k in range(3000):
            bus.publish("state", k * 0.002, **f)
        bus.close(timeout_s=30)
        track = rec.snapshot().gaps.tracks[("tri-5", "state")]
        assert (track.count, track.first, track.last, track.gaps) == (3000, 0, 2999, [])
    finally:
        bus.close()
        rec.stop(design_wait_s=0.1)


def test_close_warns_when_a_recorder_does_not_confirm_in_time(
    port: int, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The bus closes on time and names the recorder's answer: it has not all yet (or,
    on a loaded machine, the answer came too late: Zenoh's Timeout)."""
    rec = slowed_recorder(tmp_path / "stalled.mcap", port, 0.05)
    bus = TelemetryBus("tri-6", TelemetryConfig.loopback(port, listen=False))
    try:
        assert wait_subscribed(bus.session, schema.key("tri-6", "state"))
        f = topic_fields(1)["state"]
        for k in range(200):  # about 10 s of the recorder's time
            bus.publish("state", k * 0.002, **f)
        t0 = time.monotonic()
        with caplog.at_level("WARNING", logger="companion.telemetry.bus"):
            bus.close(timeout_s=0.5)
        assert time.monotonic() - t0 < 5.0  # not the 10 s the recorder needs
        assert "a recorder did not confirm within 0.5 s (" in caplog.text
        assert "messages, not all)" in caplog.text or "(Timeout)" in caplog.text
        assert rec.snapshot().gaps.total < 200
    finally:
        bus.close()
        rec.stop(design_wait_s=0.1)


class _Unseekable(io.RawIOBase):
    """A file read as a stream (a pipe, a socket): MCAP readers must do without the summary."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "rb")  # noqa: SIM115 - closed in close()

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, b: Any) -> int:
        return self._f.readinto(b)

    def close(self) -> None:
        self._f.close()
        super().close()


def test_record_cli_sigkilled_loses_at_most_its_last_chunk_interval(
    port: int, tmp_path: Path
) -> None:
    """SIGKILL `ffb record` while a slow stream (state at 20 Hz, 128 kB would take seconds
    to fill a chunk) goes on: the file reads without its summary - with the recorder's
    reader and with the mcap library's own non-seeking reader - as a gap-free prefix that
    ends less than 1 s (the 0.5 s chunk interval plus writing) before the kill."""
    import os
    import signal
    import subprocess
    import sys

    from mcap.exceptions import EndOfFile
    from mcap.reader import make_reader

    out = tmp_path / "killed-slow.mcap"
    bus = TelemetryBus("tri-9", TelemetryConfig.loopback(port, listen=True))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "record", "--out", str(out),
         "--zenoh-endpoint", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        assert wait_subscribed(bus.session, schema.key("tri-9", "state"), 20)
        fields = topic_fields(1)["state"]
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 3.0:
            bus.publish("state", k * 0.05, **fields)
            k += 1
            time.sleep(0.05)
        killed_at = time.time()
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        bus.close(timeout_s=0.5)
    rec = read_mcap(out)
    assert rec.truncated  # no summary: the recorder never finished the file
    seqs = [m.payload["seq"] for m in rec.messages]
    assert seqs and seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # gap-free prefix
    newest = max(m.payload["wall"] for m in rec.messages)
    assert killed_at - newest < 1.0, f"{killed_at - newest:.2f} s of messages lost"
    stream = io.BufferedReader(_Unseekable(out))
    seen = []
    try:
        for _schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.topic == schema.key("tri-9", "state"):
                seen.append(message.sequence)
    except EndOfFile:  # the cut end of the file; everything before it was read
        pass
    finally:
        stream.close()
    assert seen == seqs


def test_close_keeps_waiting_while_the_recorder_catches_up(port: int, tmp_path: Path) -> None:
    """A recorder 7 s behind at close (1 ms per message, 7,000 messages), longer than the
    barrier's stall limit (STALL_S, 5 s): the flush query reaches it behind the data, and
    the default close (as ffb companion's) waits for it to have all."""
    from companion.telemetry.bus import STALL_S

    n = 7000
    rec = slowed_recorder(tmp_path / "behind.mcap", port, 0.001)
    bus = TelemetryBus("tri-7", TelemetryConfig.loopback(port, listen=False, queue_size=n))
    try:
        assert wait_subscribed(bus.session, schema.key("tri-7", "state"))
        f = topic_fields(1)["state"]
        for k in range(n):
            bus.publish("state", k * 0.002, **f)
        t0 = time.monotonic()
        bus.close()
        took = time.monotonic() - t0
        track = rec.snapshot().gaps.tracks[("tri-7", "state")]
        assert (track.count, track.first, track.last, track.gaps) == (n, 0, n - 1, [])
        assert took > STALL_S  # longer than the stall limit: waited, not given up
    finally:
        bus.close()
        rec.stop(design_wait_s=0.1)


def test_record_cli_sigterm_finishes_the_file(port: int, tmp_path: Path) -> None:
    """SIGTERM (as a service manager stops it): `ffb record` writes the summary, exit 0."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "term.mcap"
    bus = TelemetryBus("tri-8", TelemetryConfig.loopback(port, listen=True))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "record", "--out", str(out),
         "--zenoh-endpoint", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        assert wait_subscribed(bus.session, schema.key("tri-8", "state"), 20)
        fields = topic_fields(1)["state"]
        for k in range(200):
            bus.publish("state", k * 0.004, **fields)
            time.sleep(0.004)
        bus.close()  # every message is recorded before the recorder is stopped
        proc.send_signal(signal.SIGTERM)
        report, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        bus.close()
    assert proc.returncode == 0, report
    back = read_mcap(out)
    assert not back.truncated
    tr = back.gaps.tracks[("tri-8", "state")]
    assert (tr.count, tr.first, tr.last, tr.gaps) == (200, 0, 199, []), report
    assert re.search(r"\n  state +200 messages  seq 0\.\.199  gaps: none\n", report), report
