"""Real autopilot logs (.tlog) replayed into the companion's ``udpin`` port.

The logs are other projects' recordings without a stated licence, so they are
not part of this repository: set ``FFB_TLOG_DIR`` to a directory of ``*.tlog``
files (ArduPilot logs with ATTITUDE) to run these tests; without it they are
skipped. Each log is replayed at ten times its recorded pace for 3 s from the
address the companion pins as the vehicle's, and everything the companion sends
back is read there.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from companion.runtime.config import LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop
from companion.runtime.plant_process import free_udp_port
from companion.trajectories import SquareWaves
from mavlink_defs import load_dialect

D = load_dialect()
TLOG_DIR = os.environ.get("FFB_TLOG_DIR")
LOGS = sorted(Path(TLOG_DIR).glob("*.tlog")) if TLOG_DIR else []
SPEED, WALL_S = 10.0, 3.0

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(60),
    pytest.mark.skipif(not LOGS, reason="set FFB_TLOG_DIR to a directory of .tlog files"),
]


def _replay(path: Path, port: int, sock: socket.socket) -> int:
    log = mavutil.mavlink_connection(str(path), dialect="ffb")
    sent, t0, w0 = 0, None, time.monotonic()
    while time.monotonic() - w0 < WALL_S:
        msg = log.recv_match()
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            continue
        t0 = t0 if t0 is not None else msg._timestamp
        delay = (msg._timestamp - t0) / SPEED - (time.monotonic() - w0)
        if delay > 0:
            time.sleep(min(delay, 0.5))
        sock.sendto(msg.get_msgbuf(), ("127.0.0.1", port))
        sent += 1
    return sent


@pytest.mark.parametrize("path", LOGS, ids=[p.name for p in LOGS])
def test_replayed_log_gives_interval_requests_and_finite_in_range_outputs_or_failsafe(path):
    port = free_udp_port()
    cfg = LoopConfig(vehicle="quadrotor", duration_s=None, first_state_timeout_s=WALL_S + 2)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    link = MavlinkLink(
        LinkConfig(connection=f"udpin:127.0.0.1:{port}", profile="autopilot",
                   output="ardupilot_lua", bench=True)  # bench: outputs whatever the arming
    )  # fmt: skip
    link.open()
    stop = threading.Event()
    loop = Loop(cfg, link, law, SquareWaves(), stop_event=stop)
    result: dict = {}

    def run():
        try:
            result["res"] = loop.run()
        except BaseException as exc:  # a lost link is a LinkError: a defined end, recorded
            result["error"] = exc

    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        sent = _replay(path, port, vehicle)
    finally:
        stop.set()
        th.join(20)
        link.close()
    parser = D.MAVLink(None, 0, 0)
    vehicle.setblocking(False)
    got: list = []
    while True:
        try:
            got += parser.parse_buffer(vehicle.recv(65535)) or []
        except BlockingIOError:
            break
    vehicle.close()
    intervals = [m for m in got if m.get_type() == "COMMAND_LONG" and m.command == 511]
    outputs = [m for m in got if m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"]
    assert sent > 0 and intervals, f"{sent} messages replayed, no SET_MESSAGE_INTERVAL back"
    assert {int(m.param1) for m in intervals} >= {30, 32}
    commands = [m for m in outputs if not all(math.isnan(v) for v in m.controls)]  # not the release
    for m in commands:
        assert all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in m.controls[:4]), m.controls
    if "res" in result and result["res"].summary["loop"]["steps"] == 0:
        # stopped while waiting for the (replayed, so silent) vehicle to answer REQUEST_MESSAGE:
        # only the safe output (0 V) was streamed meanwhile
        assert result["res"].summary["ended"] == "signal"
        assert all(v == 0.0 for m in commands for v in m.controls[:4])
    elif "res" in result:
        res = result["res"]
        assert commands or res.summary["failsafe_events"] > 0
    else:
        assert "no state" in str(result["error"])  # the log had no usable attitude: a clear stop
