"""A MAVSDK ground station for the tests: discover an autopilot, ask a rate, measure it, arm.

MAVSDK (the ``mavsdk`` package, v4: the MAVSDK C++ library in this process, no
``mavsdk_server`` child) is given one loopback connection: ``udpin://127.0.0.1:PORT``
(the autopilot sends to that port, as PX4 does to 14540) or ``udpout://127.0.0.1:PORT``
(MAVSDK sends first, to a listening autopilot). It speaks as a ground station
(MAVSDK's own ids, 245/190). :func:`ground_station` destroys the instance on exit, also
on failure.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.telemetry import Telemetry, TelemetryError


@dataclass
class GroundStation:
    """One discovered autopilot and MAVSDK's action and telemetry plugins on it."""

    mavsdk: Any
    system: Any
    action: Any
    telemetry: Any
    discovered_s: float  # from adding the connection to the first autopilot, s

    def attitude_rate(self, rate_hz: float, settle_s: float = 1.0, window_s: float = 2.0) -> dict:
        """``set_rate_attitude_euler(rate_hz)`` (MAVSDK's SET_MESSAGE_INTERVAL of ATTITUDE),
        then the ATTITUDE callbacks over ``window_s`` after ``settle_s``: per wall second
        (``got_hz``) and per second of the autopilot's own clock (``got_hz_autopilot``, from
        the messages' ``time_boot_ms``: what the autopilot's scheduler did, whatever the
        load of this machine did to its real-time pace)."""
        seen: list[tuple[float, int]] = []
        lock = threading.Lock()

        def on_attitude(attitude: Any, _user_data: Any = None) -> None:
            with lock:
                seen.append((time.monotonic(), int(attitude.timestamp_us)))

        handle = self.telemetry.subscribe_attitude_euler(on_attitude)
        try:
            t = time.monotonic()
            try:
                result = self.telemetry.set_rate_attitude_euler(rate_hz).name
            except TelemetryError as exc:
                result = exc.result.name
            ack_s = time.monotonic() - t
            time.sleep(settle_s)
            t0 = time.monotonic()
            time.sleep(window_s)
            t1 = time.monotonic()
        finally:
            self.telemetry.unsubscribe_attitude_euler(handle)
        with lock:
            stamps = [us for t, us in seen if t0 <= t < t1]
        span_s = (stamps[-1] - stamps[0]) / 1e6 if len(stamps) > 1 else 0.0
        return {
            "result": result,
            "ack_s": ack_s,
            "asked_hz": rate_hz,
            "got_hz": len(stamps) / (t1 - t0),
            "got_hz_autopilot": (len(stamps) - 1) / span_s if span_s > 0 else 0.0,
        }

    def arm(self, attempts: int = 1, wait_armed_s: float = 3.0) -> dict:
        """``action.arm()`` (COMMAND_LONG ARM_DISARM) up to ``attempts`` times, 1 s apart;
        the result, the time to the ACK of the last attempt, and whether HEARTBEAT then
        showed the vehicle armed within ``wait_armed_s``."""
        result, ack_s = "", 0.0
        for k in range(attempts):
            t = time.monotonic()
            try:
                result = self.action.arm().name
            except ActionError as exc:
                result = exc.result.name
            ack_s = time.monotonic() - t
            if result == "SUCCESS" or k == attempts - 1:
                break
            time.sleep(1.0)
        end = time.monotonic() + wait_armed_s
        armed = bool(self.telemetry.armed())
        while not armed and time.monotonic() < end:
            time.sleep(0.05)
            armed = bool(self.telemetry.armed())
        return {"result": result, "ack_s": ack_s, "armed": armed}

    def disarm(self) -> str:
        try:
            return self.action.disarm().name
        except ActionError as exc:
            return exc.result.name


@contextmanager
def ground_station(url: str, discover_s: float = 30.0) -> Iterator[GroundStation]:
    """MAVSDK on ``url`` (loopback only), the first autopilot it discovers; destroyed on exit."""
    if "127.0.0.1" not in url:
        raise ValueError(f"loopback only: {url!r}")
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        t = time.monotonic()
        added = mavsdk.add_any_connection(url)
        if added != ConnectionResult.SUCCESS:
            raise RuntimeError(f"MAVSDK could not open {url}: {added}")
        system = mavsdk.first_autopilot(discover_s)
        if system is None:
            raise AssertionError(f"MAVSDK discovered no autopilot on {url} within {discover_s} s")
        found = time.monotonic() - t
        yield GroundStation(mavsdk, system, Action(system), Telemetry(system), found)
    finally:
        mavsdk.destroy()


def check_rate_and_arming(rate: dict, arm: dict, disarm: str, asked_hz: float) -> None:
    """What a ground station must get: the rate asked (per second of the autopilot's clock
    within 5 %, per wall second within 30 %: this machine's load), armed (ACK SUCCESS and
    HEARTBEAT armed), disarmed."""
    assert rate["result"] == "SUCCESS", rate
    assert abs(rate["got_hz_autopilot"] - asked_hz) <= 0.05 * asked_hz, rate
    assert abs(rate["got_hz"] - asked_hz) <= 0.3 * asked_hz, rate
    assert arm["result"] == "SUCCESS" and arm["armed"], arm
    assert disarm == "SUCCESS"
