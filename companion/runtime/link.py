"""The companion's MAVLink link: state frames in, actuator commands out.

All frame conversion happens in :func:`state_from_mavlink`, the one function at
this boundary that turns MAVLink's NED/FRD numbers into the paper's frames
(earth NWU, body FLU) via :func:`mavlink_defs.frames.flip_xyz` (``flip_axes`` on
three floats). Nothing after it sees NED.

Profiles (``docs/CONTRACTS.md``):

* ``sitl``: a frame is ``ATTITUDE``, ``LOCAL_POSITION_NED``, ``FFB_ACTUATOR_STATE``
  (the last closes it); commands go out as ``HIL_ACTUATOR_CONTROLS`` whose
  ``time_usec`` echoes the frame answered.
* ``autopilot``: the link asks for ``ATTITUDE`` and ``LOCAL_POSITION_NED`` at the
  loop rate (``MAV_CMD_SET_MESSAGE_INTERVAL``); every ``ATTITUDE`` closes a frame
  with the newest position; commands go out as ``SET_ACTUATOR_CONTROL_TARGET``
  (group 0) or ``MAV_CMD_DO_SET_ACTUATOR`` (``COMMAND_LONG``, actuators 1-6),
  chosen by :attr:`LinkConfig.output` (``ardupilot_lua``: SET_ACTUATOR_CONTROL_TARGET
  for the bundled ArduPilot Lua script). The conversation with the autopilot
  (stream requests on the first HEARTBEAT, after a stall or a reboot; checked
  COMMAND_ACKs; identification; arming and mode) is
  :class:`companion.runtime.autopilot_session.AutopilotSession`; while the vehicle
  is disarmed no actuator command goes out (unless :attr:`LinkConfig.bench`).

Who may talk (``docs/hardening.md``): with :attr:`LinkConfig.signing` every
outgoing frame is MAVLink 2 signed and every incoming one is authenticated by a
:class:`mavlink_defs.signing.SigningPolicy` first. Then only messages from the
vehicle (``target_system``/``target_component``) that are not addressed to
someone else are used. Everything else is counted by reason in
:class:`LinkCounters`.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from pymavlink import mavutil

from companion.runtime.autopilot_session import AutopilotSession
from companion.runtime.commands_ack import LinkEvent
from companion.runtime.config import LinkConfig
from mavlink_defs import connect, memory
from mavlink_defs.fastdecode import FastDecoder
from mavlink_defs.fastencode import MessageCodec, pack_v2
from mavlink_defs.frames import flip_xyz
from mavlink_defs.peers import HANDOVER_S, OnePeerUdp
from mavlink_defs.signing import SigningPolicy, is_signing_rejection

_log = logging.getLogger(__name__)

_M = mavutil.mavlink
#: ``udpin``: peers pymavlink may write to before the vehicle is heard (newest kept).
UDPIN_MAX_PEERS = 8
#: The messages of a state frame, decoded by :class:`FastDecoder` on an unsigned UDP link.
STATE_MESSAGES = ("ATTITUDE", "LOCAL_POSITION_NED", "FFB_ACTUATOR_STATE")
#: STATUSTEXT messages kept between two control steps (more are counted as dropped).
VEHICLE_TEXT_QUEUE = 32
#: FFB_PLANT_STATUS fields forwarded to telemetry (topic ``vehicle``).
VEHICLE_STATUS_FIELDS = (
    "time_usec",
    "commands_accepted",
    "commands_rejected",
    "commands_clamped",
    "packets_malformed",
    "failsafe_entries",
    "flags",
)


class LinkError(RuntimeError):
    """The MAVLink connection could not be opened or used."""


class _AttitudeFields(NamedTuple):
    """The fields of an ATTITUDE decoded without its message object (read as a message's)."""

    time_boot_ms: int
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


class _PositionFields(NamedTuple):
    """The fields of a LOCAL_POSITION_NED decoded without its message object."""

    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


class _FrameFields:
    """The ATTITUDE and LOCAL_POSITION_NED fields (NED/FRD, read as a message's) of a state
    frame read by the compiled parser, from its numbers in the paper's frames (``x`` of
    :func:`~companion.runtime.wire_kernel.parse_state_frame`): the flip is its own inverse."""

    __slots__ = ("time_boot_ms", "_x")
    _AT = {
        name: i
        for i, name in enumerate(
            (
                "roll",
                "pitch",
                "yaw",
                "rollspeed",
                "pitchspeed",
                "yawspeed",
                "x",
                "y",
                "z",
                "vx",
                "vy",
                "vz",
            )
        )
    }

    def __init__(self, time_boot_ms: int, x: np.ndarray) -> None:
        self.time_boot_ms = time_boot_ms
        self._x = x

    def __getattr__(self, name: str) -> float:
        i = _FrameFields._AT.get(name)
        if i is None:
            raise AttributeError(name)
        v = float(self._x[i])
        return v if i % 3 == 0 else -v


class _ActuatorFields:
    """The fields of an FFB_ACTUATOR_STATE decoded without its message object."""

    __slots__ = ("time_usec", "values", "vehicle", "count", "flags")

    def __init__(self, time_usec: int, values: list[float], vehicle: int, count: int, flags: int):
        self.time_usec = time_usec
        self.values = values
        self.vehicle = vehicle
        self.count = count
        self.flags = flags


@dataclass
class StateFrame:
    """One measured state in the paper's frames.

    Attributes:
        time_usec: plant (vehicle) time of the frame, us.
        attitude: (roll, pitch, yaw), rad, ZYX, paper frame.
        rates: body rates, rad/s, body FLU.
        position: m, earth NWU (z up).
        velocity: m/s, earth NWU.
        actuators: actuator states from ``FFB_ACTUATOR_STATE`` (rad/s, rad or V), or ``None``.
        rx_time: companion monotonic time at which the frame was complete, s.
    """

    time_usec: int
    attitude: np.ndarray
    rates: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    actuators: np.ndarray | None
    rx_time: float


def state_from_mavlink(attitude_msg, position_msg, actuator_msg, rx_time: float) -> StateFrame:
    """Convert one MAVLink state frame (NED/FRD) to the paper's frames (NWU/FLU).

    ``position_msg`` may be ``None`` (no position yet: zeros, as the trainer
    sends); ``actuator_msg`` may be ``None`` (autopilot profile). The time stamp
    is ``FFB_ACTUATOR_STATE.time_usec`` when present, else
    ``ATTITUDE.time_boot_ms * 1000``.
    """
    att = flip_xyz(attitude_msg.roll, attitude_msg.pitch, attitude_msg.yaw)
    rates = flip_xyz(attitude_msg.rollspeed, attitude_msg.pitchspeed, attitude_msg.yawspeed)
    if position_msg is not None:
        pos = flip_xyz(position_msg.x, position_msg.y, position_msg.z)
        vel = flip_xyz(position_msg.vx, position_msg.vy, position_msg.vz)
    else:
        pos = np.zeros(3)
        vel = np.zeros(3)
    if actuator_msg is not None:
        n = max(0, min(int(actuator_msg.count), len(actuator_msg.values)))
        act = np.array(actuator_msg.values[:n], dtype=float)
        t_us = int(actuator_msg.time_usec)
    else:
        act = None
        t_us = int(attitude_msg.time_boot_ms) * 1000
    return StateFrame(t_us, att, rates, pos, vel, act, rx_time)


#: The rejection counters of :class:`LinkCounters`, one per reason (their sum is ``rx_rejected``).
REJECTION_REASONS = ("rx_foreign", "rx_other_target", "rx_rejected_signing", "bad_data")


@dataclass
class LinkCounters:
    """Link statistics (counts since the link was made).

    Attributes:
        rx_messages: well-formed, authenticated messages parsed (from anyone).
        rx_foreign: of those, from a system/component other than the vehicle's, or (on
            ``udpin``) with the vehicle's ids from a second address while the vehicle's own
            address is heard (:data:`~mavlink_defs.peers.HANDOVER_S`): a second vehicle on the port.
        rx_other_target: of those, from the vehicle but addressed to another system or
            component (a ``target_system``/``target_component`` field neither 0 nor ours).
        rx_echo: of those, our own messages echoed back (e.g. by a router); not a rejection.
        rx_rejected_signing: frames the signing policy rejected (unsigned in required
            mode, bad signature, replay, stream too old).
        bad_data: bytes that did not parse (bad CRC, wrong length, receive errors).
        tx_messages: messages sent.
        frames: state frames completed.
        frames_inconsistent: frames whose messages carried different time stamps.
        positions_unpaired: autopilot profile: LOCAL_POSITION_NED messages not paired with
            a later ATTITUDE because they came from before the vehicle's clock went back
            (a reboot) or were older than ``LinkConfig.position_max_age_s``.
        vehicle_texts: STATUSTEXT messages received from the vehicle.
        vehicle_texts_dropped: of those, dropped because more than
            :data:`VEHICLE_TEXT_QUEUE` arrived between two control steps.
        tx_gated: actuator commands not sent because the vehicle was disarmed.
    """

    rx_messages: int = 0
    vehicle_texts: int = 0
    vehicle_texts_dropped: int = 0
    rx_foreign: int = 0
    rx_other_target: int = 0
    rx_echo: int = 0
    rx_rejected_signing: int = 0
    tx_messages: int = 0
    frames: int = 0
    frames_inconsistent: int = 0
    positions_unpaired: int = 0
    bad_data: int = 0
    tx_gated: int = 0

    @property
    def rx_rejected(self) -> int:
        """Everything received and not used for a reason that is a rejection (sum over reasons)."""
        return self.rx_foreign + self.rx_other_target + self.rx_rejected_signing + self.bad_data

    def rejections(self) -> dict[str, int]:
        """``{reason: count}`` for :data:`REJECTION_REASONS` plus their total ``rx_rejected``."""
        d = {name: getattr(self, name) for name in REJECTION_REASONS}
        d["rx_rejected"] = self.rx_rejected
        return d


@dataclass
class MavlinkLink:
    """A MAVLink connection speaking for the companion (component 191).

    Use :meth:`open`, then :meth:`poll` for frames, :meth:`send_actuators`,
    :meth:`heartbeat_if_due`, :meth:`close`. Only messages from
    ``cfg.target_system``/``cfg.target_component`` (0: any component) that are
    not addressed to another system or component are used; the others are
    counted by reason (:class:`LinkCounters`, total ``rx_rejected``).
    :meth:`rejection_events` says which counters grew, at most once per second each.
    """

    cfg: LinkConfig
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self) -> None:
        self._conn: Any = None  # the pymavlink connection once open
        self._att: Any = None  # the newest ATTITUDE (a message or its decoded fields)
        self._pos: Any = None  # the newest LOCAL_POSITION_NED, likewise
        self._last_hb = -math.inf
        self._mav: Any = None  # its MAVLink encoder
        self._vehicle_heard = False
        self.udp_peers: OnePeerUdp | None = None  # udpin: who we write to (set by open)
        self._datagram_link = False  # a UDP connection (set by open)
        self.session: AutopilotSession | None = None
        if self.cfg.profile == "autopilot":
            self.session = AutopilotSession(
                self._command_long,
                self.cfg.stream_rate_hz,
                streams=("ATTITUDE", "LOCAL_POSITION_NED"),
                output=self.cfg.output,
                bench=self.cfg.bench,
                required=("ATTITUDE", "LOCAL_POSITION_NED")
                if self.cfg.require_position
                else ("ATTITUDE",),
            )
        self._fast: FastDecoder | None = None  # unsigned UDP: the state messages (set by open)
        self._fast_queue: deque[Any] = deque()
        # sitl profile on the fast path: (ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE) ids,
        # a datagram of exactly these three becomes a StateFrame directly (set by open)
        self._frame_ids: tuple[int, int, int] | None = None
        # ... and a whole one in its fixed layout parsed by one compiled call, with its arguments
        self._parse_frame: Any = None
        self._parse_args: tuple = ()
        # ... and, on a memory pipe, parsed and judged in one call for the loop's lockstep way
        self._check_frame: Any = None
        self._not_the_layout = -1
        self._hil_codec: MessageCodec | None = None  # unsigned: commands packed directly
        self._pack_hil: Any = None  # ... by one compiled call (HIL_ACTUATOR_CONTROLS as in the
        self._hil_buf = np.zeros(0, dtype=np.uint8)  # dialect), into this buffer
        self._hil_args: tuple = ()
        self._f32: tuple = ()
        self._route_reported = False
        self._do_set_actuator_refused = False
        self._signing: SigningPolicy | None = None
        self._reported: dict[str, int] = {}
        self._reported_at: dict[str, float] = {}
        self._reported_total = 0
        self._vehicle_status: dict[str, int] | None = None
        self._vehicle_texts: deque[tuple[int, str]] = deque(maxlen=VEHICLE_TEXT_QUEUE)
        #: The vehicle's NAMED_VALUE_FLOATs (the ArduPilot script's counters): name -> the
        #: last two ``(receive time s, value)``, newest last.
        self.named_values: dict[str, list[tuple[float, float]]] = {}

    # -- connection -------------------------------------------------------------------------
    def open(self) -> None:
        """Open the connection (signed if configured) and send the first HEARTBEAT.

        Raises ``LinkError`` for a connection that cannot be opened or a signing
        key/timestamp file that cannot be used (the message names the file).
        """
        signing = None
        if self.cfg.signing is not None:
            try:
                signing = SigningPolicy.from_config(self.cfg.signing)
            except ValueError as exc:
                raise LinkError(str(exc)) from None
        try:
            conn = connect(self.cfg.connection, self.cfg.target_system, self.cfg.source_component)
        except Exception as exc:  # pymavlink raises assorted OSErrors/ValueErrors
            raise LinkError(
                f"cannot open MAVLink connection {self.cfg.connection!r}: {exc}"
            ) from exc
        if signing is not None:
            try:
                signing.attach(conn)
            except ValueError as exc:
                conn.close()
                raise LinkError(str(exc)) from None
        self._datagram_link = isinstance(
            conn, mavutil.mavudp
        )  # frames never span datagrams (see _recv_msg)
        if getattr(conn, "udp_server", False):
            # pymavlink's udpin writes to every sender it ever heard: write to the vehicle only
            self.udp_peers = OnePeerUdp(conn, candidates=UDPIN_MAX_PEERS)
        self._conn, self._signing = conn, signing
        self._mav = conn.mav
        self._fast_paths(conn, signing)
        self.heartbeat_if_due(time.monotonic())

    def _fast_paths(self, conn: Any, signing: SigningPolicy | None) -> None:
        """On an unsigned MAVLink 2 link: state frames decoded by :class:`FastDecoder` (UDP)
        and commands packed by :func:`pack_v2`, the same messages and bytes as pymavlink's."""
        mav, cfg = conn.mav, self.cfg
        dialect = sys.modules[type(mav).__module__]
        if signing is not None or mav.signing.sign_outgoing:
            return
        from companion.runtime import wire_kernel  # numba: only a fast link needs it

        if self._datagram_link and mav.callback is None:
            self._fast = FastDecoder(dialect, STATE_MESSAGES)
            if self.cfg.profile == "sitl" and self.session is None:
                self._frame_ids = tuple(  # type: ignore[assignment]
                    getattr(dialect, f"MAVLink_{name.lower()}_message").id
                    for name in STATE_MESSAGES
                )
                self._parse_frame = wire_kernel.parse_state_frame
                self._not_the_layout = wire_kernel.NOT_THE_LAYOUT
                vehicle = (cfg.target_system, cfg.target_component, cfg.source_component)
                self._parse_args = (
                    wire_kernel.frame_plan(dialect, STATE_MESSAGES),
                    np.array(vehicle, dtype=np.int64),
                    *wire_kernel.scratch_float32(),
                )
                if isinstance(conn, memory.MemoryConnection):
                    from companion.runtime import frame_kernel

                    self._check_frame = frame_kernel.check_state_frame
        if mav.send_callback is None and float(dialect.WIRE_PROTOCOL_VERSION) == 2.0:
            self._hil_codec = codec = MessageCodec.of(dialect, "HIL_ACTUATOR_CONTROLS")
            cls = dialect.MAVLink_hil_actuator_controls_message
            if cls.unpacker.size == wire_kernel.HIL_PAYLOAD_LEN:
                self._pack_hil = wire_kernel.pack_actuator_controls
                self._hil_buf = np.zeros(wire_kernel.HIL_FRAME_SIZE, dtype=np.uint8)
                self._hil_args = (codec.msg_id, int(cls.crc_extra))
                self._f32 = wire_kernel.scratch_float32()
        self._warm_up()

    def _warm_up(self) -> None:
        """Run the compiled parse and pack once on scratch bytes (numba compiles them, or
        loads them from its cache, now: not on the first frame or the first answer)."""
        if self._parse_frame is not None:  # a datagram of another length: refused at once
            self._parse_frame(np.frombuffer(bytes(1), np.uint8), *self._parse_args, np.empty(20))
        if self._check_frame is not None:
            empty = np.frombuffer(bytes(1), np.uint8)
            self._check_frame(empty, *self._parse_args, np.empty(20), np.zeros(4))
        if self._pack_hil is not None:
            scratch = np.zeros_like(self._hil_buf)
            self._pack_hil(scratch, 0, 1, 191, *self._hil_args, 0, np.zeros(6), *self._f32)

    def close(self) -> None:
        """Close the connection, then the signing policy (persists its timestamp). Idempotent."""
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:  # pragma: no cover - closing a dead socket
                pass
            self._conn = None
        if self._signing is not None:
            self._signing.close()
            self._signing = None

    def local_address(self) -> tuple | None:
        """The bound local (host, port) of a UDP connection (e.g. an ephemeral udpout port), else ``None``."""
        sock = getattr(self._conn, "port", None)
        try:
            return sock.getsockname() if sock is not None else None
        except (AttributeError, OSError):
            return None

    @property
    def signing(self) -> SigningPolicy | None:
        """The signing policy while the link is open and signed, else ``None``."""
        return self._signing

    def rejection_events(self, now: float, min_interval_s: float = 1.0) -> list[tuple[str, int]]:
        """``(reason, count)`` for each rejection counter that grew since it was last reported.

        A reason is reported at most once per ``min_interval_s`` (s, on the
        caller's clock ``now``), so a flood cannot swamp the telemetry bus; the
        count is that reason's total so far.
        """
        c = self.counters
        total = c.rx_rejected
        if total == self._reported_total:
            return []
        out = []
        for name in REJECTION_REASONS:
            n = getattr(c, name)
            if (
                n > self._reported.get(name, 0)
                and now - self._reported_at.get(name, -math.inf) >= min_interval_s
            ):
                self._reported[name] = n
                self._reported_at[name] = now
                out.append((name, n))
        self._reported_total = sum(self._reported.values())
        return out

    @property
    def vehicle_heard(self) -> bool:
        """True once a message from the vehicle (accepted by the filters) has arrived."""
        return self._vehicle_heard

    def _send(self, fn, *args) -> None:
        try:
            fn(*args)
            self.counters.tx_messages += 1
        except OSError as exc:
            # an unreachable peer (ECONNREFUSED on udpout) must not stop the loop
            _log.debug("send failed: %s", exc)

    def heartbeat_if_due(self, now: float) -> None:
        """Send HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) if a period has passed, and service the
        autopilot session (command resends, stall checks) on the same clock."""
        if self.session is not None:
            self.session.tick(now)
        if now - self._last_hb < self.cfg.heartbeat_period_s:
            return
        self._last_hb = now
        self._send(
            self._mav.heartbeat_send,
            _M.MAV_TYPE_ONBOARD_CONTROLLER,
            _M.MAV_AUTOPILOT_INVALID,
            0,
            0,
            _M.MAV_STATE_ACTIVE,
        )

    def request_streams(self, rate_hz: float) -> None:
        """Autopilot profile: the rate (Hz) to ask ATTITUDE and LOCAL_POSITION_NED at.

        The request goes out when the vehicle's first HEARTBEAT arrives (at once if
        it already has), and again after a stall or a reboot.
        """
        if self.session is None:
            return
        self.session.rate_hz = float(rate_hz)
        if self.session.heard:
            self.session.request_streams(time.monotonic(), "rate changed")

    def _command_long(self, command: int, params: tuple[float, ...], confirmation: int) -> None:
        self._send(
            self._mav.command_long_send,
            self.cfg.target_system,
            self.cfg.target_component,
            command,
            confirmation,
            *params,
        )

    # -- the vehicle's state as the session sees it -----------------------------------------
    @property
    def may_send_actuators(self) -> bool:
        """Actuator commands go out: always on the sitl profile; autopilot: armed or bench."""
        return self.session is None or self.session.may_send_actuators

    @property
    def engaged(self) -> bool:
        """The trajectory may run: sitl profile always; autopilot: armed (or bench) and in mode."""
        return self.session is None or self.session.engaged

    def route_refusal(self) -> str | None:
        """Why the configured output must not be used on the identified firmware, or ``None``.

        Also a refusal: a stream the state needs that the firmware does not send
        (:meth:`AutopilotSession.rate_refusal`).

        A route the firmware is known to ignore is a refusal unless
        :attr:`LinkConfig.force_output`, in which case it is a warning (logged once).
        """
        if self.session is None:
            return None
        verdict = self.session.verdict()
        if verdict.honoured is not False:
            return None if self.cfg.force_output else self.session.rate_refusal()
        if self.cfg.force_output:
            if not self._route_reported:
                self._route_reported = True
                _log.warning("%s; sending anyway (--force-output)", verdict.reason)
            return None
        return verdict.reason

    def waiting_for(self) -> str:
        """Why the trajectory has not started (``""``: it may start)."""
        return self.session.waiting_for() if self.session is not None else ""

    def take_link_events(self) -> list[LinkEvent]:
        """The autopilot session's events since the last call."""
        return self.session.take_events() if self.session is not None else []

    def statustext(self, text: str, severity: int = 4) -> None:
        """Send STATUSTEXT (default MAV_SEVERITY_WARNING), truncated to 50 characters."""
        self._send(self._mav.statustext_send, severity, text.encode("ascii", "replace")[:50])

    # -- receive ----------------------------------------------------------------------------
    def poll(self, timeout: float, clock=time.monotonic) -> list[StateFrame]:
        """Wait up to ``timeout`` s for data; return the state frames completed meanwhile (oldest first).

        Once a frame is complete, input still queued is read for at most
        ``cfg.drain_after_frame_s`` more (a newer frame queued behind it, after a
        stall, is returned too, so the loop can take the newest); the rest waits
        for the next call, so a flood of other traffic cannot delay the answer.
        """
        frames: list[StateFrame] = []
        conn = self._conn
        if conn is None:
            raise LinkError("link is not open")
        deadline = clock() + max(0.0, timeout)
        drain_s = self.cfg.drain_after_frame_s
        first_done = 0.0
        if self._nothing_buffered(conn):
            self._wait(conn, deadline - clock())  # no receive that could only come back empty
        while True:
            got_any = False
            while True:
                if frames and (clock() - first_done >= drain_s or not self._more_queued(conn)):
                    break
                try:
                    msg = self._recv_msg(conn, clock)
                except (OSError, ValueError) as exc:
                    self.counters.bad_data += 1
                    _log.debug("receive error: %s", exc)
                    msg = None
                if msg is None:
                    break
                got_any = True
                frame = msg if type(msg) is StateFrame else self._handle(msg, clock)
                if frame is not None:
                    if not frames:
                        first_done = frame.rx_time
                    frames.append(frame)
            if frames:
                return frames
            remaining = deadline - clock()
            if remaining <= 0:
                return frames
            if not got_any:
                self._wait(conn, remaining)

    def _nothing_buffered(self, conn) -> bool:
        """On UDP: no message is waiting outside the socket (decoded or in pymavlink's buffer)."""
        return self._datagram_link and not self._fast_queue and conn.mav.buf_len() == 0

    def _more_queued(self, conn) -> bool:
        """Whether a receive now could return something (on UDP: asked of the socket, which
        is cheaper than a receive that comes back empty)."""
        if not self._nothing_buffered(conn):
            return True
        try:
            return bool(conn.select(0.0))
        except (OSError, ValueError):  # pragma: no cover - select on a closed fd
            return True  # the receive reports it

    @staticmethod
    def _wait(conn, timeout: float) -> None:
        """Wait up to ``timeout`` s for the socket to become readable."""
        try:
            conn.select(max(0.0, timeout))
        except (OSError, ValueError):  # pragma: no cover - select on a closed fd
            time.sleep(min(max(0.0, timeout), 0.001))

    def _recv_msg(self, conn, clock=time.monotonic):
        """The next message (or a whole :class:`StateFrame`), or ``None``. On UDP a datagram
        is parsed on its own.

        pymavlink's UDP connection keeps one parse buffer across datagrams, so
        the partial frame of a junk datagram would swallow the start of the next
        one (a lost state frame). A frame never spans datagrams on UDP: the rest
        of the datagram read last is parsed first, and a partial frame left at
        its end is dropped and counted in ``bad_data`` (docs/hardening.md).
        """
        if self._fast_queue:
            return self._fast_queue.popleft()
        mav = conn.mav
        if self._datagram_link and mav.buf_len() > 0:
            msg = mav.parse_char(b"")
            if msg is not None:
                conn.post_message(msg)
                return msg
            self.counters.bad_data += 1
            mav.buf, mav.buf_index = bytearray(), 0
        if self._fast is None:
            return conn.recv_msg()
        return self._recv_datagram(conn, self._fast, clock)

    def _recv_datagram(self, conn, fast: FastDecoder, clock=time.monotonic):
        """:meth:`_recv_msg` on an unsigned UDP link: one datagram, its state messages fast.

        A datagram that is one whole state frame from the vehicle comes back as its
        :class:`StateFrame` (:meth:`_whole_frame`). Otherwise the frames
        :class:`FastDecoder` takes are queued (they skip pymavlink's per-connection
        message cache, which the companion never reads); the rest of the datagram
        goes through pymavlink as on any other link.
        """
        data = conn.recv()
        if not data:
            return None
        if conn.first_byte:
            conn.auto_mavlink_version(data)
        mav = conn.mav
        if self._frame_ids is not None:
            frame = self._whole_frame(fast, data, clock)
            if frame is not None:
                mav.total_bytes_received += len(data)
                mav.total_packets_received += 3
                return frame
        msgs, used = fast.split(data)
        mav.total_bytes_received += used
        mav.total_packets_received += len(msgs)
        self._fast_queue.extend(msgs)
        if used < len(data):
            msg = mav.parse_char(data[used:])
            if msg is not None:
                conn.post_message(msg)
                self._fast_queue.append(msg)
        return self._fast_queue.popleft() if self._fast_queue else None

    def _whole_frame(self, fast: FastDecoder, data: bytes, clock) -> StateFrame | None:
        """``data`` as one state frame (sitl profile), or ``None`` if it is anything else.

        Taken only when the datagram is exactly ATTITUDE, LOCAL_POSITION_NED and
        FFB_ACTUATOR_STATE from the vehicle with one time stamp; then the frame,
        the counters and the link's state are those :meth:`_handle` gives the three
        messages, without building them. Anything else (``None``) goes that way.
        A datagram in the frame's fixed layout (no payload truncated) is read in one
        compiled call (:func:`companion.runtime.wire_kernel.parse_state_frame`), any
        other through ``fast``.
        """
        parse = self._parse_frame
        if parse is not None:
            x = np.empty(20)
            n, t_us = parse(np.frombuffer(data, np.uint8), *self._parse_args, x)
            if n >= 0:
                if self.udp_peers is not None and self._from_second_vehicle():
                    return None
                self._compiled_frame_accepted(t_us, x)
                return self.frame_of(x, n, t_us, clock())
            if n != self._not_the_layout:
                return None  # another sender, or inconsistent: counted on the usual way
        got = fast.fields(data)
        if got is None or len(got) != 3:
            return None
        (a_id, a_sys, a_comp, att), (p_id, p_sys, p_comp, pos), (s_id, s_sys, s_comp, act) = got
        if (a_id, p_id, s_id) != self._frame_ids:
            return None
        if not (
            self._is_vehicle(a_sys, a_comp)
            and self._is_vehicle(p_sys, p_comp)
            and self._is_vehicle(s_sys, s_comp)
        ):
            return None
        t_ms = int(act[0]) // 1000
        if att[0] != t_ms or pos[0] != t_ms:
            return None  # inconsistent: counted on the usual way
        self._frame_accepted()
        self._att = _AttitudeFields._make(att)
        self._pos = _PositionFields._make(pos)
        return state_from_mavlink(self._att, self._pos, _ActuatorFields(*act), clock())

    def _compiled_frame_accepted(self, t_us: int, x: np.ndarray) -> None:
        """:meth:`_frame_accepted` of a frame the compiled parser read into ``x``."""
        self._frame_accepted()
        self._att = self._pos = _FrameFields(t_us // 1000, x)

    @staticmethod
    def frame_of(x: np.ndarray, count: int, time_usec: int, rx_time: float) -> StateFrame:
        """The :class:`StateFrame` of a state the compiled parser read into ``x`` (its
        vectors are views of ``x``; ``count`` actuator states; ``rx_time`` monotonic s)."""
        return StateFrame(
            time_usec, x[0:3], x[3:6], x[6:9], x[9:12], x[12 : 12 + count], rx_time
        )  # fmt: skip

    def lockstep_frame(
        self, limits: np.ndarray, clock=time.monotonic
    ) -> tuple[np.ndarray, int, int, int, float] | None:
        """The loop's lockstep way on a memory pipe: the one datagram waiting, when it is a
        whole state frame from the vehicle in the fixed layout, read and judged in one
        compiled call (:func:`companion.runtime.frame_kernel.check_state_frame`, the
        failsafe's ``limits``).

        Returns ``(x, count, time_usec, problem, rx_time)`` for such a frame, which is then
        taken as :meth:`poll` takes it (counters, link state; :meth:`frame_of` makes its
        :class:`StateFrame`). Returns ``None``, with nothing read or changed, when it
        cannot: no compiled parser on this link, other input waiting or buffered, or a
        datagram that is anything else (left in the inbox for :meth:`poll`, which
        judges and counts it as usual).
        """
        check, conn = self._check_frame, self._conn
        if check is None or conn is None:
            return None
        inbox = conn.inbox
        if len(inbox) != 1 or self._fast_queue or conn.first_byte or conn.mav.buf_len():
            return None
        data = inbox.popleft()
        rx_time = clock()
        x = np.empty(20)
        n, t_us, problem = check(np.frombuffer(data, np.uint8), *self._parse_args, x, limits)
        if n < 0:
            inbox.appendleft(data)
            return None
        mav = conn.mav
        mav.total_bytes_received += len(data)
        mav.total_packets_received += 3
        self._compiled_frame_accepted(t_us, x)
        return x, n, t_us, problem, rx_time

    def _frame_accepted(self) -> None:
        """The counters and link state of a whole state frame taken from the vehicle."""
        self.counters.rx_messages += 3
        self._vehicle_heard = True
        if self.udp_peers is not None:
            self.udp_peers.pin()
        self.counters.frames += 1

    def _is_vehicle(self, src_sys: int, src_comp: int) -> bool:
        """A message from these ids passes :meth:`_handle`'s sender filter (not an echo)."""
        cfg = self.cfg
        return (
            src_sys == cfg.target_system
            and src_comp != cfg.source_component
            and (not cfg.target_component or src_comp == cfg.target_component)
            and not self._from_second_vehicle()
        )

    def _from_second_vehicle(self) -> bool:
        """``udpin``: the datagram being parsed has the vehicle's ids but another address
        than the vehicle's, which was heard within :data:`~mavlink_defs.peers.HANDOVER_S`."""
        peers = self.udp_peers
        return peers is not None and peers.from_other_peer(HANDOVER_S)

    def _second_vehicle_seen(self) -> None:
        """Say once per address that a second vehicle with the vehicle's ids is ignored, for
        at most :data:`UDPIN_MAX_PEERS` addresses (the rest are counted, not said)."""
        peers = self.udp_peers
        assert peers is not None and peers.sender is not None and peers.peer is not None
        if not peers.say_second_peer(UDPIN_MAX_PEERS):
            return
        detail = (
            f"a second vehicle with system id {self.cfg.target_system} at "
            f"{peers.sender[0]}:{peers.sender[1]} is ignored: the companion follows the one at "
            f"{peers.peer[0]}:{peers.peer[1]}"
        )
        if self.session is not None:
            self.session.say("second_vehicle", detail, logging.WARNING)
        else:
            _log.warning(detail)

    def _handle(self, msg, clock) -> StateFrame | None:
        mtype = msg.get_type()
        c = self.counters
        if mtype == "BAD_DATA":
            if is_signing_rejection(msg):
                c.rx_rejected_signing += 1
            else:
                c.bad_data += 1
            return None
        c.rx_messages += 1
        cfg = self.cfg
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys == cfg.target_system and src_comp == cfg.source_component:
            c.rx_echo += 1  # our own message echoed by a router
            return None
        if src_sys != cfg.target_system or (
            cfg.target_component and src_comp != cfg.target_component
        ):
            c.rx_foreign += 1
            return None
        if self._from_second_vehicle():
            c.rx_foreign += 1
            self._second_vehicle_seen()
            return None
        if getattr(msg, "target_system", 0) not in (0, cfg.target_system) or getattr(
            msg, "target_component", 0
        ) not in (0, cfg.source_component):
            c.rx_other_target += 1
            return None
        self._vehicle_heard = True
        if self.udp_peers is not None:
            # after the sender filter and signing; a vehicle that moves to a new port is followed
            self.udp_peers.pin()
        if self.session is not None:
            self.session.on_message(msg, clock())
            if mtype == "COMMAND_ACK" and int(msg.command) == _M.MAV_CMD_DO_SET_ACTUATOR:
                self._do_set_actuator_ack(int(msg.result))
        if mtype == "ATTITUDE":
            self._att = msg
            if self.cfg.profile == "autopilot":
                self._unpair_stale_position(int(msg.time_boot_ms))
                if self.cfg.require_position and self._pos is None:
                    return None  # no position yet: not a usable tri-rotor state
                return self._frame(None, clock)
        elif mtype == "LOCAL_POSITION_NED":
            self._pos = msg
        elif mtype == "FFB_ACTUATOR_STATE" and self.cfg.profile == "sitl":
            return self._frame(msg, clock)
        elif mtype == "FFB_PLANT_STATUS":
            self._vehicle_status = {name: int(getattr(msg, name)) for name in VEHICLE_STATUS_FIELDS}
        elif mtype == "NAMED_VALUE_FLOAT":
            name = (
                msg.name
                if isinstance(msg.name, str)
                else bytes(msg.name).decode("ascii", "replace")
            )
            name = name.split("\0", 1)[0]
            last = self.named_values.get(name, [])[-1:]
            self.named_values[name] = [*last, (clock(), float(msg.value))]
        elif mtype == "STATUSTEXT":
            if len(self._vehicle_texts) == self._vehicle_texts.maxlen:
                c.vehicle_texts_dropped += 1
            text = (
                msg.text
                if isinstance(msg.text, str)
                else bytes(msg.text).decode("ascii", "replace")
            )
            self._vehicle_texts.append((int(msg.severity), text.split("\0", 1)[0]))
            c.vehicle_texts += 1
        return None

    def _unpair_stale_position(self, attitude_ms: int) -> None:
        """Autopilot profile: forget the newest LOCAL_POSITION_NED when it cannot belong with
        an ATTITUDE stamped ``attitude_ms`` (the vehicle's ``time_boot_ms``): stamped after it
        (from before a reboot: the vehicle's clock went back, and a rebooted vehicle streams
        its attitude before its position) or more than ``position_max_age_s`` before it (the
        position stream stopped). A frame then waits for a position of its own
        (``require_position``) or carries none, never an old vehicle's."""
        pos = self._pos
        if pos is None:
            return
        age_ms = attitude_ms - int(pos.time_boot_ms)
        if 0 <= age_ms <= 1e3 * self.cfg.position_max_age_s:
            return
        self._pos = None
        self.counters.positions_unpaired += 1
        _log.warning(
            "LOCAL_POSITION_NED at %d ms not paired with ATTITUDE at %d ms (%s): no position "
            "until a new one comes",
            int(pos.time_boot_ms), attitude_ms,
            "the vehicle's clock went back" if age_ms < 0 else "too old",
        )  # fmt: skip

    def _do_set_actuator_ack(self, result: int) -> None:
        """The actuator stream's own acks: a refusal means the route has no effect; say so once."""
        if result == _M.MAV_RESULT_ACCEPTED or self._do_set_actuator_refused:
            return
        self._do_set_actuator_refused = True
        name = _M.enums["MAV_RESULT"][result].name if result in _M.enums["MAV_RESULT"] else result
        detail = f"MAV_CMD_DO_SET_ACTUATOR refused with {name}: the commands have no effect"
        if self.session is not None:
            self.session.say("route_refused", detail, logging.ERROR)

    def take_vehicle_reports(self) -> tuple[dict[str, int] | None, list[tuple[int, str]]]:
        """The vehicle's newest ``FFB_PLANT_STATUS`` counters (``None`` if none arrived since the
        last call) and its ``STATUSTEXT`` messages since the last call as ``(severity, text)``."""
        status, self._vehicle_status = self._vehicle_status, None
        if not self._vehicle_texts:  # the usual step: nothing said
            return status, []
        texts = list(self._vehicle_texts)
        self._vehicle_texts.clear()
        return status, texts

    def _frame(self, act, clock) -> StateFrame | None:
        if self._att is None:
            self.counters.frames_inconsistent += 1
            return None
        if act is not None:
            t_ms = int(act.time_usec) // 1000
            if self._att.time_boot_ms != t_ms or (
                self._pos is not None and self._pos.time_boot_ms != t_ms
            ):
                self.counters.frames_inconsistent += 1
        self.counters.frames += 1
        return state_from_mavlink(self._att, self._pos, act, clock())

    # -- send -------------------------------------------------------------------------------
    def send_actuators(self, normalised: np.ndarray, time_usec: int) -> None:
        """Send normalised actuator commands (see docs/CONTRACTS.md) answering frame ``time_usec``."""
        if not self.may_send_actuators:
            self.counters.tx_gated += 1
            return
        out = self.cfg.output
        if out == "hil" and self._hil_codec is not None:
            try:  # as _send, without its indirection: every frame's answer
                self._send_hil_packed(self._hil_codec, int(time_usec), normalised)
                self.counters.tx_messages += 1
            except OSError as exc:
                _log.debug("send failed: %s", exc)
            return
        controls = np.asarray(normalised, dtype=float).tolist()
        if out == "hil":
            padded = controls + [0.0] * (16 - len(controls))
            self._send(
                self._mav.hil_actuator_controls_send,
                int(time_usec),
                padded,
                _M.MAV_MODE_FLAG_SAFETY_ARMED,
                0,
            )
        elif out in ("set_actuator_control_target", "ardupilot_lua"):
            padded = controls + [0.0] * (8 - len(controls))
            self._send(
                self._mav.set_actuator_control_target_send,
                int(time_usec),
                0,
                self.cfg.target_system,
                self.cfg.target_component,
                padded,
            )
        elif out == "do_set_actuator":
            params = controls[:6] + [math.nan] * (
                6 - len(controls[:6])
            )  # NaN: leave that actuator unchanged
            self._send(
                self._mav.command_long_send,
                self.cfg.target_system,
                self.cfg.target_component,
                _M.MAV_CMD_DO_SET_ACTUATOR,
                0,
                *params,
                0.0,
            )
        else:  # pragma: no cover - validated in LinkConfig
            raise ValueError(f"unknown output {out!r}")

    def _send_hil_packed(self, codec: MessageCodec, time_usec: int, normalised) -> None:
        """``hil_actuator_controls_send(time_usec, controls, SAFETY_ARMED, 0)`` on an unsigned
        link: the same bytes and bookkeeping as pymavlink's ``MAVLink.send``, packed directly
        (one compiled call, :func:`companion.runtime.wire_kernel.pack_actuator_controls`;
        what it refuses by :func:`pack_v2`, which raises as pymavlink would)."""
        mav = self._mav
        controls = np.asarray(normalised, dtype=float)
        n = 0
        if self._pack_hil is not None and controls.ndim == 1 and 0 <= time_usec < 1 << 63:
            buf = self._hil_buf
            n = self._pack_hil(
                buf, mav.seq, mav.srcSystem, mav.srcComponent, *self._hil_args, time_usec,
                controls, *self._f32,
            )  # fmt: skip
        if n:
            data = buf.tobytes()
        else:
            values = controls.tolist()
            values = [time_usec, 0, *values, *[0.0] * (16 - len(values))]  # wire order
            values.append(_M.MAV_MODE_FLAG_SAFETY_ARMED)
            data = pack_v2(
                codec, codec.payload.pack(*values), mav.seq, mav.srcSystem, mav.srcComponent
            )
        self._write_packed(data)

    def _write_packed(self, data: bytes) -> None:
        """A datagram packed here onto the wire, with pymavlink's ``MAVLink.send`` bookkeeping."""
        mav = self._mav
        mav.file.write(data)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(data)

    @property
    def packs_commands(self) -> bool:
        """Whether :meth:`command_arguments` is available (an unsigned MAVLink 2 link)."""
        return self._pack_hil is not None

    def command_arguments(self, time_usec: int) -> tuple:
        """The arguments of :func:`companion.runtime.wire_kernel.pack_actuator_controls`
        for the HIL_ACTUATOR_CONTROLS answering frame ``time_usec`` (us), the controls left
        out (they follow ``time_usec`` in its order): for a caller that packs the command
        in a compiled call of its own and then sends it with :meth:`send_packed`."""
        mav = self._mav
        bits, value = self._f32
        return (
            self._hil_buf, mav.seq, mav.srcSystem, mav.srcComponent, *self._hil_args,
            time_usec, bits, value,
        )  # fmt: skip

    def send_packed(self, nbytes: int) -> None:
        """Send the command packed into :meth:`command_arguments`' buffer (``nbytes`` long):
        as :meth:`send_actuators` sends it (the same gate, counters and send errors)."""
        if not self.may_send_actuators:
            self.counters.tx_gated += 1
            return
        try:
            self._write_packed(self._hil_buf[:nbytes].tobytes())
            self.counters.tx_messages += 1
        except OSError as exc:
            _log.debug("send failed: %s", exc)

    def release_outputs(self, time_usec: int) -> None:
        """``ardupilot_lua``: tell the script to stop driving the outputs now (all controls NaN).

        Without it the script releases them on its own timeout. Other routes: nothing to do.
        """
        if self.cfg.output != "ardupilot_lua" or self._conn is None:
            return
        self._send(
            self._mav.set_actuator_control_target_send,
            int(time_usec),
            0,
            self.cfg.target_system,
            self.cfg.target_component,
            [math.nan] * 8,
        )
