"""The MAVLink surface of an autopilot, around the plant's physics (pure: no sockets; caller's clocks).

An :class:`AutopilotEmulation` decides, for the :class:`sitl_plant.server.PlantServer`,

* what HEARTBEAT says (autopilot, armed flag, custom mode, system status);
* which state messages are due at plant time ``t_us`` for each peer (default
  stream intervals until that peer's ``MAV_CMD_SET_MESSAGE_INTERVAL`` changes
  them: each peer has its own, as each of a real autopilot's MAVLink links has);
* how each COMMAND_LONG is answered (COMMAND_ACK to its sender, and
  AUTOPILOT_VERSION for ``MAV_CMD_REQUEST_MESSAGE``), arming included. Any
  system may send them (the companion, a ground station); only actuator
  commands are the companion's alone (the server's receive path rejects them
  from anyone else);
* whether a validated actuator command is applied (:meth:`applies`): each
  firmware family overrides it with the route it honours.

Wall-clock arguments (``now``) are seconds on the server's monotonic clock;
plant time is microseconds. A peer is named by any hashable key the server
chooses (its address); :data:`COMPANION` is the companion's link.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Hashable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

_log = logging.getLogger(__name__)

STREAM_NAMES = ("ATTITUDE", "LOCAL_POSITION_NED")
#: The peer key of the companion's link (the lockstep one).
COMPANION: Hashable = None


class StreamSchedule:
    """One peer's stream intervals (us, ``inf``: not sent), next due plant times and one-shot
    requests (``MAV_CMD_REQUEST_MESSAGE`` of a stream message: sent with the next frame)."""

    def __init__(self, default_rates_hz: dict[str, float]) -> None:
        self.default_rates_hz = default_rates_hz
        self.intervals_us: dict[str, float] = {
            n: self.default_interval(n) for n in default_rates_hz
        }
        self.next_due_us: dict[str, float] = {n: 0.0 for n in STREAM_NAMES}
        self.once: set[str] = set()

    def default_interval(self, name: str) -> float:
        rate = self.default_rates_hz.get(name, 0.0)
        return 1e6 / rate if rate > 0 else math.inf

    def due(self, t_us: int, lockstep: bool) -> set[str]:
        """The messages due at plant time ``t_us`` (lockstep: ATTITUDE every frame)."""
        due = self.once
        self.once = set()
        for name in STREAM_NAMES:
            interval = self.intervals_us.get(name, math.inf)
            if lockstep and name == "ATTITUDE":
                due.add(name)
                continue
            if math.isinf(interval):
                continue
            if t_us >= self.next_due_us[name]:
                due.add(name)
                # the next one an interval later (from now after a new interval or peer:
                # next_due_us 0), never before the next frame
                start = self.next_due_us[name] or t_us
                self.next_due_us[name] = max(start + interval, t_us + 1)
        return due


@dataclass(frozen=True)
class Firmware:
    """Static facts of one emulated firmware.

    Attributes:
        name: the ``--autopilot`` name (``px4-1.13``).
        autopilot: HEARTBEAT.autopilot (``MAV_AUTOPILOT_*`` value).
        version: (major, minor, patch) reported in AUTOPILOT_VERSION.
        default_rates_hz: stream rates before any request, Hz (0: not sent).
        disarmed_mode: HEARTBEAT.custom_mode at start-up.
    """

    name: str
    autopilot: int
    version: tuple[int, int, int]
    default_rates_hz: dict[str, float]
    disarmed_mode: int = 0


class AutopilotEmulation:
    """Arming, mode, stream intervals and command answers of one emulated firmware.

    Args:
        dialect: the generated ``ffb`` dialect module.
        firmware: the firmware's facts.
        pilot_arm_s: an emulated pilot arms the vehicle (and selects the companion's
            mode, see :meth:`pilot`) this many wall seconds after start; ``None``: never.
    """

    def __init__(
        self, dialect: ModuleType, firmware: Firmware, pilot_arm_s: float | None = None
    ) -> None:
        self.d = dialect
        self.fw = firmware
        self.armed = False
        self.custom_mode = firmware.disarmed_mode
        self.pilot_arm_s = pilot_arm_s
        self._pilot_armed = False
        self._start: float | None = None
        self.streams: dict[Hashable, StreamSchedule] = {
            COMPANION: StreamSchedule(firmware.default_rates_hz)
        }
        self.requests: list[tuple[str, float]] = []  # (stream, interval us) as asked, any peer
        self.commands_ignored = 0  # actuator commands the firmware did not apply
        self.texts: list[str] = []  # STATUSTEXT lines waiting for the next tick

    # -- HEARTBEAT and AUTOPILOT_VERSION --------------------------------------------------
    def heartbeat(self, mav_type: int, emergency: bool) -> Any:
        """The HEARTBEAT this firmware sends now."""
        d = self.d
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            d.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        status = (
            d.MAV_STATE_EMERGENCY
            if emergency
            else d.MAV_STATE_ACTIVE
            if self.armed
            else d.MAV_STATE_STANDBY
        )
        return d.MAVLink_heartbeat_message(
            mav_type, self.fw.autopilot, base, self.custom_mode, status, 3
        )

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION (flight_sw_version = major<<24 | minor<<16 | patch<<8 | 255)."""
        major, minor, patch = self.fw.version
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255
        caps = self.d.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | self.d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        return self.d.MAVLink_autopilot_version_message(
            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0
        )

    # -- streams ---------------------------------------------------------------------------
    @property
    def intervals_us(self) -> dict[str, float]:
        """The companion's stream intervals (us; ``inf``: not sent)."""
        return self.streams[COMPANION].intervals_us

    def schedule(self, peer: Hashable = COMPANION) -> StreamSchedule:
        """``peer``'s streams (a new peer starts at the firmware's default rates)."""
        sched = self.streams.get(peer)
        if sched is None:
            sched = self.streams[peer] = StreamSchedule(self.fw.default_rates_hz)
        return sched

    def forget(self, peer: Hashable) -> None:
        """Drop a peer's streams (it went quiet); the companion's are kept."""
        if peer is not COMPANION:
            self.streams.pop(peer, None)

    def due_streams(self, t_us: int, lockstep: bool, peer: Hashable = COMPANION) -> set[str]:
        """The state messages to publish to ``peer`` at plant time ``t_us``.

        Lockstep publishes ATTITUDE to the companion every frame (each frame must be
        answerable); real time, and every other peer, follow the intervals.
        """
        return self.schedule(peer).due(t_us, lockstep and peer is COMPANION)

    #: MAV_RESULT of SET_MESSAGE_INTERVAL for a message this emulation cannot stream.
    unknown_stream_result = "MAV_RESULT_UNSUPPORTED"
    #: Whether a negative interval other than -1 stops the stream (True) or is DENIED.
    negative_interval_stops = False

    def stream_name(self, msg_id: int) -> str | None:
        """The stream message of id ``msg_id`` (:data:`STREAM_NAMES`), or None."""
        d = self.d
        return {
            d.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
            d.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
        }.get(int(msg_id))

    def set_interval(self, msg_id: int, interval_us: float, peer: Hashable = COMPANION) -> int:
        """``MAV_CMD_SET_MESSAGE_INTERVAL`` from ``peer`` (its streams only): the MAV_RESULT."""
        d = self.d
        name = self.stream_name(msg_id)
        if name is None:
            return int(getattr(d, self.unknown_stream_result))
        sched = self.schedule(peer)
        if interval_us == -1 or (
            self.negative_interval_stops and interval_us < 0 and math.isfinite(interval_us)
        ):
            sched.intervals_us[name] = math.inf
        elif interval_us == 0:
            sched.intervals_us[name] = sched.default_interval(name)
        elif interval_us > 0 and math.isfinite(interval_us):
            sched.intervals_us[name] = float(interval_us)
        else:
            return d.MAV_RESULT_DENIED
        sched.next_due_us[name] = 0.0  # the new interval starts with the next frame
        self.requests.append((name, float(interval_us)))
        _log.info(
            "%s: %s every %.0f us to %s",
            self.fw.name,
            name,
            sched.intervals_us[name],
            "the companion" if peer is COMPANION else peer,
        )
        return d.MAV_RESULT_ACCEPTED

    def request_message(self, msg_id: int, peer: Hashable) -> tuple[int, list[Any]]:
        """``MAV_CMD_REQUEST_MESSAGE``: (MAV_RESULT, messages to send at once)."""
        if int(msg_id) == self.d.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.d.MAV_RESULT_ACCEPTED, [self.autopilot_version()]
        return self.request_other(int(msg_id), peer), []

    def request_other(self, msg_id: int, peer: Hashable) -> int:
        """REQUEST_MESSAGE of anything but AUTOPILOT_VERSION; default: unsupported."""
        return self.d.MAV_RESULT_UNSUPPORTED

    # -- commands --------------------------------------------------------------------------
    def handle(self, msg: Any, now: float, peer: Hashable = COMPANION) -> list[Any]:
        """Answer one non-actuator message from ``peer`` (the companion or a ground station);
        returns the messages to send to it."""
        d = self.d
        if msg.get_type() != "COMMAND_LONG":
            return []
        cmd = int(msg.command)
        out: list[Any] = []
        if cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_interval(int(msg.param1), float(msg.param2), peer)
        elif cmd == d.MAV_CMD_REQUEST_MESSAGE:
            result, out = self.request_message(int(msg.param1), peer)
        elif cmd == d.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self.arm(bool(msg.param1 >= 0.5), now)
        elif cmd == d.MAV_CMD_DO_SET_MODE:
            result = self.set_mode(int(msg.param2), int(msg.param3), now)
        else:
            result = self.other_command(cmd, msg, now)
        ack = d.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [ack, *out]

    def arm(self, arm: bool, now: float) -> int:
        """Arm or disarm; returns the MAV_RESULT."""
        if arm != self.armed:
            _log.info("%s: %s", self.fw.name, "armed" if arm else "disarmed")
        self.armed = arm
        return self.d.MAV_RESULT_ACCEPTED

    def set_mode(self, main_mode: int, sub_mode: int, now: float) -> int:
        """``MAV_CMD_DO_SET_MODE`` (custom main/sub mode); default: accept as given."""
        self.custom_mode = (main_mode << 16) | (sub_mode << 24)
        return self.d.MAV_RESULT_ACCEPTED

    def other_command(self, command: int, msg: Any, now: float) -> int:
        """Any other COMMAND_LONG; default: unsupported."""
        return self.d.MAV_RESULT_UNSUPPORTED

    def applies(self, source: str, now: float) -> bool:
        """Whether a validated actuator command (message ``source``) is applied; override."""
        return False

    def note_command(self, source: str, now: float) -> bool:
        """Count an actuator command; returns whether it is applied."""
        applied = self.applies(source, now)
        if not applied:
            self.commands_ignored += 1
        return applied

    # -- time ------------------------------------------------------------------------------
    def pilot(self, now: float) -> list[str]:
        """The emulated pilot, once :attr:`pilot_arm_s` has passed: arm. Returns status texts."""
        if self._start is None:
            self._start = now
        if self.pilot_arm_s is None or self._pilot_armed or now - self._start < self.pilot_arm_s:
            return []
        self._pilot_armed = True
        self.arm(True, now)
        return ["Armed by the pilot"]

    def take_texts(self) -> list[str]:
        """The STATUSTEXT lines the commands since the last call left (e.g. a refusal's reason)."""
        texts, self.texts = self.texts, []
        return texts

    def tick(self, now: float) -> list[str]:
        """Time-driven behaviour (the pilot, timeouts); returns STATUSTEXT lines to send."""
        return self.take_texts() + self.pilot(now)
