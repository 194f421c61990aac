"""The plant's MAVLink server: real-time and lockstep loops around :class:`Plant`.

I/O lives here and only here: the socket (through :class:`Link`), the
monotonic clock, STATUSTEXT and log lines. Decoding and validation of what
arrives is the pure :func:`sitl_plant.protocol.receive`; the vehicle is the
pure :class:`sitl_plant.plant.Plant`. Protocol: docs/CONTRACTS.md and
docs/sitl_plant.md.

* Both modes wait for the companion's first packet (from the configured
  system/component) before plant time starts; state frames go only to that
  companion's address.
* Lockstep: frame ``t_k`` out, wait for the command stamped ``t_k`` (re-send the
  frame every ``resend_s`` wall seconds meanwhile), apply it for one control
  period, frame ``t_{k+1}`` out. No clock involved, so runs are bit-identical.
* Real time: plant time follows the monotonic clock from the first packet on;
  a deadline scheduler (``t0 + k T``, never ``now + T``) integrates each
  control period, each physics sub-step using the newest command that had
  arrived by its start (zero-order hold), and publishes the frame. Without a
  valid command for ``command_timeout_s`` the actuator failsafe engages
  (:func:`sitl_plant.vehicles.failsafe_setpoints`).
* Signing (``ServerConfig.signing``): every outgoing frame is MAVLink 2 signed
  and every parsed incoming message is checked by the
  :class:`mavlink_defs.signing.SigningPolicy` before anything else; a rejection
  counts in ``rejected`` (``FFB_PLANT_STATUS.commands_rejected``) and in the
  local ``rejected_signing``. Until a message of the companion is accepted the
  plant does not know where to send, so an unsigned companion never gets a frame.
* Autopilot emulation (``ServerConfig.autopilot``, :mod:`sitl_plant.autopilots`):
  HEARTBEAT and AUTOPILOT_VERSION of that firmware, state messages at its
  stream intervals (no FFB_ACTUATOR_STATE, no FFB_PLANT_STATUS), COMMAND_LONG
  answered with COMMAND_ACK, actuator commands applied only on the route the
  firmware honours. With ``udpout`` (pointed at a listening companion) plant
  time starts at once, as a powered-up autopilot's does.
* Ground stations (emulated autopilots only): any other system may send
  HEARTBEAT and COMMAND_LONG (arming, modes, stream rates, message requests);
  on ``udpin`` each such peer address is remembered
  (:class:`sitl_plant.autopilots.peers.GroundStations`: at most
  ``max_ground_stations``, forgotten after ``ground_station_timeout_s`` quiet)
  and gets HEARTBEAT, STATUSTEXT, its own streams at its own rates, and the
  answers to its commands. Actuator commands from them are rejected, never
  applied: only the companion drives the plant. The companion's link, lockstep
  included, is unchanged.
"""

from __future__ import annotations

import logging
import math
import operator
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavlink_defs import connect, load_dialect
from mavlink_defs.peers import HANDOVER_S, OnePeerUdp
from mavlink_defs.signing import REJECT_PREFIX, SigningConfig, SigningPolicy
from sitl_plant.autopilots import AUTOPILOT_NAMES, make_autopilot
from sitl_plant.autopilots.base import COMPANION
from sitl_plant.autopilots.peers import GroundStations
from sitl_plant.link_impairment import ImpairmentSpec, LinkImpairment
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.protocol import (
    COMMAND_MESSAGES,
    IGNORED,
    MALFORMED,
    REJECTED,
    AwaitedCommand,
    Command,
    PeerMessage,
    Rejected,
    RxPolicy,
    StampWindow,
    StateFramePacker,
    receive,
    state_frame,
)
from sitl_plant.vehicles import failsafe_setpoints

_log = logging.getLogger(__name__)

#: Addresses of refused second companions that are logged and said by STATUSTEXT (later ones
#: are only counted as rejected), so many senders cannot flood the log.
SECOND_COMPANIONS_SAID = 8


@dataclass(frozen=True)
class ServerConfig:
    """How the plant talks and keeps time.

    Attributes:
        connection: pymavlink connection string the plant opens (udpin binds).
        lockstep: lockstep (True) or real time (False).
        control_rate_hz: state frames per second of plant time (Hz).
        duration_s: stop after this much plant time (s); None = run until stopped.
        command_timeout_s: real time: seconds without a valid command before the failsafe.
        resend_s: lockstep: wall seconds between re-sends of an unanswered frame.
        companion_system, companion_component: the only accepted command source.
        plant_system, plant_component: the plant's own MAVLink ids.
        statustext_per_s: at most this many STATUSTEXT/log reports of bad input per wall second.
        max_lag_s: real time: when the loop falls this far behind the clock, it
            re-anchors the schedule instead of racing to catch up.
        frame_datagram: send the three messages of a state frame in one UDP
            datagram (one write: the default) instead of one datagram each. Same
            bytes, same order; pymavlink's ``recv_msg`` returns them one by one either
            way. One datagram wakes the companion once per frame and is read by its
            compiled parse. An emulated firmware (``autopilot``) sends one datagram
            per message, as its streams come.
        signing: MAVLink 2 signing (key file, mode); ``None`` = unsigned link.
        autopilot: emulate that firmware's MAVLink surface (one of
            :data:`sitl_plant.autopilots.AUTOPILOT_NAMES`); ``None`` = the plain plant.
        pilot_arm_s: with ``autopilot``: an emulated pilot arms the vehicle (PX4: and asks
            for OFFBOARD until granted) this many wall seconds after start; ``None``: never.
        impairment: packet loss and added delay of the control traffic, in plant time
            (:mod:`sitl_plant.link_impairment`); ``None`` = a perfect link.
        max_ground_stations: with ``autopilot`` on ``udpin``: at most this many ground
            stations served beside the companion.
        ground_station_timeout_s: a ground station not heard for this many wall seconds
            is forgotten.
    """

    connection: str = "udpin:127.0.0.1:14560"
    lockstep: bool = False
    control_rate_hz: int = 250
    duration_s: float | None = None
    command_timeout_s: float = 0.1
    resend_s: float = 0.5
    companion_system: int = 1
    companion_component: int = 191
    plant_system: int = 1
    plant_component: int = 1
    statustext_per_s: float = 5.0
    max_lag_s: float = 0.25
    frame_datagram: bool = True
    signing: SigningConfig | None = None
    autopilot: str | None = None
    pilot_arm_s: float | None = None
    impairment: ImpairmentSpec | None = None
    max_ground_stations: int = 8
    ground_station_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.autopilot is not None and self.autopilot not in AUTOPILOT_NAMES:
            raise ValueError(
                f"unknown autopilot {self.autopilot!r} (one of {', '.join(AUTOPILOT_NAMES)})"
            )
        if self.pilot_arm_s is not None and not (
            math.isfinite(self.pilot_arm_s) and self.pilot_arm_s >= 0
        ):
            raise ValueError(f"pilot_arm_s must be >= 0 s, got {self.pilot_arm_s!r}")
        if not (isinstance(self.control_rate_hz, int) and self.control_rate_hz > 0):
            raise ValueError(
                f"control_rate_hz must be a positive integer (Hz), got {self.control_rate_hz!r}"
            )
        if self.duration_s is not None and not (
            math.isfinite(self.duration_s) and self.duration_s >= 0
        ):
            raise ValueError(f"duration_s must be >= 0 s, got {self.duration_s!r}")
        if not (isinstance(self.max_ground_stations, int) and self.max_ground_stations >= 0):
            raise ValueError(
                f"max_ground_stations must be an integer >= 0, got {self.max_ground_stations!r}"
            )
        for name in (
            "command_timeout_s",
            "resend_s",
            "statustext_per_s",
            "max_lag_s",
            "ground_station_timeout_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("companion_system", "companion_component", "plant_system", "plant_component"):
            value = getattr(self, name)
            if not (0 <= value <= 255):
                raise ValueError(f"{name} must be within 0..255, got {value!r}")


@dataclass
class Counters:
    """The FFB_PLANT_STATUS counters, plus local-only ones."""

    accepted: int = 0
    rejected: int = 0
    clamped: int = 0
    malformed: int = 0
    failsafe_entries: int = 0
    ignored: int = (
        0  # well-formed messages from others (or aimed at others): logged, not on the wire
    )
    rejected_signing: int = 0  # of ``rejected``: unsigned / badly signed / replayed / too old
    deadline_misses: int = 0  # real time: frames published more than a period late
    frames: int = 0

    def problems(self) -> tuple[int, ...]:
        """The counters of things that went wrong (``accepted`` grows every frame in lockstep)."""
        return (self.rejected, self.clamped, self.malformed, self.failsafe_entries)


class Link:
    """A MAVLink connection that talks to exactly one peer (the companion).

    For ``udpin`` connections writes go only to the peer pinned with
    :attr:`peer` (:class:`mavlink_defs.peers.OnePeerUdp` with no candidates), so
    packets from strangers cannot redirect the plant's output. ``udpout``
    (an emulated autopilot pointed at a listening companion) writes to its
    configured address.
    """

    def __init__(self, connection: str, system: int, component: int) -> None:
        self.conn = connect(connection, system, component)
        self.mav = self.conn.mav
        self._udp_server = bool(getattr(self.conn, "udp_server", False))
        self._peers = OnePeerUdp(self.conn) if self._udp_server else None
        self._sock: Any = getattr(self.conn, "port", None)
        self.tx_messages = 0

    @property
    def peer(self) -> Any:
        """The companion's address (udpin; ``None`` until heard)."""
        return self._peers.peer if self._peers is not None else None

    @peer.setter
    def peer(self, addr: Any) -> None:
        if self._peers is not None:
            self._peers.pin(addr)

    def second_peer(self) -> bool:
        """The datagram being parsed is from another address than the companion's, which was
        heard within :data:`~mavlink_defs.peers.HANDOVER_S` (udpin only; else False)."""
        return self._peers is not None and self._peers.from_other_peer(HANDOVER_S)

    def say_second_peer(self, limit: int) -> bool:
        """Whether the second peer sending the datagram being parsed is to be reported now
        (:meth:`mavlink_defs.peers.OnePeerUdp.say_second_peer`; udpin only, else False)."""
        return self._peers is not None and self._peers.say_second_peer(limit)

    @property
    def ready(self) -> bool:
        """Whether the plant knows where to send (udpin: once the companion was heard)."""
        return self._peers is None or self._peers.peer is not None

    def fileno(self) -> int:
        """File descriptor to wait on with select."""
        if self._sock is not None and hasattr(self._sock, "fileno"):
            return self._sock.fileno()
        return self.conn.fd

    def recv(self) -> tuple[bytes, Any] | None:
        """One datagram (or chunk) and its source address, or None when nothing is waiting."""
        try:
            if self._peers is not None:
                return self._peers.recv_from()
            data = self.conn.recv()
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:  # e.g. ECONNREFUSED after the peer went away
            _log.debug("receive error ignored: %s", exc)
            return None
        return (bytes(data), None) if data else None

    def write(self, buf: bytes) -> None:
        """Send bytes to the peer (before the peer is known, nothing is sent on udpin)."""
        try:
            self.conn.write(buf)
        except OSError as exc:
            _log.debug("send error ignored: %s", exc)

    def send(self, msg: Any) -> None:
        """Pack and send one message with the plant's ids."""
        self.mav.send(msg)
        self.tx_messages += 1

    def send_packed(self, buf: bytes, count: int) -> None:
        """Send ``count`` messages already packed with this link's ids and sequence numbers."""
        try:  # as write(), inline: every state frame goes this way
            self.conn.write(buf)
        except OSError as exc:
            _log.debug("send error ignored: %s", exc)
        self.mav.seq = (self.mav.seq + count) % 256
        self.tx_messages += count

    def send_to(self, msg: Any, addr: Any) -> None:
        """Pack one message with the plant's ids (signed when the link signs) and send it to
        ``addr`` only (udpin: a ground station beside the companion)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.tx_messages += 1
        try:
            self._sock.sendto(buf, addr)
        except OSError as exc:
            _log.debug("send to %s failed: %s", addr, exc)

    def send_together(self, msgs: Sequence[Any]) -> None:
        """Pack several messages and send them in one write (one datagram on UDP)."""
        mav = self.mav
        buf = bytearray()
        for m in msgs:
            buf += m.pack(mav)
            mav.seq = (mav.seq + 1) % 256
        self.write(bytes(buf))
        self.tx_messages += len(msgs)

    def local_address(self) -> Any:
        """The bound address (useful with port 0)."""
        return (
            self._sock.getsockname()
            if self._sock is not None and hasattr(self._sock, "getsockname")
            else None
        )

    def close(self) -> None:
        self.conn.close()


class PlantServer:
    """Runs one plant over one link until ``stop`` is set or ``duration_s`` is reached.

    ``on_frame(time_usec, y, actuators)``, if given, sees every published state
    frame (paper frames) after it is sent: tests and tools use it to record runs.
    """

    def __init__(
        self,
        plant_config: PlantConfig,
        server_config: ServerConfig,
        stop: threading.Event | None = None,
        on_frame: Callable[[int, Sequence[float], Sequence[float]], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if plant_config.physics_rate_hz % server_config.control_rate_hz:
            raise ValueError(
                f"physics rate {plant_config.physics_rate_hz} Hz must be a multiple of the control rate "
                f"{server_config.control_rate_hz} Hz"
            )
        if 1_000_000 % server_config.control_rate_hz:
            raise ValueError(
                f"control rate {server_config.control_rate_hz} Hz must divide 1 MHz "
                "(integer microsecond periods keep time stamps exact)"
            )
        self.pc, self.sc = plant_config, server_config
        self.plant = Plant(plant_config)
        self.spec = self.plant.spec
        self.dialect = load_dialect()
        self.stop = stop or threading.Event()
        self.on_frame = on_frame
        self.clock = clock
        self.counters = Counters()
        self.substeps = plant_config.physics_rate_hz // server_config.control_rate_hz
        self.period_us = 1_000_000 // server_config.control_rate_hz
        d = server_config.duration_s
        self._end_us = None if d is None else round(d * 1e6)  # plant time of the end (us)
        self.policy = RxPolicy(
            norm_min=self.spec.norm_min,
            norm_max=self.spec.norm_max,
            lockstep=server_config.lockstep,
            companion_system=server_config.companion_system,
            companion_component=server_config.companion_component,
            plant_system=server_config.plant_system,
            ground_stations=server_config.autopilot is not None,
        )
        self.vehicle_enum = (
            self.dialect.FFB_VEHICLE_TRIROTOR
            if self.spec.name == "trirotor"
            else self.dialect.FFB_VEHICLE_QUADROTOR_TRAINER
        )
        self.mav_type = (
            self.dialect.MAV_TYPE_TRICOPTER
            if self.spec.name == "trirotor"
            else self.dialect.MAV_TYPE_QUADROTOR
        )
        # The key is loaded before the socket is bound: a bad key file stops start-up here (ValueError).
        self.signing = (
            SigningPolicy.from_config(server_config.signing) if server_config.signing else None
        )
        self.link = Link(
            server_config.connection, server_config.plant_system, server_config.plant_component
        )
        if self.signing is not None:
            self.signing.attach(self.link.conn)  # signs every frame the link's mav packs
        self.autopilot = (
            make_autopilot(server_config.autopilot, self.dialect, server_config.pilot_arm_s)
            if server_config.autopilot
            else None
        )
        #: ground stations served beside the companion (udpin with an emulated autopilot)
        self.ground_stations = GroundStations(
            server_config.max_ground_stations, server_config.ground_station_timeout_s
        )
        imp = server_config.impairment
        self.impairment = (
            LinkImpairment(imp, self.spec.u_trim, self.substeps)
            if imp is not None and imp.enabled
            else None
        )
        self._frame_lost = False  # the frame just published was lost on the link
        self._last_published = -math.inf  # clock() when a frame was last published (s)
        self._observed_k = -1  # the frame whose state is in _observed (re-sends repeat it)
        self._observed: tuple[list[float], list[float]] = ([], [])
        self._n_actuators = 0  # with the packer: the actuator values in its source
        # one datagram per frame, unsigned, all three messages: packed directly (compiled)
        self._packer = (
            StateFramePacker(
                self.dialect, server_config.plant_system, server_config.plant_component
            )
            if server_config.frame_datagram
            and self.signing is None
            and self.autopilot is None
            and float(self.dialect.WIRE_PROTOCOL_VERSION) == 2.0
            else None
        )
        # lockstep, unsigned, no emulated firmware: the awaited command's short way (compiled)
        self._awaited = (
            AwaitedCommand(self.dialect, self.policy, self.spec.scale, self.plant.command)
            if server_config.lockstep and self.signing is None and self.autopilot is None
            else None
        )
        self._rx_fds = [self.link.fileno()]  # what poll waits on
        self.k = 0  # control step index: plant time t_k = k * period
        self.failsafe = False
        self.saturated = False  # a clamp happened in the last control period
        self._crash_reported = False
        self._last_accepted_us = -1
        self._next_heartbeat = 0.0
        self._next_gcs_heartbeat = 0.0
        self._next_status = 0.0
        self._sent_counters: tuple[int, ...] = ()
        self._report_tokens = server_config.statustext_per_s
        self._report_time = clock()
        self._suppressed = 0

    # ---- small pieces -------------------------------------------------------------

    @property
    def t_us(self) -> int:
        """Plant time of the current frame (us)."""
        return self.k * self.period_us

    def _flags(self) -> int:
        d = self.dialect
        return (
            (d.FFB_PLANT_FLAGS_LOCKSTEP if self.sc.lockstep else 0)
            | (d.FFB_PLANT_FLAGS_ACTUATOR_FAILSAFE if self.failsafe else 0)
            | (d.FFB_PLANT_FLAGS_CRASHED if self.plant.crashed else 0)
            | (d.FFB_PLANT_FLAGS_SATURATED if self.saturated else 0)
        )

    def to_physical(self, controls: Sequence[float]) -> list[float]:
        """Normalised controls to physical setpoints (rad/s, rad or V)."""
        return list(map(operator.mul, controls, self.spec.scale))

    def publish_frame(self) -> None:
        """Send ATTITUDE, LOCAL_POSITION_NED, FFB_ACTUATOR_STATE for the current time.

        A lockstep re-send of frame ``k`` repeats it: the state (and its sensor noise) is
        observed once per frame, so a re-send draws no noise and changes no later frame.
        """
        packer = self._packer
        if self._observed_k != self.k:
            if packer is not None:  # straight into the packer's values (a re-send repeats them)
                self._n_actuators = self.plant.observe_into(packer.y, packer.actuators)
            else:
                self._observed = (self.plant.observe(), self.plant.actuator_values())
            self._observed_k = self.k
        self._frame_lost = self.impairment is not None and self.impairment.state_lost(self.k)
        if self._frame_lost:
            pass  # lost on the link: never sent
        elif packer is not None:  # the same bytes as below, without message objects
            frame = packer.pack_source(
                self.link.mav.seq,
                self.k * self.period_us,  # t_us
                self.vehicle_enum,
                self._n_actuators,
                self._flags(),
            )
            self.link.send_packed(frame, 3)
        else:
            y, act = self._observed
            msgs = state_frame(self.dialect, self.t_us, y, act, self.vehicle_enum, self._flags())
            if self.autopilot is not None:
                # a firmware's streams: what is due, no FFB_ACTUATOR_STATE
                for gcs in self.ground_stations:
                    due = self.autopilot.due_streams(self.t_us, False, gcs)
                    for m in msgs:
                        if m.get_type() in due:
                            self.link.send_to(m, gcs)
                due = self.autopilot.due_streams(self.t_us, self.sc.lockstep)
                msgs = [m for m in msgs if m.get_type() in due]
            if self.sc.frame_datagram and self.autopilot is None:
                self.link.send_together(msgs)
            else:
                for msg in msgs:
                    self.link.send(msg)
        self.counters.frames += 1
        self._last_published = self.clock()
        self.saturated = False  # the flag covers one control period
        if self.plant.crash_reason is not None and not self._crash_reported:  # crashed
            self._crash_reported = True
            self.statustext(
                self.dialect.MAV_SEVERITY_CRITICAL, f"plant crashed: {self.plant.crash_reason}"
            )
        if self.on_frame is not None:
            y, act = self._observed_lists()
            self.on_frame(self.t_us, y, act)

    def _observed_lists(self) -> tuple[list[float], list[float]]:
        """The frame's published state and actuator values as observed (lists)."""
        packer = self._packer
        if packer is None:
            return self._observed
        return packer.y.tolist(), packer.actuators[: self._n_actuators].tolist()

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to the companion (truncated to 50 chars) and a log line (full text)."""
        level = logging.INFO if severity >= self.dialect.MAV_SEVERITY_INFO else logging.WARNING
        _log.log(level, "%s", text)
        msg = self.dialect.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)
        self.link.send(msg)
        for gcs in self.ground_stations:
            self.link.send_to(msg, gcs)

    def report_bad_input(self, text: str) -> None:
        """Rate-limited STATUSTEXT and log line about rejected or malformed input."""
        now = self.clock()
        rate = self.sc.statustext_per_s
        self._report_tokens = min(rate, self._report_tokens + (now - self._report_time) * rate)
        self._report_time = now
        if self._report_tokens < 1.0:
            self._suppressed += 1
            return
        self._report_tokens -= 1.0
        if self._suppressed:
            text = f"{text} (+{self._suppressed} more)"
            self._suppressed = 0
        self.statustext(self.dialect.MAV_SEVERITY_WARNING, text)

    def housekeeping(self, force_status: bool = False) -> None:
        """HEARTBEAT and FFB_PLANT_STATUS at 1 Hz wall time; with ``force_status`` (lockstep,
        after each frame) the status also goes out when a problem counter (rejected,
        clamped, malformed, failsafe entries) changed since the last status."""
        now = self.clock()
        d = self.dialect
        if self.autopilot is not None:
            for text in self.autopilot.tick(now):
                self.statustext(d.MAV_SEVERITY_INFO, text)
            if now >= self._next_heartbeat and self.link.ready:
                self._next_heartbeat = now + 1.0
                self.link.send(self.autopilot.heartbeat(self.mav_type, self.plant.crashed))
            self.serve_ground_stations(now)
            return  # a firmware sends no FFB_PLANT_STATUS
        if now >= self._next_heartbeat and self.link.ready:
            self._next_heartbeat = now + 1.0
            status = (
                d.MAV_STATE_EMERGENCY
                if self.plant.crashed
                else d.MAV_STATE_CRITICAL
                if self.failsafe
                else d.MAV_STATE_ACTIVE
            )
            self.link.send(
                d.MAVLink_heartbeat_message(
                    self.mav_type,
                    d.MAV_AUTOPILOT_GENERIC,
                    d.MAV_MODE_FLAG_HIL_ENABLED,
                    0,
                    status,
                    3,
                )
            )
        if now >= self._next_status or (
            force_status and self.counters.problems() != self._sent_counters
        ):
            self._next_status = now + 1.0
            self._sent_counters = self.counters.problems()
            c = self.counters
            self.link.send(
                d.MAVLink_ffb_plant_status_message(
                    self.t_us,
                    c.accepted,
                    c.rejected,
                    c.clamped,
                    c.malformed,
                    c.failsafe_entries,
                    self._flags(),
                )
            )

    def serve_ground_stations(self, now: float) -> None:
        """HEARTBEAT to each ground station at 1 Hz wall time; forget the quiet ones."""
        assert self.autopilot is not None
        for gone in self.ground_stations.forget_quiet(now):
            self.autopilot.forget(gone)
            _log.info(
                "ground station at %s quiet for %.0f s: forgotten",
                gone,
                self.sc.ground_station_timeout_s,
            )
        if now >= self._next_gcs_heartbeat and len(self.ground_stations):
            self._next_gcs_heartbeat = now + 1.0
            hb = self.autopilot.heartbeat(self.mav_type, self.plant.crashed)
            for gcs in self.ground_stations:
                self.link.send_to(hb, gcs)

    def _from_ground_station(self, msg: Any, addr: Any) -> None:
        """A ground station's message: remember its address, answer it there.

        Without an address (``udpout``: every message comes from the one configured
        destination) the answers go to that destination, and its stream requests set
        the destination's streams."""
        assert self.autopilot is not None
        now = self.clock()
        if addr is None or addr == self.link.peer:
            for reply in self.autopilot.handle(msg, now, COMPANION):
                self.link.send(reply)
            return
        if addr not in self.ground_stations:
            if not self.ground_stations.heard(addr, now):
                self.counters.ignored += 1
                _log.debug(
                    "ground station at %s not served: %d already", addr, len(self.ground_stations)
                )
                return
            _log.info(
                "ground station %d/%d at %s", msg.get_srcSystem(), msg.get_srcComponent(), addr
            )
            self._next_gcs_heartbeat = 0.0  # a new peer hears a HEARTBEAT at once
        else:
            self.ground_stations.heard(addr, now)
        for reply in self.autopilot.handle(msg, now, addr):
            self.link.send_to(reply, addr)

    def poll(self, timeout: float) -> list[Command]:
        """Wait up to ``timeout`` s for input; return the valid commands among it.

        Every datagram goes through :func:`receive`; rejections are counted and
        reported, messages from the companion fix its address.
        """
        try:
            ready, _, _ = select.select(self._rx_fds, [], [], max(0.0, timeout))
        except InterruptedError:  # pragma: no cover - PEP 475 retries select
            return []
        if not ready:
            return []
        return self.receive_waiting()

    def receive_waiting(self) -> list[Command]:
        """Read what is waiting on the link now (at most 64 datagrams); return its valid commands.

        :meth:`poll` without the wait: an in-process host whose link has no
        file descriptor calls it when a datagram has arrived. In lockstep the
        awaited answer (a whole command from the companion's address, for the
        frame just published, nothing to clamp) is taken the short way
        (:func:`~sitl_plant.protocol.awaited_command`): the same command and
        counters as :func:`~sitl_plant.protocol.receive` give it.
        """
        got = self.link.recv()
        if got is None:
            return []
        awaited = self._awaited
        if awaited is not None and (got[1] is None or got[1] == self.link.peer):
            t_us = self.k * self.period_us
            if awaited.take(got[0], t_us):
                self._last_accepted_us = t_us
                self.counters.accepted += 1
                return [Command(t_us, tuple(awaited.controls.tolist()), False, COMMAND_MESSAGES[0])]
        return self._receive_from(got)

    def lockstep_step(self) -> bool:
        """Lockstep: read the datagram waiting on the link and answer the awaited command in
        it (advance one control period, publish the next frame); returns whether it did.

        The awaited command (:class:`~sitl_plant.protocol.AwaitedCommand`, compiled) goes
        straight to the model's command buffer, without a :class:`Command`; anything else
        takes :meth:`receive_waiting`'s general way, and a command found there is
        answered by :meth:`lockstep_answer`. The housekeeping runs between the receive and
        the answer, and no command is applied once the run is :meth:`done`, as in
        :meth:`receive_waiting`, :meth:`housekeeping`, :meth:`lockstep_answer` in turn.
        """
        got = self.link.recv()
        awaited = self._awaited
        if got is not None and awaited is not None and (got[1] is None or got[1] == self.link.peer):
            t_us = self.k * self.period_us
            if awaited.take(got[0], t_us):
                self._last_accepted_us = t_us
                self.counters.accepted += 1
                self.housekeeping()
                if self.done():
                    return False
                if self.impairment is not None:
                    controls = tuple(awaited.controls.tolist())
                    self.lockstep_answer(Command(t_us, controls, False, COMMAND_MESSAGES[0]))
                    return True
                self._advance(self.plant.command)  # the take wrote the physical command there
                self.k += 1
                self.publish_frame()
                self.housekeeping(force_status=True)
                return True
        commands = self._receive_from(got) if got is not None else []
        self.housekeeping()
        if commands and not self.done():
            self.lockstep_answer(commands[-1])
            return True
        return False

    def _receive_from(self, got: tuple[bytes, Any] | None) -> list[Command]:
        """:meth:`receive_waiting`'s general way, from the datagram ``got`` already read."""
        commands: list[Command] = []
        window = self._stamp_window()
        for _ in range(64):  # drain, bounded so a flood cannot starve the loop
            if got is None:
                break
            data, addr = got
            if window.last_accepted != self._last_accepted_us:  # a command was applied
                window = self._stamp_window()
            for event in receive(data, self.policy, window, self.dialect, self.signing):
                if isinstance(event, Rejected):
                    self._count_rejection(event)
                    continue
                if isinstance(event, PeerMessage) and not event.companion:
                    self._from_ground_station(event.msg, addr)
                    continue
                if addr is not None and self.link.peer != addr:
                    if self.link.second_peer():
                        self._refuse_second_companion(addr)
                        continue
                    _log.info("companion at %s", addr)
                    self.link.peer = addr
                if isinstance(event, PeerMessage) and self.autopilot is not None:
                    for reply in self.autopilot.handle(event.msg, self.clock()):
                        self.link.send(reply)
                if isinstance(event, Command):
                    if self.autopilot is not None and not self.autopilot.note_command(
                        event.source, self.clock()
                    ):
                        continue  # this firmware does not apply that route (or is disarmed)
                    commands.append(event)
                    self._last_accepted_us = event.time_usec
                    self.counters.accepted += 1
                    if event.clamped:
                        self.counters.clamped += 1
                        self.saturated = True
                        self.report_bad_input(f"command clamped at {event.time_usec} us")
            if commands and self.sc.lockstep:
                break  # the awaited answer has arrived; later datagrams wait for the next poll
            got = self.link.recv()
        return commands

    def _refuse_second_companion(self, addr: Any) -> None:
        """A message with the companion's ids from ``addr`` while the companion's own address
        was heard within :data:`~mavlink_defs.peers.HANDOVER_S`: a second companion on the
        port, refused (counted as rejected; said once per address, up to
        :data:`SECOND_COMPANIONS_SAID` addresses). After that silence the new address is
        followed instead (a restarted companion on a new port)."""
        self.counters.rejected += 1
        if not self.link.say_second_peer(SECOND_COMPANIONS_SAID):
            return
        _log.warning(
            "second companion at %s refused: the companion at %s is active", addr, self.link.peer
        )
        self.report_bad_input(f"second companion at {addr[0]}:{addr[1]} refused")

    def _stamp_window(self) -> StampWindow:
        """The stamps a command may carry now (lockstep: the frame just published)."""
        t = self.t_us
        return StampWindow(t if self.sc.lockstep else None, t, self._last_accepted_us)

    def _count_rejection(self, event: Rejected) -> None:
        if event.counter == MALFORMED:
            self.counters.malformed += 1
        elif event.counter == REJECTED:
            self.counters.rejected += 1
            if event.reason.startswith(REJECT_PREFIX):
                self.counters.rejected_signing += 1
        else:
            assert event.counter == IGNORED
            self.counters.ignored += 1
            _log.debug("ignored: %s", event.reason)
            return
        self.report_bad_input(event.reason)

    def done(self) -> bool:
        """Whether the run is over: stopped, or the plant time reached ``duration_s``."""
        end = self._end_us
        return self.stop.is_set() or (end is not None and self.k * self.period_us >= end)

    def wait_for_companion(self) -> bool:
        """Block until the companion's first packet arrives; False if stopped first."""
        _log.info(
            "plant %s waiting for the companion (%d/%d) on %s",
            self.spec.name,
            self.sc.companion_system,
            self.sc.companion_component,
            self.sc.connection,
        )
        while not self.stop.is_set():
            if self.link.ready:
                return True
            self.poll(0.1)
            if self.autopilot is not None:  # ground stations already hear the autopilot
                self.serve_ground_stations(self.clock())
        return False

    # ---- the two loops ------------------------------------------------------------

    def run(self) -> int:
        """Serve until stopped or the duration is reached. Returns 0."""
        cpu0 = time.process_time()
        try:
            if not self.wait_for_companion():
                return 0
            cpu0 = time.process_time()
            if self.sc.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.finish(time.process_time() - cpu0)
        return 0

    def finish(self, cpu_s: float) -> None:
        """Log the run's counters (``cpu_s``: the loop's CPU time, s), close the link and signing."""
        c = self.counters
        _log.info(
            "plant stopped at t=%.3f s: %d frames, %d accepted, %d rejected (%d signing), %d clamped, "
            "%d malformed, %d ignored, %d failsafe entries, %d deadline misses; %.0f us CPU per frame",
            self.t_us / 1e6,
            c.frames,
            c.accepted,
            c.rejected,
            c.rejected_signing,
            c.clamped,
            c.malformed,
            c.ignored,
            c.failsafe_entries,
            c.deadline_misses,
            cpu_s / max(c.frames, 1) * 1e6,
        )
        if self.impairment is not None:
            _log.info(
                "link impairment: %d state frames and %d commands lost",
                self.impairment.states_lost,
                self.impairment.commands_lost,
            )
        self.link.close()
        if self.signing is not None:
            self.signing.close()  # after the last send: persists the own timestamp

    def _advance(self, u_phys: Sequence[float] | np.ndarray) -> None:
        """One control period holding ``u_phys`` for every physics step (one plant call)."""
        sat = self.plant.advance(u_phys, self.substeps)
        self.saturated = self.saturated or sat

    def _advance_each(self, inputs: Sequence[Sequence[float]]) -> None:
        """One control period with one setpoint per physics step (``substeps`` of them)."""
        plant = self.plant
        sat = False
        for u in inputs:
            plant.step(u)
            sat = sat or plant.saturated
        self.saturated = self.saturated or sat

    def _run_lockstep(self) -> None:
        self.lockstep_begin()
        while not self.done():
            wait = self._last_published + self.sc.resend_s - self.clock()
            try:
                ready, _, _ = select.select(self._rx_fds, [], [], min(0.1, max(0.0, wait)))
            except InterruptedError:  # pragma: no cover - PEP 475 retries select
                ready = []
            if ready:
                if self.lockstep_step():
                    continue
            else:
                self.housekeeping()
            self.lockstep_resend_if_due()

    def lockstep_resend_if_due(self) -> None:
        """Lockstep: publish the unanswered frame again once ``resend_s`` (wall s) has passed
        since it was last sent (a re-send repeats its frame)."""
        if self.clock() >= self._last_published + self.sc.resend_s:
            self.publish_frame()

    def lockstep_begin(self) -> None:
        """Lockstep: publish the first state frame (and any the link loses after it)."""
        self.publish_frame()
        self.housekeeping(force_status=True)
        self._hold_lost_frames()

    def lockstep_answer(self, command: Command) -> None:
        """Lockstep: advance one control period on ``command``, publish the next frame."""
        imp = self.impairment
        u = self.to_physical(command.controls)
        if imp is None:
            self._advance(u)
        else:
            self._advance_each(imp.period_inputs(None if imp.command_lost(self.k) else u))
        self.k += 1
        self.publish_frame()
        self.housekeeping(force_status=True)
        if self._frame_lost:
            self._hold_lost_frames()

    def _hold_lost_frames(self) -> None:
        """While the published frame was lost (link_impairment) no answer can come: hold the
        last command for that period and publish the next."""
        while self._frame_lost and not self.done():
            assert self.impairment is not None
            self._advance_each(self.impairment.period_inputs(None))
            self.k += 1
            self.publish_frame()
            self.housekeeping(force_status=True)

    def _run_realtime(self) -> None:
        period = self.period_us / 1e6
        dt = self.plant.dt
        n = self.substeps
        timeout_steps = self.sc.command_timeout_s / dt
        u_hold: list[float] = list(self.spec.u_trim)  # before the first command: trim (0 V trainer)
        last_cmd_step = 0  # physics step of the newest valid command (timeout reference)
        failsafe_since = 0
        arrivals: deque[tuple[int, list[float]]] = deque()  # (physics step of arrival, setpoints)
        imp = self.impairment
        delay = imp.spec.delay_steps if imp is not None else 0
        t0 = self.clock()
        self.publish_frame()
        self.housekeeping()
        while not self.done():
            deadline = t0 + (self.k + 1) * period
            while True:
                now = self.clock()
                if now >= deadline or self.stop.is_set():
                    break
                for cmd in self.poll(deadline - now):
                    if imp is not None and imp.command_lost(cmd.time_usec // self.period_us):
                        continue
                    step = int((self.clock() - t0) / dt)
                    arrivals.append((max(step, self.k * n) + delay, self.to_physical(cmd.controls)))
                self.housekeeping()
            for j in range(self.k * n, (self.k + 1) * n):
                while arrivals and arrivals[0][0] <= j:  # newest command that had arrived by step j
                    _, u_hold = arrivals.popleft()
                    last_cmd_step = j
                    if self.failsafe:
                        self.failsafe = False
                        self.statustext(self.dialect.MAV_SEVERITY_INFO, "actuator failsafe cleared")
                if j - last_cmd_step > timeout_steps:
                    if not self.failsafe:
                        self.failsafe = True
                        failsafe_since = j
                        self.counters.failsafe_entries += 1
                        self.statustext(
                            self.dialect.MAV_SEVERITY_WARNING,
                            f"no command for {self.sc.command_timeout_s * 1e3:.0f} ms: actuator failsafe",
                        )
                    u = failsafe_setpoints(
                        self.spec, (j - failsafe_since) * dt, self.pc.failsafe_hold_s
                    )
                else:
                    u = u_hold
                self.plant.step(u)
                self.saturated = self.saturated or self.plant.saturated
            self.k += 1
            lag = self.clock() - deadline
            if lag > period:
                self.counters.deadline_misses += 1
            if lag > self.sc.max_lag_s:
                _log.warning(
                    "real-time loop %.0f ms behind the clock: re-anchoring the schedule", lag * 1e3
                )
                t0 = self.clock() - self.k * period
            self.publish_frame()
            self.housekeeping()


def run_server(
    plant_config: PlantConfig,
    server_config: ServerConfig,
    stop: threading.Event | None = None,
    on_frame: Callable[[int, Sequence[float], Sequence[float]], None] | None = None,
) -> int:
    """Build a :class:`PlantServer` and run it; returns the exit code (0)."""
    return PlantServer(plant_config, server_config, stop=stop, on_frame=on_frame).run()


__all__ = ["Counters", "Link", "PlantServer", "ServerConfig", "run_server"]
