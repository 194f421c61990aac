"""``ffb companion --check``: look at the vehicle without commanding it.

Connects, waits for the vehicle's HEARTBEAT, identifies the autopilot
(AUTOPILOT_VERSION), requests the streams at the loop rate, measures their
rates over the last second of ``measure_s`` and reports the arming state, the
mode, whether the chosen output route is honoured and what would be sent. No
actuator command is sent (the link's arming gate is not even consulted: the
check never calls ``send_actuators``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from companion.runtime.config import LinkConfig
from companion.runtime.link import LinkError, MavlinkLink


@dataclass
class CheckReport:
    """What ``--check`` found.

    Attributes:
        heard: a HEARTBEAT arrived.
        autopilot: e.g. ``PX4 1.15.4 (MAV_TYPE_QUADROTOR)``.
        family, version: firmware family and (major, minor, patch) or ``None``.
        armed: the vehicle's arming state.
        mode: the vehicle's mode name.
        requested_hz: the rate asked for each stream.
        rates_hz: measured rate of each stream over the last second, Hz.
        route_honoured, route_reason: the verdict on the configured output.
        output: the configured output route.
        commands: ``{label: "accepted" | "failed" | "pending"}`` for the commands sent.
        rate_report: the session's report of the rates got (``stream_rates``), if made.
        script: what the ArduPilot Lua script reported (its ``ffb_*`` NAMED_VALUE_FLOAT
            counters; ``ffb_upd`` as updates per second), empty if nothing was heard.
        script_texts: the script's STATUSTEXTs (``ffb: ...``) heard during the check.
    """

    heard: bool = False
    autopilot: str = ""
    family: str = "unknown"
    version: tuple[int, int, int] | None = None
    armed: bool = False
    mode: str = ""
    requested_hz: float = 0.0
    rates_hz: dict[str, float] = field(default_factory=dict)
    route_honoured: bool | None = None
    route_reason: str = ""
    output: str = ""
    commands: dict[str, str] = field(default_factory=dict)
    rate_report: str = ""
    script: dict[str, float] = field(default_factory=dict)
    script_texts: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """The report as text lines."""
        if not self.heard:
            return ["vehicle: no HEARTBEAT heard"]
        ver = ".".join(map(str, self.version)) if self.version else "unknown"
        out = [
            f"autopilot: {self.autopilot}",
            f"version: {ver}",
            f"armed: {'yes' if self.armed else 'no'}",
            f"mode: {self.mode}",
        ]
        for name, rate in self.rates_hz.items():
            out.append(f"stream {name}: {rate:.1f} Hz (requested {self.requested_hz:g} Hz)")
        if self.rate_report:
            out.append(f"rates got: {self.rate_report}")
        for label, state in self.commands.items():
            out.append(f"command {label}: {state}")
        if self.output == "ardupilot_lua":
            out.append(_script_line(self.script))
            out += [f"script says: {t}" for t in self.script_texts]
        verdict = {True: "honoured", False: "IGNORED by this firmware", None: "not known"}
        out.append(f"output {self.output}: {verdict[self.route_honoured]} ({self.route_reason})")
        out.append(
            "would send: "
            + (
                "nothing while disarmed (the vehicle must be armed, or --bench)"
                if not self.armed
                else f"{self.output} at {self.requested_hz:g} Hz"
            )
        )
        return out


#: The script's counters (NAMED_VALUE_FLOAT) and how ``--check`` names them.
SCRIPT_COUNTERS = {
    "ffb_acc": "accepted",
    "ffb_rej": "rejected",
    "ffb_full": "queue full",
    "ffb_app": "writes",
}


def _script_line(script: dict[str, float]) -> str:
    if not script:
        return (
            "Lua script: no report heard (ffb_actuators.lua in APM/scripts/, SCR_ENABLE 1, "
            "then a reboot: ffb export ardupilot-lua --out DIR/)"
        )
    parts = []
    if "updates_per_s" in script:
        parts.append(f"{script['updates_per_s']:.0f} updates/s")
    parts += [f"{label} {script[k]:.0f}" for k, label in SCRIPT_COUNTERS.items() if k in script]
    return "Lua script: running (" + ", ".join(parts) + ")"


def _script_report(named: dict[str, list[tuple[float, float]]]) -> dict[str, float]:
    """The script's newest counters, and its update rate from the last two ``ffb_upd``."""
    out = {k: v[-1][1] for k, v in named.items() if k in SCRIPT_COUNTERS}
    upd = named.get("ffb_upd", [])
    if len(upd) == 2 and upd[1][0] > upd[0][0]:
        out["updates_per_s"] = (upd[1][1] - upd[0][1]) / (upd[1][0] - upd[0][0])
    return out


def run_check(
    link_cfg: LinkConfig, connect_timeout_s: float = 10.0, measure_s: float = 3.0
) -> CheckReport:
    """Run the check over a new link (autopilot profile); raises ``LinkError`` for a bad link."""
    if link_cfg.profile != "autopilot":
        raise ValueError("--check needs --profile autopilot")
    link = MavlinkLink(link_cfg)
    link.open()
    report = CheckReport(output=link_cfg.output, requested_hz=link_cfg.stream_rate_hz)
    session = link.session
    assert session is not None
    try:
        start = time.monotonic()
        heard_at = None
        while True:
            now = time.monotonic()
            link.heartbeat_if_due(now)
            link.poll(0.02)
            if heard_at is None and session.heard:
                heard_at = now
            if heard_at is None and now - start > connect_timeout_s:
                return report
            if heard_at is not None and now - heard_at >= measure_s:
                break
        now = time.monotonic()
        report.heard = True
        report.autopilot = session.identity.describe()
        report.family = session.identity.family
        report.version = session.identity.version
        report.armed = session.armed
        report.mode = session.mode_name
        report.rates_hz = session.rates(now)
        verdict = session.verdict()
        report.route_honoured, report.route_reason = verdict.honoured, verdict.reason
        tr = session.tracker
        report.commands = {label: "accepted" for label in tr.accepted}
        report.commands.update({label: "failed" for label in tr.failed})
        report.commands.update({label: "pending" for label in tr.pending})
        report.rate_report = next(
            (e.detail for e in reversed(session.take_events()) if e.kind == "stream_rates"), ""
        )
        report.script = _script_report(link.named_values)
        _, texts = link.take_vehicle_reports()
        report.script_texts = [t for _, t in texts if t.startswith("ffb:")]
        return report
    finally:
        link.close()


__all__ = ["CheckReport", "LinkError", "run_check"]
