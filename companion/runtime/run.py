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
from companion.runtime.loop import Loop, RunResult, result_of
from companion.runtime.px4_zenoh import Px4ZenohLink, Px4ZenohOptions
from companion.runtime.summary_file import PeriodicSummaryWriter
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
    summary_path: str | None = None
    """Where the run summary goes (``--json``): rewritten during the run, written on every stop."""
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
        """Build, connect, run and close. Raises ``LinkError`` for an unusable link.

        With :attr:`summary_path` the summary is rewritten there every
        :data:`~companion.runtime.summary_file.SUMMARY_PERIOD_S` during the run and written
        once more when it ends, however it ends (also when :meth:`Loop.run` raises: the
        exception carries the result, :func:`~companion.runtime.loop.result_of`). A summary
        that cannot be written is logged and its reason kept in ``RunResult.summary_error``.
        """
        cfg = self.loop_cfg
        profile = load_profile(cfg.vehicle, cfg.vehicle_file)
        law, law_summary = build_law(
            profile,
            cfg.mode,
            cfg.dt,
            cfg.prewarp_rad_s,
            cfg.antiwindup_gain,
            cfg.actuator_source,
            design=load_design(cfg.design_file) if cfg.design_file else None,
            loop_delay_s=cfg.loop_delay_s,
        )
        tel = self.telemetry if self.telemetry is not None else NullTelemetry()
        tel.serve_design(self.design_summary(law_summary, law))
        link: MavlinkLink | Px4ZenohLink
        if self.link_cfg.output == "px4_zenoh":
            options = self.px4_zenoh or Px4ZenohOptions(outputs=profile.vehicle.outputs)
            link = Px4ZenohLink(self.link_cfg, options, self.route_session)
        else:
            link = MavlinkLink(self.link_cfg)
        writer = None
        if self.summary_path is not None:
            writer = PeriodicSummaryWriter(self.summary_path, extra={"design": law_summary})
        # the loop (which collects the design's garbage) exists before the plant hears us: a
        # collection pause after the first HEARTBEAT would leave a real-time plant without commands
        loop = Loop(
            cfg,
            link,
            law,
            self.trajectory,
            telemetry=tel,
            stop_event=stop_event,
            label=self.label,
            summary_sink=writer,
        )
        result: RunResult | None = None
        try:
            link.open()
            try:
                result = loop.run()
            finally:
                link.close()
        except BaseException as exc:
            result = result_of(exc)
            raise
        finally:
            if result is not None:
                result.summary["design"] = law_summary
            if writer is not None:
                self._close_writer(writer, result)
        return result

    def _close_writer(self, writer: PeriodicSummaryWriter, result: RunResult | None) -> None:
        """Stop the periodic writes and write the final summary (if the run has one)."""
        try:
            writer.close(result.summary if result is not None else None)
        except (OSError, ValueError) as exc:
            assert result is not None  # only the final summary's write raises
            result.summary_error = f"could not write the summary to {writer.path}: {exc}"
            _log.error("%s", result.summary_error)
