"""The companion's side of an autopilot conversation (pure state machine, caller's clock).

:class:`AutopilotSession` is fed every accepted message from the vehicle
(:meth:`~AutopilotSession.on_message`) and the clock (:meth:`~AutopilotSession.tick`);
it sends COMMAND_LONGs through a callable and collects :class:`LinkEvent` for the
log and telemetry. It

* requests the state streams (``MAV_CMD_SET_MESSAGE_INTERVAL`` at the loop rate)
  when the vehicle's first HEARTBEAT arrives, and again when they stall (rate
  below half the request for a whole second) or the vehicle reboots (HEARTBEAT
  back after :data:`REBOOT_SILENCE_S` of silence with no streamed message in the last
  :data:`STREAMING_S`, or ``time_boot_ms`` going back);
* reports, once per request, the rates it *got* (:data:`RATE_REPORT_AFTER_S` after the
  request, measured over :data:`RATE_WINDOW_S`), a warning naming each stream below
  :data:`RATE_SHORT_FRACTION` of the request; a required stream that does not come at
  all while ATTITUDE does (real ArduCopter sends no LOCAL_POSITION_NED without a
  position estimate) is a refusal (:meth:`AutopilotSession.rate_refusal`); any other
  shortfall runs at what arrives (each ATTITUDE closes a frame with the newest position);
* asks for AUTOPILOT_VERSION (``MAV_CMD_REQUEST_MESSAGE``) to identify the firmware;
* follows arming (HEARTBEAT.base_mode) and mode (PX4: OFFBOARD must be active);
* checks every COMMAND_ACK through :class:`~companion.runtime.commands_ack.CommandTracker`.

The PX4 offboard order: PX4 enters OFFBOARD only while a setpoint stream is
already arriving, and leaves it when the stream stops. So, once the vehicle is
armed, the link streams the safe output at the loop rate until OFFBOARD is
active (:attr:`AutopilotSession.engaged`); only then does the trajectory start,
and the stream never pauses.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable

from pymavlink import mavutil

from companion.runtime.commands_ack import CommandTracker, EventQueue, LinkEvent, enum_name
from companion.runtime.identity import (
    PX4_MAIN_MODE_OFFBOARD,
    AutopilotIdentity,
    decode_sw_version,
    mode_label,
    px4_main_mode,
    route_verdict,
)

_log = logging.getLogger(__name__)
_M = mavutil.mavlink

#: HEARTBEAT silence (s) after which the next HEARTBEAT counts as a rebooted vehicle.
REBOOT_SILENCE_S = 3.0
#: A streamed message this recent (s) when a HEARTBEAT ends a silence: the vehicle kept
#: running (a simulator slower than real time sends its 1 Hz HEARTBEAT seconds of wall
#: time apart), not a reboot; a rebooted vehicle sends nothing until it is asked again.
STREAMING_S = 1.0
#: ``time_boot_ms`` going back by more than this (ms) is a reboot.
REBOOT_BACKSTEP_MS = 1000
#: Window (s) over which stream rates are measured.
RATE_WINDOW_S = 1.0
#: Minimum time (s) between two stall re-requests of the streams (doubling while they stall).
STALL_REREQUEST_S = 2.0
STALL_REREQUEST_MAX_S = 30.0
#: The rates got are reported this long (s) after the streams were requested.
RATE_REPORT_AFTER_S = 2.5
#: A stream below this fraction of the requested rate is reported as short.
RATE_SHORT_FRACTION = 0.9

VERSION_REQUEST = "REQUEST_MESSAGE AUTOPILOT_VERSION"

STREAM_IDS = {
    "ATTITUDE": _M.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
}


class StreamMonitor:
    """Arrival times of one stream over the last :data:`RATE_WINDOW_S`; measured rate in Hz."""

    def __init__(self) -> None:
        self._times: deque[float] = deque()

    def arrived(self, now: float) -> None:
        self._times.append(now)
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self._times and self._times[0] < now - RATE_WINDOW_S:
            self._times.popleft()

    def rate_hz(self, now: float) -> float:
        """Messages per second over the last window."""
        self._trim(now)
        return len(self._times) / RATE_WINDOW_S


class AutopilotSession(EventQueue):
    """Streams, identification, arming and mode of one vehicle; see the module docstring.

    Args:
        send_command: ``send_command(command, params7, confirmation)`` sends one COMMAND_LONG.
        rate_hz: requested stream rate (the loop rate), Hz.
        streams: message names to request (keys of :data:`STREAM_IDS`).
        output: the output route (:data:`companion.runtime.config.OUTPUTS`).
        bench: propellers off: actuator commands may go out while disarmed.
        tracker: command tracker (default: one around ``send_command``).
        required: streams the state cannot do without (``LOCAL_POSITION_NED`` for a
            vehicle whose frames need a position); ``ATTITUDE`` always closes a frame.
    """

    def __init__(
        self,
        send_command: Callable[[int, tuple[float, ...], int], None],
        rate_hz: float,
        streams: tuple[str, ...] = ("ATTITUDE", "LOCAL_POSITION_NED"),
        output: str = "set_actuator_control_target",
        bench: bool = False,
        tracker: CommandTracker | None = None,
        required: tuple[str, ...] = ("ATTITUDE",),
    ) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"stream rate must be positive, got {rate_hz} Hz")
        unknown = set(streams) - set(STREAM_IDS)
        if unknown:
            raise ValueError(f"unknown streams {sorted(unknown)} (known: {sorted(STREAM_IDS)})")
        self.tracker = tracker or CommandTracker(send_command)
        self.rate_hz = float(rate_hz)
        self.streams = tuple(streams)
        self.required = tuple(required)
        self.got_rates_hz: dict[str, float] | None = None  # at the last rate report
        self._rates_due_at = math.inf
        self.output = output
        self.bench = bench
        self.identity = AutopilotIdentity()
        self.armed = False
        self.custom_mode = 0
        self.heartbeats = 0
        self.reboots = 0
        self.stream_requests = 0  # times the streams were requested
        self.monitors = {name: StreamMonitor() for name in self.streams}
        self._last_hb: float | None = None
        self._last_boot_ms: int | None = None
        self._last_stream_at: float | None = None  # monotonic s of the newest streamed message
        self._requested_at = -math.inf
        self._stall_wait = STALL_REREQUEST_S
        self._events: list[LinkEvent] = []
        self._verdict_reported = False

    # -- state ------------------------------------------------------------------------------
    @property
    def heard(self) -> bool:
        """True once a HEARTBEAT arrived."""
        return self.heartbeats > 0

    @property
    def mode_name(self) -> str:
        """The vehicle's mode as its ground station names it (:func:`mode_label`)."""
        return mode_label(self.identity.family, self.identity.mav_type, self.custom_mode)

    @property
    def mode_active(self) -> bool:
        """The chosen mode is active: PX4 OFFBOARD; other firmware: any mode."""
        if self.identity.family == "px4":
            return px4_main_mode(self.custom_mode) == PX4_MAIN_MODE_OFFBOARD
        return True

    @property
    def may_send_actuators(self) -> bool:
        """Actuator commands may go out: the vehicle is armed, or ``bench`` (propellers off)."""
        return self.bench or self.armed

    @property
    def identified(self) -> bool:
        """HEARTBEAT heard and AUTOPILOT_VERSION arrived (or its request was answered or given up)."""
        return self.heard and (
            self.identity.version is not None or VERSION_REQUEST not in self.tracker.pending
        )

    @property
    def engaged(self) -> bool:
        """Identified, armed (or bench) and the chosen mode active: the trajectory may run."""
        return self.identified and self.may_send_actuators and (self.bench or self.mode_active)

    def rates(self, now: float) -> dict[str, float]:
        """Measured rate of each requested stream, Hz."""
        return {name: m.rate_hz(now) for name, m in self.monitors.items()}

    # -- requests ---------------------------------------------------------------------------
    def request_streams(self, now: float, why: str) -> None:
        """Ask for every stream at :attr:`rate_hz` (and AUTOPILOT_VERSION)."""
        interval_us = 1e6 / self.rate_hz
        for name in self.streams:
            self.tracker.submit(
                _M.MAV_CMD_SET_MESSAGE_INTERVAL,
                (STREAM_IDS[name], interval_us),
                f"SET_MESSAGE_INTERVAL {name} {self.rate_hz:g} Hz",
                now,
            )
        self.tracker.submit(
            _M.MAV_CMD_REQUEST_MESSAGE,
            (_M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
            VERSION_REQUEST,
            now,
        )
        self._requested_at = now
        # a report still due from an earlier request stays due (a stall re-request does not delay it)
        self._rates_due_at = min(self._rates_due_at, now + RATE_REPORT_AFTER_S)
        self.stream_requests += 1
        self.say(
            "streams_requested",
            f"requested {', '.join(self.streams)} at {self.rate_hz:g} Hz: {why}",
        )

    # -- input ------------------------------------------------------------------------------
    def on_message(self, msg, now: float) -> None:
        """Feed one accepted message from the vehicle."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._heartbeat(msg, now)
        elif mtype == "COMMAND_ACK":
            self._events += self.tracker.on_ack(int(msg.command), int(msg.result), now)
        elif mtype == "AUTOPILOT_VERSION":
            self._version(msg)
        elif mtype in self.monitors:
            self.monitors[mtype].arrived(now)
            self._last_stream_at = now
            boot_ms = int(msg.time_boot_ms)
            last = self._last_boot_ms
            self._last_boot_ms = boot_ms
            if last is not None and boot_ms < last - REBOOT_BACKSTEP_MS:
                self._reboot(now, f"time_boot_ms went back from {last} to {boot_ms} ms")

    def _heartbeat(self, msg, now: float) -> None:
        first = self.heartbeats == 0
        gap = now - self._last_hb if self._last_hb is not None else 0.0
        self.heartbeats += 1
        self._last_hb = now
        self.identity.autopilot = int(msg.autopilot)
        self.identity.mav_type = int(msg.type)
        armed = bool(int(msg.base_mode) & _M.MAV_MODE_FLAG_SAFETY_ARMED)
        was_engaged = self.engaged
        mode_before = self.mode_name
        self.custom_mode = int(msg.custom_mode)
        if first:
            self.say(
                "vehicle_heard",
                f"vehicle heard: {enum_name('MAV_AUTOPILOT', msg.autopilot)}, "
                f"{enum_name('MAV_TYPE', msg.type)}, {'armed' if armed else 'disarmed'}",
            )
            self.armed = armed
            self.request_streams(now, "first HEARTBEAT")
            return
        streaming = self._last_stream_at is not None and now - self._last_stream_at <= STREAMING_S
        if gap > REBOOT_SILENCE_S and not streaming:
            self._reboot(now, f"HEARTBEAT back after {gap:.1f} s of silence")
        if armed != self.armed:
            self.armed = armed
            self.say_arming(armed, self.bench)
        if self.mode_name != mode_before:
            self.say("vehicle_mode", f"vehicle mode {mode_before} -> {self.mode_name}")
        if self.engaged and not was_engaged:
            self.say("engaged", f"armed and {self.mode_name}: commands follow the trajectory")

    def _version(self, msg) -> None:
        major, minor, patch, _ = decode_sw_version(msg.flight_sw_version)
        new = (major, minor, patch)
        if self.identity.version != new:
            self.identity.version = new
            self.say("autopilot_identified", f"autopilot: {self.identity.describe()}")

    def _reboot(self, now: float, why: str) -> None:
        self.reboots += 1
        self._last_boot_ms = None
        # a rebooted vehicle boots disarmed: not engaged until its HEARTBEAT says otherwise
        # (the loop re-engages a restarted vehicle only once it is armed and in its mode)
        self.armed = False
        self.say("vehicle_reboot", f"vehicle rebooted ({why})", logging.WARNING)
        self.request_streams(now, "vehicle rebooted")

    # -- time -------------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Resend due commands and re-request stalled streams.

        A stall is re-requested only once the previous requests are settled
        (accepted or given up), and consecutive stalls wait twice as long each
        time (from :data:`STALL_REREQUEST_S` up to :data:`STALL_REREQUEST_MAX_S`).
        """
        self._events += self.tracker.tick(now)
        if now >= self._rates_due_at:
            self._report_rates(now)
        if not self.heard or now - self._requested_at < max(self._stall_wait, 1.5 * RATE_WINDOW_S):
            return
        if any(label.startswith("SET_MESSAGE_INTERVAL") for label in self.tracker.pending):
            return  # still being retried
        rates = self.rates(now)
        slow = {n: r for n, r in rates.items() if r < 0.5 * self.rate_hz}
        if not slow:
            self._stall_wait = STALL_REREQUEST_S
            return
        what = ", ".join(f"{n} {r:.0f} Hz" for n, r in slow.items())
        self.say("stream_stall", f"streams below half the request ({what})", logging.WARNING)
        self._stall_wait = min(2 * self._stall_wait, STALL_REREQUEST_MAX_S)
        self.request_streams(now, "streams stalled")

    def _report_rates(self, now: float) -> None:
        """Say the rates got (not the rate asked), once per request."""
        self._rates_due_at = math.inf
        self.got_rates_hz = got = self.rates(now)
        listed = ", ".join(f"{n} {r:.0f} Hz" for n, r in got.items())
        short = [n for n, r in got.items() if r < RATE_SHORT_FRACTION * self.rate_hz]
        if not short:
            self.say("stream_rates", f"streams at {listed} (asked {self.rate_hz:g} Hz)")
            return
        refusal = self.rate_refusal()
        consequence = (
            f"refusing: {refusal}"
            if refusal
            else "running at what arrives (each ATTITUDE closes a frame with the newest position)"
        )
        self.say(
            "stream_rates",
            f"streams at {listed}, asked {self.rate_hz:g} Hz: {', '.join(short)} below the "
            f"loop rate; {consequence}",
            logging.WARNING,
        )

    def rate_refusal(self) -> str | None:
        """Why the measured streams cannot make a state, or ``None``: a required stream that
        did not come at all while ATTITUDE did (at the last rate report)."""
        got = self.got_rates_hz
        if not got or got.get("ATTITUDE", 0.0) <= 0.0:
            return None  # nothing measured yet, or no frames at all (the state timeout says so)
        missing = [n for n in self.required if n in got and got[n] <= 0.0]
        if not missing:
            return None
        return (
            f"{', '.join(missing)} does not arrive (0 Hz, asked {self.rate_hz:g} Hz) while "
            "ATTITUDE does, and this vehicle's state needs it (ArduCopter sends "
            "LOCAL_POSITION_NED only with a position estimate)"
        )

    def waiting_for(self) -> str:
        """Why the trajectory has not started (one sentence), or ``""`` when engaged."""
        if self.engaged:
            return ""
        if not self.heard:
            return "waiting for the vehicle's HEARTBEAT"
        if not self.identified:
            return "waiting for AUTOPILOT_VERSION"
        if not self.may_send_actuators:
            return "waiting for the vehicle to be armed (nothing is sent while disarmed)"
        text = (
            f"armed in {self.mode_name}, streaming the safe output, waiting for OFFBOARD "
            "(PX4 enters it only while setpoints arrive)"
        )
        verdict = self.verdict()
        if verdict.honoured is False:
            text += f"; the commands have no effect: {verdict.reason}"
        return text

    def verdict(self):
        """:func:`~companion.runtime.identity.route_verdict` for the identified firmware."""
        return route_verdict(self.identity, self.output)
