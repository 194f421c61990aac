"""The ArduPilot Lua route at 250 Hz inside the real ArduCopter SITL: rates, applied/sent, command age.

Prints numbers; asserts nothing. Needs ``FFB_FIRMWARE_DIR`` (the folder holding
``arducopter-sitl/``). Usage::

    FFB_FIRMWARE_DIR=... python bench/bench_ardupilot_route.py [--seconds 10] [--rate 250]

One ArduCopter 4.6.3 (``--model quad``, ``-I 2``, serial0 ``udpclient:127.0.0.1:14752``)
with the script and ``.parm`` of ``ffb export ardupilot-lua --vehicle quadrotor``;
a ground station (system 255) arms it. Then SET_ACTUATOR_CONTROL_TARGET from 1/191
at ``--rate`` Hz (the companion's message and ids), each command carrying a unique
PWM pair on channels 1 and 2 so that its arrival in SERVO_OUTPUT_RAW can be
recognised. Printed:

* streams: ATTITUDE, LOCAL_POSITION_NED and SERVO_OUTPUT_RAW before any request and
  when each is asked at the loop rate (SET_MESSAGE_INTERVAL), disarmed and armed;
* the script's update rate, commands accepted per command sent, updates that found
  its queue (10 messages) full, from its NAMED_VALUE_FLOAT counters;
* commands seen in SERVO_OUTPUT_RAW per command sent, and the age of the applied
  command (from sending it to its first SERVO_OUTPUT_RAW, which includes up to one
  stream interval): p50/p99;
* whether the vehicle stayed armed (``DISARM_DELAY 0``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.cli import main as ffb  # noqa: E402
from tests.utils.arducopter import ArduCopterSitl, GroundLink, M  # noqa: E402
from tests.utils.firmware import arducopter_dir  # noqa: E402

PORT = 14752
STREAMS = {
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "SERVO_OUTPUT_RAW": M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
}


def _rates(gcs: GroundLink, window_s: float) -> str:
    return ", ".join(f"{n} {gcs.rate_hz(n, window_s):.0f} Hz" for n in STREAMS)


def _pwm_pair(k: int) -> tuple[int, int]:
    """Command k's unique PWM pair on channels 1 and 2 (1000..1999 each)."""
    return 1000 + k % 1000, 1000 + (k // 1000) % 1000


def _controls(k: int) -> list[float]:
    a, b = _pwm_pair(k)
    # normalised [-1, 1] -> 1000..2000 us: (pwm - 1500) / 500 is exact in float32
    return [(a - 1500) / 500.0, (b - 1500) / 500.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


def _named(gcs: GroundLink, name: str) -> list[tuple[float, float]]:
    return [(t, m.value) for t, m in gcs.seen.get("NAMED_VALUE_FLOAT", []) if m.name == name]


def run(seconds: float, rate_hz: float, arm: bool = True) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_ardupilot_route_"))
    out = tmp / "export"
    ffb(["export", "ardupilot-lua", "--vehicle", "quadrotor", "--out", f"{out}/"])
    sitl = ArduCopterSitl(
        tmp / "run",
        PORT,
        defaults=[out / "ffb_actuators.parm"],
        scripts=[out / "ffb_actuators.lua"],
    )
    gcs = GroundLink(PORT)
    sitl.start()
    try:
        if not gcs.wait_text("ffb: actuator script running", 40.0):
            print("the script did not start:", [t for _, t in gcs.texts])
            return
        gcs.pump(2.0)
        print(f"before any request (2 s): {_rates(gcs, 2.0)}")
        for name, msg_id in STREAMS.items():
            print(
                f"SET_MESSAGE_INTERVAL {name} {rate_hz:g} Hz -> result {gcs.set_interval(msg_id, rate_hz)}"
            )
        gcs.pump(3.0)
        print(f"asked at {rate_hz:g} Hz, disarmed (3 s): {_rates(gcs, 3.0)}")
        t0 = time.monotonic()
        result = None
        while arm and time.monotonic() - t0 < 60.0:
            result = gcs.arm(True)
            if result == M.MAV_RESULT_ACCEPTED:
                break
            gcs.pump(2.0)
        print(f"armed by the ground station: result {result} after {time.monotonic() - t0:.1f} s")
        gcs.pump(3.0)
        print(f"asked at {rate_hz:g} Hz, armed (3 s): {_rates(gcs, 3.0)}")

        companion = apm.MAVLink(None, 1, 191)
        sent_at: dict[tuple[int, int], float] = {}
        n_sent = 0
        seen_before = len(gcs.seen["SERVO_OUTPUT_RAW"])
        start = time.monotonic()
        period = 1.0 / rate_hz
        late = 0
        while True:
            due = start + n_sent * period
            now = time.monotonic()
            if now - start >= seconds:
                break
            if now >= due:
                if now - due > period:
                    late += 1
                msg = apm.MAVLink_set_actuator_control_target_message(
                    int(now * 1e6), 0, 1, 0, _controls(n_sent)
                )
                gcs.conn.write(msg.pack(companion))
                sent_at[_pwm_pair(n_sent)] = time.monotonic()
                n_sent += 1
            gcs.pump(max(0.0, start + n_sent * period - time.monotonic()))
        end = time.monotonic()
        gcs.pump(2.5)  # the script's next counter reports
        print(
            f"sent {n_sent} commands in {end - start:.2f} s ({n_sent / (end - start):.1f} Hz), {late} late by a period"
        )

        first_seen: dict[tuple[int, int], float] = {}
        for t, m in gcs.seen["SERVO_OUTPUT_RAW"][seen_before:]:
            key = (m.servo1_raw, m.servo2_raw)
            if key in sent_at and key not in first_seen and t <= end + 0.2:
                first_seen[key] = t
        ages = np.array([1e3 * (first_seen[k] - sent_at[k]) for k in first_seen])
        servo_n = sum(1 for t, _ in gcs.seen["SERVO_OUTPUT_RAW"][seen_before:] if start <= t <= end)
        print(f"SERVO_OUTPUT_RAW during the run: {servo_n / (end - start):.1f} Hz")
        print(
            f"commands seen in SERVO_OUTPUT_RAW: {len(first_seen)} of {n_sent} "
            f"({len(first_seen) / max(n_sent, 1):.3f} per command sent)"
        )
        if len(ages):
            print(
                f"age of the applied command at SERVO_OUTPUT_RAW: p50 {np.percentile(ages, 50):.1f} ms, "
                f"p99 {np.percentile(ages, 99):.1f} ms, max {ages.max():.1f} ms"
            )
        upd = [(t, v) for t, v in _named(gcs, "ffb_upd") if t >= start]
        if len(upd) >= 2:
            (ta, ua), (tb, ub) = upd[0], upd[-1]
            print(f"script updates: {(ub - ua) / (tb - ta):.1f} per s (its period asks 500)")
        acc = _named(gcs, "ffb_acc")
        full = _named(gcs, "ffb_full")
        app = _named(gcs, "ffb_app")
        if acc:
            before = max((v for t, v in acc if t < start), default=0.0)
            print(
                f"script accepted {acc[-1][1] - before:.0f} of {n_sent} sent "
                f"({(acc[-1][1] - before) / max(n_sent, 1):.4f} per command sent); "
                f"updates that found the queue full: {full[-1][1]:.0f}; updates that wrote: "
                f"{app[-1][1]:.0f}"
            )
        for name in ("ffb_most", "ffb_qage"):
            print(
                f"{name} per report during the run:",
                [v for t, v in _named(gcs, name) if start <= t <= end + 1.5],
            )
        hb = [m for _, m in gcs.seen["HEARTBEAT"] if m.get_srcComponent() == 1][-1]
        print(f"armed at the end: {bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)}")
        print("texts:", [t for at, t in gcs.texts if at >= start])
    finally:
        sitl.stop()
        gcs.close()


def cli() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="length of the 250 Hz run, s")
    p.add_argument("--rate", type=float, default=250.0, help="command and stream rate, Hz")
    p.add_argument(
        "--disarmed",
        action="store_true",
        help="do not arm (the script accepts and counts, writes nothing)",
    )
    args = p.parse_args()
    if arducopter_dir() is None:
        print("set FFB_FIRMWARE_DIR to the folder holding arducopter-sitl/")
        return
    run(args.seconds, args.rate, arm=not args.disarmed)


if __name__ == "__main__":
    cli()
