"""``ffb companion --output px4_zenoh --check``: what the PX4 Zenoh route would find.

Serves as (or connects to) PX4's Zenoh router, waits for PX4, resolves the
route's keys from its liveliness tokens, measures the rate of every state topic
for a few seconds and sends one harmless command (VehicleCommand
RUN_PREARM_CHECKS) to see its VehicleCommandAck; it never commands an actuator.

PX4's bridge with its default mix of reliable and best-effort publishers loses
most samples of the reliable ones (VehicleStatus, VehicleCommandAck). The check
calls that out when best-effort topics arrive while VehicleStatus or the ack do
not, and prints the fix. With ``--mavlink`` it also asks PX4 for AUTOPILOT_VERSION
over MAVLink, for the firmware version (the Zenoh keys give only the message
definitions' version).
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from companion.runtime.check import CheckReport, run_check
from companion.runtime.config import LinkConfig
from companion.runtime.link import LinkError
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions
from companion.runtime.px4_zenoh_session import ROUTE_TOPICS

#: MAV_CMD_RUN_PREARM_CHECKS: PX4 runs its arming checks and acknowledges; nothing moves.
VEHICLE_CMD_RUN_PREARM_CHECKS = 401
PROBE_LABEL = "RUN_PREARM_CHECKS (ack probe)"

#: PX4's commander publishes VehicleStatus at 2 Hz when nothing changes (measured with the
#: best-effort fix); fewer than this many per second while attitude flows is the problem.
STATUS_MIN_HZ = 1.5

RELIABLE_FIX = (
    "on PX4: `param set ZENOH_PUB_REL 1`, replace rel=reliable by rel=best_effort in "
    "zenoh/pub.csv, then `zenoh stop; zenoh start`"
)


@dataclass
class Px4CheckReport:
    """What the check found (see the module docstring)."""

    router: str = ""
    heard: bool = False
    error: str | None = None
    identity: str = ""
    version: str | None = None
    keys: dict[str, str] = field(default_factory=dict)
    hashes_match: bool = False
    armed: bool | None = None
    mode: str = "unknown"
    rates_hz: dict[str, float] = field(default_factory=dict)
    status_samples: int = 0
    measure_s: float = 0.0
    probe: str = "not sent"
    outputs: list[str] = field(default_factory=list)
    rate_hz: float = 0.0

    @property
    def reliable_problem(self) -> bool:
        """Best-effort topics arrive, VehicleStatus or the command ack do not."""
        flowing = self.rates_hz.get("vehicle_attitude", 0.0) > 0.0
        few = self.status_samples < STATUS_MIN_HZ * self.measure_s
        return flowing and (few or self.probe != "accepted")

    @property
    def verdict(self) -> str:
        if not self.heard:
            return "no PX4 on the router"
        if self.error:
            return f"unusable: {self.error}"
        if self.reliable_problem:
            return (
                "keys found, but PX4's reliable publishers lose samples (VehicleStatus "
                f"{self.status_samples} in {self.measure_s:g} s, ack probe {self.probe}): the route would "
                f"never see arming and mode. Fix: {RELIABLE_FIX}"
            )
        if not self.hashes_match:
            return "usable with --accept-hash-mismatch (PX4's messages differ from the bundled)"
        return "honoured: offboard direct_actuator with ActuatorMotors/ActuatorServos"

    def lines(self) -> list[str]:
        """The report as text lines."""
        out = [f"router: {self.router}"]
        if not self.heard:
            return [*out, "vehicle: no PX4 declared itself on the router"]
        out.append(f"autopilot: {self.identity}")
        out.append(f"version: {self.version or 'unknown (give --mavlink for AUTOPILOT_VERSION)'}")
        for topic, key in self.keys.items():
            out.append(f"key {topic}: {key}")
        if self.armed is not None:
            out.append(f"armed: {'yes' if self.armed else 'no'}")
        out.append(f"mode: {self.mode}")
        for name, rate in self.rates_hz.items():
            out.append(f"topic {name}: {rate:.1f} Hz")
        out.append(f"VehicleStatus samples: {self.status_samples} in {self.measure_s:g} s")
        out.append(f"command {PROBE_LABEL}: {self.probe}")
        out.append(f"route px4_zenoh: {self.verdict}")
        out.append(
            "would send: nothing while disarmed (the vehicle must be armed, or --bench); armed: "
            f"OffboardControlMode (direct_actuator) at {self.rate_hz:g} Hz, and in OFFBOARD "
            f"ActuatorMotors/ActuatorServos at {self.rate_hz:g} Hz ({', '.join(self.outputs)}; "
            "other entries NaN)"
        )
        return out


def run_px4_check(
    link_cfg: LinkConfig,
    options: Px4ZenohOptions,
    connect_timeout_s: float = 10.0,
    measure_s: float = 3.0,
    session: Any = None,
) -> Px4CheckReport:
    """Run the check (see the module docstring); raises ``LinkError`` for an unusable router."""
    link = Px4ZenohLink(link_cfg, options, session)
    report = Px4CheckReport(
        router=options.router,
        rate_hz=link_cfg.stream_rate_hz,
        outputs=[f"{o.actuator} -> {o.px4_group} {o.px4_index}" for o in options.outputs],
    )
    link.open()
    s = link.session
    try:
        start = time.monotonic()
        resolved_at: float | None = None
        status_before = 0
        while True:
            now = time.monotonic()
            try:
                link.poll(0.02)
            except LinkError as exc:
                report.heard, report.error = s.heard, str(exc)
                report.identity = s.describe()
                return report
            if resolved_at is None and s.identified:
                resolved_at = now
                status_before = s.status_samples
                s.tracker.submit(VEHICLE_CMD_RUN_PREARM_CHECKS, (), PROBE_LABEL, now)
            if resolved_at is None and now - start > connect_timeout_s:
                report.heard = s.heard
                report.identity = s.describe()
                if s.heard:
                    report.error = "PX4 declared itself but not the route's topics in time"
                return report
            if resolved_at is not None and now - resolved_at >= measure_s:
                break
        now = time.monotonic()
        report.heard = True
        report.identity = s.describe()
        assert s.resolved is not None
        report.keys = {name: s.resolved[need.topic].key for name, need in ROUTE_TOPICS.items()}
        report.hashes_match = s.hashes_matching()
        report.armed = s.armed if s.nav_state is not None else None
        report.mode = s.mode_name
        report.rates_hz = s.rates(now)
        report.status_samples = s.status_samples - status_before
        report.measure_s = measure_s
        tr = s.tracker
        report.probe = (
            "accepted"
            if PROBE_LABEL in tr.accepted
            else "refused or unanswered"
            if PROBE_LABEL in tr.failed
            else "no VehicleCommandAck yet"
        )
        s.take_events()
        return report
    finally:
        link.close()


def _mavlink_version(connection: str, timeout_s: float, out: dict[str, CheckReport]) -> None:
    cfg = LinkConfig(
        connection=connection, profile="autopilot", output="set_actuator_control_target"
    )
    try:
        out["report"] = run_check(cfg, connect_timeout_s=timeout_s, measure_s=1.0)
    except (LinkError, ValueError, OSError) as exc:
        out["error"] = CheckReport(autopilot=f"MAVLink {connection}: {exc}")


def check_main(link: LinkConfig, route: Px4ZenohOptions, args: argparse.Namespace) -> int:
    """``--check`` on the PX4 Zenoh route: print the report; 0 when PX4 was heard and the
    route is usable, 1 otherwise."""
    got: dict[str, CheckReport] = {}
    thread = None
    if getattr(args, "mavlink", None):
        thread = threading.Thread(
            target=_mavlink_version, args=(args.mavlink, args.connect_timeout, got), daemon=True
        )
        thread.start()
    try:
        report = run_px4_check(link, route, connect_timeout_s=args.connect_timeout)
    except LinkError as exc:
        print(f"ffb companion: error: {exc}")
        return 1
    if thread is not None:
        thread.join(args.connect_timeout + 5.0)
        mav = got.get("report")
        if mav is not None and mav.heard and mav.version is not None:
            report.version = (
                f"{'.'.join(map(str, mav.version))} ({mav.autopilot}, MAVLink {args.mavlink})"
            )
        elif "error" in got:
            report.version = f"unknown ({got['error'].autopilot})"
    for line in report.lines():
        print(line)
    if not report.heard:
        print(
            f"ffb companion: error: no PX4 on the Zenoh router {route.router} within {args.connect_timeout:g} s"
        )
        return 1
    return 0 if report.error is None and not report.reliable_problem else 1
