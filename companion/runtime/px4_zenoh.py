"""The PX4 Zenoh route: the companion drives PX4's actuators over its Zenoh bridge.

PX4 (from v1.17, ``px4_sitl_zenoh`` and boards with ``CONFIG_MODULES_ZENOH``) runs a
zenoh-pico *client* of a router at ``tcp/127.0.0.1:7447``. The companion serves as
that router (a router-mode session listening on :attr:`Px4ZenohOptions.router`,
loopback by default) or connects to an existing one (:attr:`Px4ZenohOptions.connect`).

:class:`Px4ZenohLink` gives the loop the same small interface as
:class:`~companion.runtime.link.MavlinkLink` (open, poll for state frames, send the
actuator setpoints, hand over on stop, close):

* **Keys** come from PX4's liveliness tokens (:class:`~companion.runtime.px4_zenoh_session.Px4ZenohSession`);
  a topic PX4 does not declare, or declares with another type hash, stops the run
  with an error naming it (:class:`~companion.runtime.link.LinkError`).
* **State** (:mod:`companion.runtime.px4_zenoh_state`): VehicleAttitude and
  VehicleLocalPosition (NED/FRD) to frames in the paper's NWU/FLU, or (state source
  ``mavlink``) ATTITUDE and LOCAL_POSITION_NED through a
  :class:`~companion.runtime.link.MavlinkLink` that never sends a setpoint;
  VehicleStatus for arming and ``nav_state`` and VehicleCommandAck for every
  VehicleCommand over Zenoh either way.
* **Commands** (CDR, :mod:`px4_msgs.cdr`): while armed (or ``bench``) OffboardControlMode
  with ``direct_actuator`` at the loop rate (every :meth:`send_actuators`): PX4 enters
  OFFBOARD only while this stream arrives. ActuatorMotors and ActuatorServos follow
  only while OFFBOARD is active (or ``bench``): outside it PX4's own allocator
  publishes those topics, and two writers would fight. The vehicle file's output map
  (:attr:`vehicle_defs.VehicleFile.outputs`: ``px4_group``, ``px4_index``) places each
  normalised setpoint; unused entries are NaN (stopped); a vehicle without servos
  publishes no ActuatorServos.
* **Stop** (:meth:`release_outputs`): no last "safe" actuator sample (for the trainer
  that is 0 V, motors stopped in the air). The route asks PX4 to leave OFFBOARD for
  Hold (VehicleCommand DO_SET_MODE, AUTO/LOITER) and stops streaming, so PX4's own
  controllers take over at once; if that command is lost PX4 leaves OFFBOARD by
  itself after ``COM_OF_LOSS_T`` (``docs/autopilot.md``, "PX4 in the loop").
"""

from __future__ import annotations

import collections
import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from companion.runtime.config import LinkConfig
from companion.runtime.link import LinkCounters, LinkError, MavlinkLink, StateFrame
from companion.runtime.px4_zenoh_session import COMMAND_TOPICS, STATE_TOPICS, Px4ZenohSession
from companion.runtime.px4_zenoh_state import Px4StateSource
from px4_msgs.cdr import CdrError, codec
from px4_msgs.keys import LIVELINESS_PREFIX
from vehicle_defs.outputs import PX4_GROUP_SIZE, Output

_log = logging.getLogger(__name__)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
#: VehicleCommand ids (MAVLink MAV_CMD) the route uses.
VEHICLE_CMD_DO_SET_MODE = 176
#: DO_SET_MODE to PX4's Hold: param1 1 (custom mode), param2 4 (AUTO), param3 3 (LOITER).
HOLD_MODE_PARAMS = (1.0, 4.0, 3.0)
#: On stop: how long (s) the route waits for PX4 to leave OFFBOARD after asking.
HAND_OVER_WAIT_S = 0.5
#: Samples queued between two polls before the oldest are dropped (counted in bad_data).
RX_QUEUE = 4096
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
#: Where the route's state frames come from.
STATE_SOURCES = ("zenoh", "mavlink")


@dataclass(frozen=True)
class Px4ZenohOptions:
    """How the route reaches PX4.

    Attributes:
        router: the Zenoh locator the companion's router listens on (or, with
            ``connect``, the existing router's), ``tcp/127.0.0.1:7447`` by default
            (PX4's fixed client endpoint).
        connect: connect to an existing router at ``router`` instead of serving as one.
        config_file: a Zenoh JSON5 configuration used as is for the route's session
            (TLS listeners, access control: ``docs/autopilot.md``); ``router`` and
            ``connect`` are then ignored.
        accept_hash_mismatch: use PX4's keys where its type hash differs from the
            bundled definition's (a warning instead of an error).
        outputs: the vehicle file's output map, in wire order.
        state_source: ``zenoh`` (VehicleAttitude + VehicleLocalPosition) or ``mavlink``
            (ATTITUDE + LOCAL_POSITION_NED requested at the loop rate on ``mavlink``;
            arming, mode and acks still come over Zenoh).
        mavlink: the pymavlink connection of the ``mavlink`` state source.
    """

    router: str = DEFAULT_ROUTER
    connect: bool = False
    config_file: str | None = None
    accept_hash_mismatch: bool = False
    outputs: tuple[Output, ...] = field(default_factory=tuple)
    state_source: str = "zenoh"
    mavlink: str | None = None

    def __post_init__(self) -> None:
        if self.state_source not in STATE_SOURCES:
            raise ValueError(f"state source must be one of {', '.join(STATE_SOURCES)}")
        if self.state_source == "mavlink" and not self.mavlink:
            raise ValueError("the mavlink state source needs --mavlink CONNECTION")


def zenoh_config(options: Px4ZenohOptions) -> zenoh.Config:
    """The route session's configuration: multicast scouting off, explicit endpoints.

    Raises:
        LinkError: a configuration file that cannot be read, or one that leaves
            multicast scouting on.
    """
    if options.config_file:
        try:
            cfg = zenoh.Config.from_file(options.config_file)
        except Exception as exc:
            raise LinkError(f"Zenoh config {options.config_file}: {exc}") from None
        try:
            multicast = json.loads(cfg.get_json("scouting/multicast/enabled"))
        except Exception:
            multicast = None
        if multicast is not False:
            raise LinkError(
                f"Zenoh config {options.config_file} must set scouting/multicast/enabled to false"
            )
        return cfg
    ep = options.router
    if not ep.startswith(("tcp/", "tls/", "quic/", "udp/", "unixsock-stream/")):
        raise LinkError(
            f"--zenoh-router must be a Zenoh locator like tcp/127.0.0.1:7447, got {ep!r}"
        )
    scouting = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    if options.connect:
        d: dict[str, Any] = {"mode": "client", "connect": {"endpoints": [ep]}, "scouting": scouting}
    else:
        d = {
            "mode": "router",
            "listen": {"endpoints": [ep]},
            "connect": {"endpoints": []},
            "scouting": scouting,
        }
    return zenoh.Config.from_json5(json.dumps(d))


def is_loopback(locator: str) -> bool:
    """``locator`` names a loopback address (``tcp/127.0.0.1:7447``)."""
    rest = locator.split("/", 1)[-1]
    host = rest.rsplit(":", 1)[0]
    return host in _LOOPBACK_HOSTS


def px4_controls(
    outputs: tuple[Output, ...], normalised: np.ndarray
) -> tuple[list[float], list[float], int]:
    """ActuatorMotors.control[12], ActuatorServos.control[8] and ActuatorMotors.reversible_flags
    of normalised setpoints (wire order) through the output map; unused entries NaN.

    The normalised setpoint passes as it is (PX4's motor controls are [0, 1], [-1, 1]
    for a reversible motor, which a normalised range starting at -1 marks; servo
    controls [-1, 1]), clamped to the actuator's normalised range.
    """
    if len(normalised) != len(outputs):
        raise ValueError(
            f"{len(normalised)} setpoints for an output map of {len(outputs)} actuators"
        )
    motors = [math.nan] * PX4_GROUP_SIZE["motor"]
    servos = [math.nan] * PX4_GROUP_SIZE["servo"]
    reversible = 0
    for out, u in zip(outputs, np.asarray(normalised, dtype=float).tolist(), strict=True):
        v = min(max(u, out.norm_min), out.norm_max) if math.isfinite(u) else math.nan
        if out.px4_group == "motor":
            motors[out.px4_index - 1] = v
            if out.norm_min < 0.0:
                reversible |= 1 << (out.px4_index - 1)
        else:
            servos[out.px4_index - 1] = v
    return motors, servos, reversible


class Px4ZenohLink:
    """The PX4 Zenoh route with the link interface the loop uses; see the module docstring.

    Args:
        cfg: the link configuration (``profile`` autopilot, ``output`` px4_zenoh;
            ``target_system``/``target_component`` address the VehicleCommands;
            ``bench``; ``require_position``).
        options: the route's own options (router, output map, hashes).
        session: an open Zenoh session to use instead of opening one (not closed here).
    """

    #: On a stop the loop sends no last safe output on this route (see :meth:`release_outputs`).
    safe_output_on_stop = False

    def __init__(
        self, cfg: LinkConfig, options: Px4ZenohOptions, session: zenoh.Session | None = None
    ) -> None:
        if not options.outputs:
            raise ValueError("the PX4 Zenoh route needs the vehicle file's output map")
        self.cfg = cfg
        self.options = options
        self.counters = LinkCounters()
        self.signing = None
        self.session = Px4ZenohSession(
            self._publish_command,
            bench=cfg.bench,
            accept_hash_mismatch=options.accept_hash_mismatch,
        )
        self.state = Px4StateSource(cfg.require_position, cfg.position_max_age_s)
        #: the MAVLink state source (ATTITUDE, LOCAL_POSITION_NED), if chosen
        self.mavlink: MavlinkLink | None = None
        if options.state_source == "mavlink":
            assert options.mavlink is not None
            self.mavlink = MavlinkLink(
                LinkConfig(
                    connection=options.mavlink,
                    target_system=cfg.target_system,
                    target_component=cfg.target_component,
                    profile="autopilot",
                    output="set_actuator_control_target",  # never sent: state only
                    require_position=cfg.require_position,
                    stream_rate_hz=cfg.stream_rate_hz,
                )
            )
        self._zsession: zenoh.Session | None = session
        self._own_session = session is None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._rx: collections.deque[tuple[str, bytes, float]] = collections.deque()
        self._tokens: collections.deque[tuple[str, bool, float]] = collections.deque()
        self._token_sub: Any = None
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._keyexprs: list[Any] = []
        self._keys: dict[str, str] | None = None
        self._ocm = codec("OffboardControlMode")
        self._motors = codec("ActuatorMotors")
        self._servos = codec("ActuatorServos")
        self._command = codec("VehicleCommand")
        self._decoders = {name: codec(need.message) for name, need in STATE_TOPICS.items()}
        self._has_servos = any(o.px4_group == "servo" for o in options.outputs)
        self._handed_over = False
        self._vehicle_heard = False
        self.actuator_samples = 0  # ActuatorMotors published
        self.ocm_samples = 0  # OffboardControlMode published

    # -- connection -------------------------------------------------------------------------
    def open(self) -> None:
        """Open (or take) the Zenoh session and start listening for PX4's tokens.

        Raises ``LinkError`` for an endpoint that cannot be listened on (taken) or a
        configuration that cannot be used.
        """
        if self._zsession is None:
            self._zsession = open_route_session(self.options)
        if self.mavlink is not None:
            try:
                self.mavlink.open()
            except LinkError:
                self.close()
                raise
        self._token_sub = self._zsession.liveliness().declare_subscriber(
            f"{LIVELINESS_PREFIX}/**", self._on_token, history=True
        )

    def close(self) -> None:
        """Undeclare everything and close the session if it is ours. Idempotent."""
        if self.mavlink is not None:
            self.mavlink.close()
        self._undeclare()
        if self._token_sub is not None:
            try:
                self._token_sub.undeclare()
            except Exception:  # pragma: no cover - session already closed
                pass
            self._token_sub = None
        if self._zsession is not None and self._own_session:
            try:
                self._zsession.close()
            except Exception:  # pragma: no cover
                pass
        self._zsession = None

    def _undeclare(self) -> None:
        for ent in [*self._subs, *self._pubs.values()]:
            try:
                ent.undeclare()
            except Exception:  # pragma: no cover
                pass
        for ke in self._keyexprs:
            try:
                assert self._zsession is not None
                self._zsession.undeclare(ke)
            except Exception:  # pragma: no cover
                pass
        self._subs, self._pubs, self._keys, self._keyexprs = [], {}, None, []

    # -- zenoh callbacks (Zenoh's threads: queue only) --------------------------------------
    def _on_token(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._tokens.append((str(sample.key_expr), alive, time.monotonic()))
        self._wake.set()

    def _subscriber(self, name: str):
        def on_sample(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            with self._lock:
                if len(self._rx) >= RX_QUEUE:
                    self._rx.popleft()
                    self.counters.bad_data += 1
                self._rx.append((name, data, time.monotonic()))
            self._wake.set()

        return on_sample

    # -- keys -------------------------------------------------------------------------------
    def _declare(self) -> None:
        """Subscribers and publishers on the keys the session resolved."""
        s = self.session
        assert self._zsession is not None and s.resolved is not None
        self._undeclare()
        keys = {name: s.key(name) for name in (*COMMAND_TOPICS, *STATE_TOPICS)}
        for name in STATE_TOPICS:
            self._subs.append(self._zsession.declare_subscriber(keys[name], self._subscriber(name)))
        # Measured with PX4 main after v1.17.0 (SIH, a loaded 2-core machine): with its
        # full rmw key in every sample PX4's zenoh-pico bridge stops taking samples at all
        # after a few seconds of OffboardControlMode + ActuatorMotors + ActuatorServos at
        # 250 Hz; with the keys declared (a numeric id on the wire) it takes all of them.
        # Never express: PX4's bridge drops express samples, and every later one of that
        # session.
        z = self._zsession
        declared = {name: z.declare_keyexpr(keys[name]) for name in COMMAND_TOPICS}
        self._keyexprs = list(declared.values())
        for name in ("offboard_control_mode", "actuator_motors", "actuator_servos"):
            self._pubs[name] = z.declare_publisher(
                declared[name],
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
            )
        self._pubs["vehicle_command"] = z.declare_publisher(
            declared["vehicle_command"],
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._keys = keys
        _log.info("PX4 route keys: %s", ", ".join(keys.values()))

    @property
    def keys(self) -> dict[str, str] | None:
        """``{topic name: data key}`` once resolved."""
        return self._keys

    # -- the loop's interface ---------------------------------------------------------------
    @property
    def vehicle_heard(self) -> bool:
        return self._vehicle_heard

    @property
    def may_send_actuators(self) -> bool:
        return self.session.may_send_actuators

    @property
    def engaged(self) -> bool:
        return self.session.engaged

    def route_refusal(self) -> str | None:
        """Never a refusal: an unusable route raises :class:`LinkError` from :meth:`poll`."""
        return None

    def waiting_for(self) -> str:
        return self.session.waiting_for()

    def take_link_events(self):
        events = self.session.take_events()
        return events + self.mavlink.take_link_events() if self.mavlink is not None else events

    def take_vehicle_reports(self) -> tuple[None, list[tuple[int, str]]]:
        """Nothing: PX4 sends no STATUSTEXT over this route."""
        return None, []

    def rejection_events(self, now: float, min_interval_s: float = 1.0) -> list[tuple[str, int]]:
        """Nothing is rejected by sender on this route (bad samples count in ``bad_data``)."""
        return []

    def statustext(self, text: str, severity: int = 4) -> None:
        """No STATUSTEXT on this route: logged instead."""
        _log.log(logging.WARNING if severity <= 4 else logging.INFO, "%s", text)

    def request_streams(self, rate_hz: float) -> None:
        """Zenoh: nothing to ask (PX4 publishes at its own rates); the MAVLink state source
        asks for ATTITUDE and LOCAL_POSITION_NED at ``rate_hz``."""
        if self.mavlink is not None:
            self.mavlink.request_streams(rate_hz)

    def heartbeat_if_due(self, now: float) -> None:
        """Service the session (key resolution, command resends) on the loop's clock."""
        self._service(now)
        if self.mavlink is not None:
            self.mavlink.heartbeat_if_due(now)

    # -- receive ----------------------------------------------------------------------------
    def _service(self, now: float) -> None:
        with self._lock:
            tokens = list(self._tokens)
            self._tokens.clear()
        for token, alive, _t in tokens:
            self.session.on_token(token, alive, now)
        if self._keys is not None and not self.session.identified:
            self._undeclare()  # PX4 left: its keys may change when it comes back
            self.state.reset()
            self._handed_over = False
        self.session.tick(now)
        if self.session.error is not None:
            raise LinkError(self.session.error)
        if self._keys is None and self.session.identified:
            self._declare()

    def poll(self, timeout: float, clock=time.monotonic) -> list[StateFrame]:
        """Wait up to ``timeout`` s for PX4's samples; return the frames completed meanwhile.

        Raises:
            LinkError: the link is not open, or PX4 declares no usable key for a route topic.
        """
        if self._zsession is None:
            raise LinkError("link is not open")
        deadline = clock() + max(0.0, timeout)
        frames: list[StateFrame] = []
        while True:
            self._service(clock())
            with self._lock:
                batch = list(self._rx)
                self._rx.clear()
                self._wake.clear()
            for name, data, rx_time in batch:
                frame = self._handle(name, data, rx_time, clock)
                if frame is not None:
                    frames.append(frame)
            if self.mavlink is not None:
                frames += self.mavlink.poll(min(max(0.0, deadline - clock()), 0.002), clock)
            if frames:
                return frames
            remaining = deadline - clock()
            if remaining <= 0:
                return frames
            if self.mavlink is None:
                self._wake.wait(remaining)

    def _handle(self, name: str, data: bytes, rx_time: float, clock) -> StateFrame | None:
        c = self.counters
        try:
            values = self._decoders[name].decode(data)
        except CdrError as exc:
            c.bad_data += 1
            _log.debug("bad %s sample: %s", name, exc)
            return None
        c.rx_messages += 1
        self._vehicle_heard = True
        now = clock()
        s = self.session
        if name == "vehicle_status":
            s.on_status(values, now)
            return None
        if name == "vehicle_command_ack":
            s.on_ack(values, now)
            return None
        s.arrived(name, now)
        if self.mavlink is not None:
            return None  # the state comes over MAVLink
        if name == "vehicle_local_position":
            self.state.on_local_position(values)
            return None
        frame = self.state.on_attitude(values, rx_time)
        if frame is not None:
            c.frames += 1
        return frame

    # -- send -------------------------------------------------------------------------------
    def _put(self, name: str, payload: bytes) -> None:
        pub = self._pubs.get(name)
        if pub is None:
            return
        try:
            pub.put(payload)
            self.counters.tx_messages += 1
        except zenoh.ZError as exc:  # a closing session must not stop the loop
            _log.debug("publish %s failed: %s", name, exc)

    def _publish_command(self, command: int, params: tuple[float, ...], confirmation: int) -> None:
        p = tuple(params) + (0.0,) * (7 - len(params))
        self._put(
            "vehicle_command",
            self._command.encode(
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                param5=p[4],
                param6=p[5],
                param7=p[6],
                command=command,
                target_system=self.cfg.target_system,
                target_component=self.cfg.target_component or 1,
                source_system=self.cfg.target_system,
                source_component=self.cfg.source_component,
                confirmation=min(int(confirmation), 255),
                from_external=True,
            ),
        )

    def send_actuators(self, normalised: np.ndarray, time_usec: int) -> None:
        """One loop step's output: OffboardControlMode (direct_actuator), then, while PX4 is
        in OFFBOARD (or ``bench``), ActuatorMotors and ActuatorServos; nothing while
        disarmed (counted in ``tx_gated``) or after the hand-over."""
        if not self.may_send_actuators or self._handed_over:
            self.counters.tx_gated += 1
            return
        self._put("offboard_control_mode", self._ocm.encode(direct_actuator=True))
        self.ocm_samples += 1
        if not self.session.actuators_honoured:
            return
        motors, servos, reversible = px4_controls(self.options.outputs, normalised)
        self._put(
            "actuator_motors", self._motors.encode(control=motors, reversible_flags=reversible)
        )
        if self._has_servos:  # a vehicle without servos leaves PX4's servos to PX4
            self._put("actuator_servos", self._servos.encode(control=servos))
        self.actuator_samples += 1

    def release_outputs(self, time_usec: int) -> None:
        """The stop: stop streaming and, if PX4 is armed in OFFBOARD, ask it for Hold
        (DO_SET_MODE AUTO/LOITER) and wait up to :data:`HAND_OVER_WAIT_S` for it to leave
        OFFBOARD. Motors are never commanded to stop here."""
        if self._zsession is None or self._keys is None:
            return
        s = self.session
        self._handed_over = True
        if not (s.armed and s.mode_active):
            return
        now = time.monotonic()
        s.tracker.submit(VEHICLE_CMD_DO_SET_MODE, HOLD_MODE_PARAMS, "DO_SET_MODE Hold", now)
        deadline = now + HAND_OVER_WAIT_S
        while time.monotonic() < deadline and s.mode_active:
            self.poll(0.02)
        if s.mode_active:
            _log.warning(
                "stop: PX4 still in OFFBOARD %.1f s after asking for Hold; it leaves OFFBOARD by "
                "itself after COM_OF_LOSS_T without the stream",
                HAND_OVER_WAIT_S,
            )
        else:
            _log.info(
                "stop: PX4 handed over to %s %.3f s after the request",
                s.mode_name,
                time.monotonic() - now,
            )


def open_route_session(options: Px4ZenohOptions) -> zenoh.Session:
    """Open the route's Zenoh session (router, client or the configuration file's).

    Raises:
        LinkError: naming the locator that cannot be listened on or connected to.
    """
    if not options.config_file and not is_loopback(options.router):
        _log.warning(
            "the PX4 route's router is reachable beyond loopback (%s): whoever can publish on "
            "fmu/in/* drives the motors; use TLS and access control (docs/autopilot.md)",
            options.router,
        )
    try:
        return zenoh.open(zenoh_config(options))
    except zenoh.ZError as exc:
        what = "connect to" if options.connect else "listen on"
        raise LinkError(f"cannot {what} the Zenoh router {options.router}: {exc}") from None


def close_route_session(session: zenoh.Session | None) -> None:
    """Close a session :func:`open_route_session` opened (``None``: nothing)."""
    if session is not None:
        try:
            session.close()
        except Exception:  # pragma: no cover - already closed
            pass


def shared_telemetry_session(
    args: Any, route: Px4ZenohOptions | None, session: zenoh.Session | None
) -> zenoh.Session | None:
    """The route's session when telemetry would use the same locator (the default: both
    ``tcp/127.0.0.1:7447``), so telemetry goes through the route's router; else ``None``
    (telemetry opens its own)."""
    if route is None or session is None or getattr(args, "zenoh_config", None):
        return None
    return session if getattr(args, "zenoh_endpoint", None) == route.router else None
