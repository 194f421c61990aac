"""One companion run: build the law, open the link, run the loop, close.

Shared by ``ffb companion`` (any MAVLink endpoint) and ``ffb demo`` (the bundled plant).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Any

from companion.runtime.config import LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop, RunResult
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions
from companion.telemetry.bus import NullTelemetry
from companion.trajectories import Trajectory
from companion.vehicles.design_file import load_design
from companion.vehicles.profile import load_profile

_log = logging.getLogger(__name__)


@dataclass
class CompanionRun:
    """Everything one run needs."""

    loop_cfg: LoopConfig
    link_cfg: LinkConfig
    trajectory: Trajectory
    telemetry: Any = None  # a TelemetryBus (or a null stand-in) when given
    label: str = "nominal"
    px4_zenoh: Px4ZenohOptions | None = None  # output px4_zenoh: the route's options
    route_session: Any = None  # output px4_zenoh: an open Zenoh session for the route

    def design_summary(self, law_summary: dict, law) -> dict:
        s = dict(law_summary)
        s.update(
            loop_rate_hz=self.loop_cfg.rate_hz,
            channels=list(law.channels),
            actuator_names=list(law.actuator_names),
            actuator_limits=[[float(lo), float(hi)] for lo, hi in zip(law.lower, law.upper)],
            label=self.label,
            lockstep=self.loop_cfg.lockstep,
        )
        return s

    def run(self, stop_event: threading.Event | None = None) -> RunResult:
        """Build, connect, run and close. Raises ``LinkError`` for an unusable link."""
        cfg = self.loop_cfg
        law, law_summary = build_law(
            load_profile(cfg.vehicle, cfg.vehicle_file),
            cfg.mode,
            cfg.dt,
            cfg.prewarp_rad_s,
            cfg.antiwindup_gain,
            cfg.actuator_source,
            design=load_design(cfg.design_file) if cfg.design_file else None,
        )
        tel = self.telemetry if self.telemetry is not None else NullTelemetry()
        tel.serve_design(self.design_summary(law_summary, law))
        link: MavlinkLink | Px4ZenohLink
        if self.link_cfg.output == "px4_zenoh":
            link = Px4ZenohLink(
                self.link_cfg, self.px4_zenoh or Px4ZenohOptions(), self.route_session
            )
        else:
            link = MavlinkLink(self.link_cfg)
        # the loop (which collects the design's garbage) exists before the plant hears us: a
        # collection pause after the first HEARTBEAT would leave a real-time plant without commands
        loop = Loop(
            cfg, link, law, self.trajectory, telemetry=tel, stop_event=stop_event, label=self.label
        )
        link.open()
        try:
            result = loop.run()
        finally:
            link.close()
        result.summary["design"] = law_summary
        return result
