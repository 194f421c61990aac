"""Nothing lost: a recorder gets a whole run of >= 10^5 messages at the loop rate, zero gaps.

A synthetic companion (another process, standing in for ``ffb companion``:
same TelemetryBus, same topics) runs 25,000 control steps of plant time
dt = 2 ms (a 500 Hz loop, run 5x faster than real time) and publishes
``state``, ``reference``, ``error``, ``actuators`` at every step and ``loop``
at its default 10 Hz: 100,000 + 500 messages. The recorder (this process)
writes them to MCAP; the test checks the recorder's counts and the file.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.telemetry.config import TelemetryConfig
from companion.telemetry.recorder import Recorder, read_mcap

STEPS = 25_000
DT = 0.002
WALL_RATE = 2500.0  # steps per wall second

_COMPANION = r"""
import json, sys, time
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig
port, steps, dt, wall_rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
bus = TelemetryBus("sim-1", TelemetryConfig.loopback(port, listen=False, queue_size=65536))
deadline = time.monotonic() + 10
while not bus.session.info.peers_zid() and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.5)
ch = ["x", "y", "z", "roll", "pitch", "yaw"]
names = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
t0 = time.perf_counter()
for k in range(steps):
    t = k * dt
    x = [0.001 * k] * 6
    bus.publish("state", t, attitude=x[:3], rates=x[:3], position=x[:3], velocity=x[:3], actuator_state=x)
    bus.publish("reference", t, channels=ch, r=x)
    bus.publish("error", t, channels=ch, e=x, model_match=x)
    bus.publish("actuators", t, names=names, command=x, normalised=x, saturated=[False] * 6, saturated_steps=0)
    bus.publish("loop", t, steps=k, step_us=50.0, period_us=dt * 1e6, jitter_us=1.0, deadline_misses=0,
                rx_messages=3 * k, rx_rejected=0, tx_messages=k, failsafe=False)
    if k % 25 == 24:
        delay = t0 + (k + 1) / wall_rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
bus.close(timeout_s=20)
st = bus.stats()
print(json.dumps({"sent": st.sent, "dropped": st.dropped, "seq": st.seq, "wall_s": time.perf_counter() - t0}), flush=True)
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(120)
def test_recorder_gets_every_message_of_a_long_run(tmp_path: Path) -> None:
    port = free_port()
    path = tmp_path / "long.mcap"
    rec = Recorder(path, TelemetryConfig.loopback(port, listen=True)).start()
    proc = subprocess.Popen(
        [sys.executable, "-c", _COMPANION, str(port), str(STEPS), str(DT), str(WALL_RATE)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        out, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.returncode != 0:  # the recorder's session is not left open past the test
            rec.stop(design_wait_s=0.0)
    pub = json.loads(out.strip().splitlines()[-1])
    expected = {
        "state": STEPS,
        "reference": STEPS,
        "error": STEPS,
        "actuators": STEPS,
        "loop": int(STEPS * DT * 10),
    }
    total = sum(expected.values())
    assert total >= 100_000
    end = time.monotonic() + 20
    while rec.snapshot().gaps.total < total and time.monotonic() < end:
        time.sleep(0.05)
    summary = rec.stop(design_wait_s=0.1)
    assert pub["dropped"] == 0 and pub["sent"] == total, pub
    for topic, n in expected.items():
        tr = summary.gaps.tracks[("sim-1", topic)]
        assert (tr.count, tr.first, tr.last, tr.gaps, tr.out_of_order) == (n, 0, n - 1, [], 0), (
            topic
        )
    assert summary.gaps.total == total and summary.gaps.total_missing == 0 and summary.invalid == 0
    back = read_mcap(path)
    assert not back.truncated
    assert back.gaps.total == total and back.gaps.total_missing == 0
    # Plant time of the last state message: (STEPS - 1) * DT.
    assert back.of("sim-1", "state")[-1]["t"] == pytest.approx((STEPS - 1) * DT)


# ------------------------------------------------------------------ the loaded flush test

LOADED_SECONDS = 10.0
LOOP_HZ = 250.0

_LOOP_COMPANION = r"""
import json, sys, time
from companion.telemetry.bus import TelemetryBus
from companion.telemetry.config import TelemetryConfig
endpoint, seconds, rate = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
bus = TelemetryBus("flush-1", TelemetryConfig(hub_endpoint=endpoint))
probe = bus.session.declare_publisher("ffb/flush-1/state")
deadline = time.monotonic() + 20
while not probe.matching_status.matching and time.monotonic() < deadline:
    time.sleep(0.01)
probe.undeclare()
ch = ["x", "y", "z", "roll", "pitch", "yaw"]
names = ["motor1", "motor2", "motor3", "servo1", "servo2", "servo3"]
steps, dt = int(seconds * rate), 1.0 / rate
t0 = time.perf_counter()
for k in range(steps):
    t = k * dt
    x = [0.001 * k, -0.002 * k, 0.5, 0.25, -0.125, 3.0]
    bus.publish("state", t, attitude=x[:3], rates=x[3:], position=x[:3], velocity=x[3:], actuator_state=x)
    bus.publish("reference", t, channels=ch, r=x)
    bus.publish("error", t, channels=ch, e=x, model_match=x)
    bus.publish("actuators", t, names=names, command=x, normalised=x, saturated=[False] * 6,
                saturated_steps=0)
    bus.publish("loop", t, steps=k, step_us=50.0, period_us=4000.0, jitter_us=1.0,
                deadline_misses=0, rx_messages=3 * k, rx_rejected=0, rx_foreign=0,
                rx_other_target=0, rx_rejected_signing=0, bad_data=0, tx_messages=k,
                failsafe=False)
    if k % 250 == 0:
        bus.publish("vehicle", t, time_usec=int(t * 1e6), commands_accepted=k, commands_rejected=0,
                    commands_clamped=0, packets_malformed=0, failsafe_entries=0, flags=0)
        bus.publish("events", t, kind="saturation", detail=f"step {k}", count=k // 250)
    delay = t0 + (k + 1) * dt - time.perf_counter()
    if delay > 0:
        time.sleep(delay)
late = time.perf_counter() - t0 - seconds
bus.close()  # the default close: what ffb companion and ffb demo do
st = bus.stats()
print(json.dumps({"sent": st.sent, "dropped": st.dropped, "seq": st.seq, "late_s": late}), flush=True)
"""

_HOG = "import time\nend = time.monotonic() + float(__import__('sys').argv[1])\nwhile time.monotonic() < end:\n    pass\n"


def _stop_group(proc: subprocess.Popen[Any], sig: int = signal.SIGKILL) -> None:
    """Signal ``proc``'s process group (it was started in a session of its own)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass


@pytest.mark.timeout(120)
def test_loaded_machine_recorder_has_every_message_of_a_closing_loop(tmp_path: Path) -> None:
    """The loop's topics at its full rate (250 Hz) for 10 s while a CPU hog holds a core:
    the companion closes its bus the moment the run ends, and `ffb record` (another
    process) has every message, counted by sequence number, with no gap."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "loaded.mcap"
    procs: list[subprocess.Popen[Any]] = []
    try:
        record = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "record", "--out", str(path),
             "--zenoh-endpoint", endpoint],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        procs.append(record)
        assert record.stdout is not None
        head = [record.stdout.readline() for _ in range(2)]  # the hub line, then "recording"
        assert any(line.startswith("recording ffb/*/*") for line in head), head
        hog = subprocess.Popen(
            [sys.executable, "-c", _HOG, str(LOADED_SECONDS + 20)], start_new_session=True
        )
        procs.append(hog)
        companion = subprocess.Popen(
            [sys.executable, "-c", _LOOP_COMPANION, endpoint, str(LOADED_SECONDS), str(LOOP_HZ)],
            stdout=subprocess.PIPE, text=True, start_new_session=True,
        )  # fmt: skip
        procs.append(companion)
        out, _ = companion.communicate(timeout=LOADED_SECONDS + 60)
        _stop_group(hog)
        pub = json.loads(out.strip().splitlines()[-1])
        _stop_group(record, signal.SIGINT)  # the recorder stops only after the run ended
        report, _ = record.communicate(timeout=30)
        assert record.returncode == 0, report
    finally:
        for p in procs:
            _stop_group(p)
            p.wait(10)
    steps = int(LOADED_SECONDS * LOOP_HZ)
    expected = {
        "state": steps,
        "reference": steps,
        "error": steps,
        "actuators": steps,
        "loop": int(LOADED_SECONDS * 10),
        "vehicle": steps // 250,
        "events": steps // 250,
    }
    assert {t: n for t, n in pub["seq"].items() if n} == expected
    assert pub["dropped"] == 0 and pub["sent"] == sum(expected.values())
    back = read_mcap(path)
    assert not back.truncated  # SIGINT: the summary is written
    for topic, n in expected.items():
        tr = back.gaps.tracks[("flush-1", topic)]
        assert (tr.count, tr.first, tr.last, tr.gaps, tr.out_of_order) == (n, 0, n - 1, [], 0), (
            topic,
            report,
        )
