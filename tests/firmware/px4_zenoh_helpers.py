"""Helpers of the PX4 Zenoh route's real-firmware tests: a ground station and a spy session.

* :class:`GroundStation`: pymavlink on PX4's ground-station link (``udpin:127.0.0.1:14550``,
  system 255), read in a thread: PX4's newest HEARTBEAT (mode), SERVO_OUTPUT_RAW,
  COMMAND_ACKs; arms and switches modes as a ground station would.
* :func:`gcs`: a module-scoped fixture of a :class:`GroundStation` that has heard PX4 and
  asked for SERVO_OUTPUT_RAW at 50 Hz (the test module provides the ``px4`` fixture it
  needs; ``tests/firmware/conftest.py`` makes it available).
* :class:`Spy`: a Zenoh client of the companion's router that records every sample
  published on ``fmu/in/**`` (what the companion sends PX4), with arrival times.
* :func:`write_bridge_files`: PX4's Zenoh bridge files (``zenoh/pub.csv``, ``sub.csv``)
  written without starting the bridge, with or without the reliable-publisher fix.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest
import zenoh

from tests.utils.px4_sih import RELIABLE_FIX_PARAM, Px4Process

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

_M = mavutil.mavlink
#: PX4 custom_mode main modes (HEARTBEAT.custom_mode bits 16-23) and AUTO sub modes (24-31).
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO = 4
PX4_SUB_LOITER = 3


def main_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 16) & 0xFF


def sub_mode(custom_mode: int) -> int:
    return (int(custom_mode) >> 24) & 0xFF


class GroundStation:
    """A ground station on PX4's 14550 link; see the module docstring. It keeps only what
    system 1 (PX4 instance 0) sends: PX4 sends that link to 14550 from every instance, so
    another PX4 on the machine reaches the same port."""

    def __init__(self, address: str = "udpin:127.0.0.1:14550") -> None:
        self.conn = mavutil.mavlink_connection(address, source_system=255, source_component=190)
        self.lock = threading.Lock()
        self.heartbeats: deque[tuple[float, int, int]] = deque(maxlen=10_000)  # t, base, custom
        self.servo: deque[tuple[float, list[int]]] = deque(maxlen=20_000)
        self.acks: deque[tuple[float, int, int]] = deque(maxlen=1000)
        self.texts: deque[str] = deque(maxlen=200)
        self._stop = threading.Event()
        self._last_hb_sent = 0.0
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if now - self._last_hb_sent > 0.5:
                self._last_hb_sent = now
                try:
                    self.conn.mav.heartbeat_send(_M.MAV_TYPE_GCS, _M.MAV_AUTOPILOT_INVALID, 0, 0, 4)
                except OSError:
                    pass  # nothing heard yet on udpin
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except Exception:  # a bad datagram must not end the ground station
                continue
            if m is None:
                continue
            if m.get_srcSystem() != 1:  # every PX4 instance sends its ground link to 14550
                continue
            t = time.monotonic()
            kind = m.get_type()
            with self.lock:
                if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.heartbeats.append((t, int(m.base_mode), int(m.custom_mode)))
                elif kind == "SERVO_OUTPUT_RAW":
                    self.servo.append((t, [getattr(m, f"servo{i}_raw") for i in range(1, 9)]))
                elif kind == "COMMAND_ACK":
                    self.acks.append((t, int(m.command), int(m.result)))
                elif kind == "STATUSTEXT":
                    self.texts.append(str(m.text))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()

    # -- state ------------------------------------------------------------------------------
    def wait_heard(self, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if self.heartbeats:
                    return
            time.sleep(0.05)
        raise AssertionError("no HEARTBEAT from PX4 on 14550")

    @property
    def armed(self) -> bool:
        with self.lock:
            return bool(self.heartbeats) and bool(
                self.heartbeats[-1][1] & _M.MAV_MODE_FLAG_SAFETY_ARMED
            )

    @property
    def custom_mode(self) -> int:
        with self.lock:
            return self.heartbeats[-1][2] if self.heartbeats else 0

    def in_offboard(self) -> bool:
        return main_mode(self.custom_mode) == PX4_MAIN_OFFBOARD

    def servo_after(self, t: float) -> list[tuple[float, list[int]]]:
        with self.lock:
            return [s for s in self.servo if s[0] >= t]

    def mode_changes_after(self, t: float) -> list[tuple[float, int, int]]:
        """``(time, main mode, sub mode)`` whenever the mode changed after ``t``."""
        out: list[tuple[float, int, int]] = []
        with self.lock:
            hbs = list(self.heartbeats)
        last = None
        for ht, _base, custom in hbs:
            mode = (main_mode(custom), sub_mode(custom))
            if mode != last and ht >= t:
                out.append((ht, *mode))
            last = mode
        return out

    # -- commands ---------------------------------------------------------------------------
    def command(self, command: int, *params: float, timeout: float = 3.0) -> int | None:
        """COMMAND_LONG to PX4; its ack's result (None: no ack)."""
        p = list(params) + [0.0] * (7 - len(params))
        start = time.monotonic()
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        end = start + timeout
        while time.monotonic() < end:
            with self.lock:
                for t, cmd, result in self.acks:
                    if t >= start and cmd == command:
                        return result
            time.sleep(0.02)
        return None

    def request_servo_outputs(self, rate_hz: float = 50.0) -> None:
        """SERVO_OUTPUT_RAW at ``rate_hz`` (PX4 sends one when its outputs update)."""
        for _ in range(5):
            if self.command(_M.MAV_CMD_SET_MESSAGE_INTERVAL, 36, 1e6 / rate_hz) == 0:
                return
        raise AssertionError("PX4 refused SET_MESSAGE_INTERVAL SERVO_OUTPUT_RAW")

    def arm(self, timeout: float = 30.0) -> None:
        """Arm, retrying while PX4's preflight checks still fail (estimator settling)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.command(_M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == _M.MAV_RESULT_ACCEPTED:
                return
            time.sleep(1.0)
        raise AssertionError(f"PX4 refused to arm: {list(self.texts)[-5:]}")

    def disarm(self) -> None:
        """Disarm (forced: PX4 may think it flies), so the next test starts on the ground."""
        result = self.command(_M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        try:
            self.wait(lambda: not self.armed, 5.0, "disarmed")
        except AssertionError:
            raise AssertionError(
                f"PX4 did not disarm (ack {result}): {list(self.texts)[-4:]}"
            ) from None

    def offboard(self) -> int | None:
        """DO_SET_MODE custom main mode 6 (OFFBOARD); the ack result."""
        return self.command(_M.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_OFFBOARD)

    def wait(self, predicate, timeout: float, what: str) -> float:
        """Wait until ``predicate()``; the time it became true."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return time.monotonic()
            time.sleep(0.01)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@contextmanager
def heard_ground_station() -> Iterator[GroundStation]:
    """A :class:`GroundStation` that heard PX4 and asked for SERVO_OUTPUT_RAW at 50 Hz;
    closed at the end."""
    g = GroundStation()
    try:
        g.wait_heard()
        g.request_servo_outputs(50)
        yield g
    finally:
        g.close()


@pytest.fixture(scope="module")
def gcs(px4):
    """A :class:`GroundStation` that heard PX4 (after the module's ``px4`` fixture)."""
    with heard_ground_station() as g:
        yield g


@dataclass
class Sample:
    t: float
    topic: str
    payload: bytes


class Spy:
    """A Zenoh client of the router at ``endpoint`` recording ``*/fmu/in/**``."""

    def __init__(self, endpoint: str = "tcp/127.0.0.1:7447", key: str = "*/fmu/in/**") -> None:
        conf = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.lock = threading.Lock()
        self.samples: list[Sample] = []
        self._sub = self.session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).split("/")[3]  # <domain>/fmu/in/<topic>/...
        with self.lock:
            self.samples.append(Sample(time.monotonic(), topic, sample.payload.to_bytes()))

    def of(self, topic: str, after: float = 0.0, before: float = float("inf")) -> list[Sample]:
        with self.lock:
            return [s for s in self.samples if s.topic == topic and after <= s.t < before]

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def companion_command(endpoint: str, vehicle: str, *extra: str) -> list[str]:
    """``ffb companion --profile autopilot --output px4_zenoh`` serving ``endpoint``."""
    return [
        sys.executable,
        "-m",
        "companion.cli",
        "companion",
        "--profile",
        "autopilot",
        "--output",
        "px4_zenoh",
        "--vehicle",
        vehicle,
        "--no-telemetry",
        "--zenoh-router",
        endpoint,
        *extra,
    ]


def wait_router(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until something listens on ``127.0.0.1:port`` (AssertionError if ``proc`` ends first)."""
    end = time.monotonic() + timeout
    while True:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert proc.poll() is None, "the companion ended before serving the router"
        assert time.monotonic() < end, f"nothing listens on port {port} after {timeout:g} s"
        time.sleep(0.1)


def apply_reliable_fix(px4: Px4Process) -> None:
    """The reliable-publisher fix as a user applies it (``ZENOH_PUB_REL 1``, and
    ``rel=reliable`` replaced by ``rel=best_effort`` in ``zenoh/pub.csv``); it takes effect
    at the bridge's next start."""
    px4.param_set(*RELIABLE_FIX_PARAM)
    pub = px4.rootfs / "zenoh" / "pub.csv"
    pub.write_text(pub.read_text().replace("rel=reliable", "rel=best_effort"))


def write_bridge_files(px4: Px4Process, best_effort: bool = False) -> None:
    """PX4's bridge files, ``zenoh/pub.csv`` and ``sub.csv``, as its first start writes them
    (``px4-zenoh config``, at once: a bridge started and stopped again to get them costs
    about 6 s, its stop waiting out its own timeout without a router) and ``net.txt`` for
    the PX4's router port (written at PX4's start); the bridge stays stopped. With
    ``best_effort``: the reliable-publisher fix (:func:`apply_reliable_fix`)."""
    px4.shell("zenoh", "config")
    folder = px4.rootfs / "zenoh"
    missing = [name for name in ("pub.csv", "sub.csv", "net.txt") if not (folder / name).exists()]
    if missing:
        raise RuntimeError(f"px4-zenoh config wrote no {missing} in {folder}")
    if best_effort:
        apply_reliable_fix(px4)
