"""The companion's side of the PX4 Zenoh conversation (pure state machine, caller's clock).

:class:`Px4ZenohSession` is fed PX4's liveliness tokens (:meth:`~Px4ZenohSession.on_token`),
its decoded VehicleStatus and VehicleCommandAck samples and the clock
(:meth:`~Px4ZenohSession.tick`). Like :class:`~companion.runtime.autopilot_session.AutopilotSession`
on MAVLink it

* waits for PX4 (its node's tokens), then resolves the route's keys from them
  (:func:`px4_msgs.keys.resolve`) once every needed topic is declared or
  :data:`DISCOVERY_GRACE_S` after PX4 was first seen: a topic PX4 does not declare,
  or declares with another type hash, is an error naming it (:attr:`error`);
* identifies PX4 (its node, the message definitions its hashes match, the vehicle
  type from VehicleStatus);
* follows arming (``VehicleStatus.arming_state``) and mode (``nav_state``; the
  trajectory may run in OFFBOARD, 14);
* checks every VehicleCommand against its VehicleCommandAck through
  :class:`~companion.runtime.commands_ack.CommandTracker`;
* notices PX4 leaving (its tokens withdrawn) and coming back (keys resolved again);
* never takes over a vehicle in a failsafe: while PX4 reports one
  (``VehicleStatus.failsafe``, and the operator did not take over), nothing is streamed
  (:attr:`~Px4ZenohSession.may_send_actuators` is false). PX4 returns to OFFBOARD by
  itself as soon as the offboard signal comes back after its offboard-loss failsafe
  (measured: Return, then OFFBOARD again); a companion restarted beside a vehicle in
  Return would so grab it. The operator clears the failsafe by choosing a mode (Hold,
  Position) and then switches to OFFBOARD as usual.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

from companion.runtime.autopilot_session import StreamMonitor
from companion.runtime.commands_ack import CommandTracker, EventQueue, LinkEvent
from px4_msgs.definitions import DEFINITIONS_FROM, definition
from px4_msgs.keys import (
    PUBLISHER,
    SUBSCRIBER,
    DiscoveryError,
    Endpoint,
    Need,
    Resolved,
    parse_token,
    resolve,
)

_log = logging.getLogger(__name__)

#: After PX4's first token, how long (s) the route waits for all its topics before it
#: reports the missing one.
DISCOVERY_GRACE_S = 2.0

_STATUS = definition("VehicleStatus")
ARMING_STATE_ARMED = int(_STATUS.constant("ARMING_STATE_ARMED"))
NAV_STATE_OFFBOARD = int(_STATUS.constant("NAVIGATION_STATE_OFFBOARD"))
#: ``VehicleStatus.nav_state`` names, from the definition's ``NAVIGATION_STATE_*`` constants.
NAV_STATES = {
    int(c.value): c.name.removeprefix("NAVIGATION_STATE_")
    for c in _STATUS.constants
    if c.name.startswith("NAVIGATION_STATE_") and c.name != "NAVIGATION_STATE_MAX"
}

#: The route's topics: into PX4 (PX4 subscribes) and out of PX4 (PX4 publishes).
COMMAND_TOPICS = {
    "offboard_control_mode": Need(
        "fmu/in/offboard_control_mode", "OffboardControlMode", SUBSCRIBER
    ),
    "actuator_motors": Need("fmu/in/actuator_motors", "ActuatorMotors", SUBSCRIBER),
    "actuator_servos": Need("fmu/in/actuator_servos", "ActuatorServos", SUBSCRIBER),
    "vehicle_command": Need("fmu/in/vehicle_command", "VehicleCommand", SUBSCRIBER),
}
STATE_TOPICS = {
    "vehicle_attitude": Need("fmu/out/vehicle_attitude", "VehicleAttitude", PUBLISHER),
    "vehicle_local_position": Need(
        "fmu/out/vehicle_local_position", "VehicleLocalPosition", PUBLISHER
    ),
    "vehicle_status": Need("fmu/out/vehicle_status", "VehicleStatus", PUBLISHER),
    "vehicle_command_ack": Need("fmu/out/vehicle_command_ack", "VehicleCommandAck", PUBLISHER),
}
ROUTE_TOPICS = {**COMMAND_TOPICS, **STATE_TOPICS}


def nav_state_name(nav_state: int) -> str:
    """``OFFBOARD``, ``POSCTL``, ... of a ``VehicleStatus.nav_state``."""
    return NAV_STATES.get(int(nav_state), f"nav_state {nav_state}")


class Px4ZenohSession(EventQueue):
    """Discovery, identification, arming, mode and command acks of one PX4; see the module docstring.

    Args:
        send_command: ``send_command(command, params7, confirmation)`` publishes one VehicleCommand.
        bench: propellers off: actuator commands may go out while disarmed.
        accept_hash_mismatch: use PX4's keys even where its type hash differs from the
            bundled definition's (a warning instead of an error).
    """

    def __init__(
        self,
        send_command: Callable[[int, tuple[float, ...], int], None],
        bench: bool = False,
        accept_hash_mismatch: bool = False,
    ) -> None:
        self.tracker = CommandTracker(send_command)
        self.bench = bench
        self.accept_hash_mismatch = accept_hash_mismatch
        self.endpoints: dict[str, Endpoint] = {}  # token -> endpoint (PX4's and others')
        self.resolved: dict[str, Resolved] | None = None
        self.error: str | None = None
        self.first_seen: float | None = None
        self.armed = False
        self.nav_state: int | None = None
        #: PX4 reports a failsafe the operator has not taken over
        self.failsafe = False
        self.system_type: int | None = None
        self.status_samples = 0
        self.losses = 0  # times PX4 withdrew its tokens
        self.monitors = {name: StreamMonitor() for name in STATE_TOPICS}
        self._events: list[LinkEvent] = []

    # -- state ------------------------------------------------------------------------------
    @property
    def heard(self) -> bool:
        """PX4's node declares topics on the router."""
        return any(e.node.startswith("px4") for e in self.endpoints.values())

    @property
    def identified(self) -> bool:
        """The route's keys are resolved (PX4 found, every topic declared)."""
        return self.resolved is not None

    @property
    def mode_name(self) -> str:
        return "unknown" if self.nav_state is None else nav_state_name(self.nav_state)

    @property
    def mode_active(self) -> bool:
        return self.nav_state == NAV_STATE_OFFBOARD

    @property
    def may_send_actuators(self) -> bool:
        """Commands may go out at all: keys known and armed, not in a failsafe (or ``bench``)."""
        return self.identified and (self.bench or (self.armed and not self.failsafe))

    @property
    def actuators_honoured(self) -> bool:
        """PX4 applies ActuatorMotors/Servos now: OFFBOARD active (or ``bench``)."""
        return self.bench or self.mode_active

    @property
    def engaged(self) -> bool:
        """Identified, armed (or bench) and OFFBOARD active (or bench): the trajectory may run."""
        return self.may_send_actuators and self.actuators_honoured

    def hashes_matching(self) -> bool:
        return self.resolved is not None and all(r.hash_matches for r in self.resolved.values())

    def describe(self) -> str:
        """``PX4 (Zenoh node px4_..., ...)`` for the log and ``--check``."""
        node = next((e.node for e in self.endpoints.values() if e.node.startswith("px4")), None)
        if node is None:
            return "PX4 not heard"
        defs = (
            f"message definitions of {DEFINITIONS_FROM}"
            if self.hashes_matching()
            else "message hashes differ from the bundled definitions"
            if self.resolved is not None
            else "keys not resolved"
        )
        return f"PX4 (Zenoh node {node}; {defs})"

    def rates(self, now: float) -> dict[str, float]:
        """Measured rate of each state topic over the last second, Hz."""
        return {name: m.rate_hz(now) for name, m in self.monitors.items()}

    # -- input ------------------------------------------------------------------------------
    def on_token(self, token: str, alive: bool, now: float) -> None:
        """A liveliness token declared (``alive``) or withdrawn."""
        if alive:
            ep = parse_token(token)
            if ep is None:
                return
            was = self.heard
            self.endpoints[token] = ep
            if not was and self.heard:
                self.first_seen = now
                self.say("vehicle_heard", f"PX4 heard on Zenoh: node {ep.node}")
            return
        if self.endpoints.pop(token, None) is None:
            return
        if self.resolved is not None and not self.heard:
            self.losses += 1
            self.resolved = None
            self.first_seen = None
            self.armed = False
            self.nav_state = None
            self.say(
                "vehicle_lost",
                "PX4 left the Zenoh router (its tokens were withdrawn): waiting for it again",
                logging.WARNING,
            )

    def on_status(self, values: Mapping[str, Any], now: float) -> None:
        """A decoded VehicleStatus."""
        self.status_samples += 1
        self.monitors["vehicle_status"].arrived(now)
        was_engaged = self.engaged
        armed = int(values["arming_state"]) == ARMING_STATE_ARMED
        nav = int(values["nav_state"])
        self.system_type = int(values["system_type"])
        failsafe = bool(values.get("failsafe", False)) and not bool(
            values.get("failsafe_and_user_took_over", False)
        )
        first = self.nav_state is None
        if first:
            self.armed, self.nav_state = armed, nav
            self.say(
                "vehicle_status",
                f"PX4 {'armed' if armed else 'disarmed'}, in {nav_state_name(nav)}",
            )
        else:
            if armed != self.armed:
                self.armed = armed
                self.say_arming(armed, self.bench)
            if nav != self.nav_state:
                before = self.mode_name
                self.nav_state = nav
                self.say("vehicle_mode", f"vehicle mode {before} -> {self.mode_name}")
        if failsafe != self.failsafe:
            self.failsafe = failsafe
            if failsafe:
                self.say(
                    "vehicle_mode",
                    f"PX4 in a failsafe ({self.mode_name}): nothing is streamed, so PX4 cannot "
                    "go back to OFFBOARD by itself; choose a mode on the ground station to clear "
                    "it, then OFFBOARD",
                    logging.WARNING,
                )
            else:
                self.say("vehicle_mode", f"PX4's failsafe cleared ({self.mode_name})")
        if self.engaged and not was_engaged:
            self.say("engaged", f"armed and {self.mode_name}: commands follow the trajectory")

    def on_ack(self, values: Mapping[str, Any], now: float) -> None:
        """A decoded VehicleCommandAck."""
        self.monitors["vehicle_command_ack"].arrived(now)
        self._events += self.tracker.on_ack(int(values["command"]), int(values["result"]), now)

    def arrived(self, topic: str, now: float) -> None:
        """A sample of state topic ``topic`` (rates)."""
        self.monitors[topic].arrived(now)

    # -- time -------------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Resolve the keys when due; resend due commands."""
        self._events += self.tracker.tick(now)
        if self.resolved is not None or self.first_seen is None or self.error is not None:
            return
        eps = list(self.endpoints.values())
        try:
            resolved = resolve(eps, ROUTE_TOPICS.values(), self.accept_hash_mismatch)
        except DiscoveryError as exc:
            if now - self.first_seen < DISCOVERY_GRACE_S:
                return  # more tokens may still come
            self.error = str(exc)
            self.say("route_refused", self.error, logging.ERROR)
            return
        self.resolved = resolved
        for r in resolved.values():
            if not r.hash_matches:
                self.say(
                    "hash_mismatch",
                    f"topic {r.need.topic}: PX4's hash {r.endpoint.type_hash} differs from the "
                    f"bundled {r.expected_hash}; using PX4's key (--accept-hash-mismatch)",
                    logging.WARNING,
                )
        self.say("autopilot_identified", f"autopilot: {self.describe()}")

    def waiting_for(self) -> str:
        """Why the trajectory has not started (one sentence), or ``""`` when engaged."""
        if self.engaged:
            return ""
        if not self.heard:
            return "waiting for PX4 on the Zenoh router (px4-zenoh start on the vehicle)"
        if not self.identified:
            return "waiting for PX4 to declare the route's topics"
        if self.nav_state is None:
            return (
                "waiting for VehicleStatus (if it never comes: PX4's reliable publishers lose "
                "samples, see `ffb companion --check`)"
            )
        if self.armed and self.failsafe and not self.bench:
            return (
                f"PX4 in a failsafe ({self.mode_name}): nothing is streamed until the operator "
                "clears it (a mode switch), then OFFBOARD"
            )
        if not self.may_send_actuators:
            return "waiting for the vehicle to be armed (nothing is sent while disarmed)"
        return (
            f"armed in {self.mode_name}, streaming OffboardControlMode, waiting for OFFBOARD "
            "(PX4 enters it only while the stream arrives)"
        )

    def key(self, name: str) -> str:
        """The resolved key of route topic ``name`` (``actuator_motors``, ...)."""
        assert self.resolved is not None, "keys not resolved"
        return self.resolved[ROUTE_TOPICS[name].topic].key
