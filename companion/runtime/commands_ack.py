"""COMMAND_LONG with acknowledgement tracking, retry and backoff (pure: no I/O, caller's clock).

Every command sent through :class:`CommandTracker` waits for its COMMAND_ACK.
An ``MAV_RESULT_ACCEPTED`` ends it; ``MAV_RESULT_IN_PROGRESS`` extends the wait;
any other result (a refusal) or no answer within the timeout schedules a
resend after a backoff that doubles each time (the ``confirmation`` field counts
the resends, as the MAVLink command protocol asks). After ``max_attempts`` the
command is given up. Every refusal, every give-up and every late success is
reported as a :class:`LinkEvent` naming the command and the ``MAV_RESULT``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pymavlink import mavutil

_log = logging.getLogger(__name__)
_M = mavutil.mavlink


@dataclass(frozen=True)
class LinkEvent:
    """Something the link wants the operator to know (log line and telemetry event).

    Attributes:
        kind: short machine-readable kind (``command_refused``, ``vehicle_armed`` ...).
        detail: one human-readable sentence.
    """

    kind: str
    detail: str


class EventQueue:
    """Events an autopilot session queues for the log and telemetry (:class:`LinkEvent`)."""

    _events: list[LinkEvent]

    def take_events(self) -> list[LinkEvent]:
        """The events since the last call (oldest first)."""
        ev, self._events = self._events, []
        return ev

    def say(self, kind: str, detail: str, level: int = logging.INFO) -> None:
        """Log ``detail`` and queue it as a :class:`LinkEvent` of ``kind``."""
        _log.log(level, "%s", detail)
        self._events.append(LinkEvent(kind, detail))

    def say_arming(self, armed: bool, bench: bool) -> None:
        """The vehicle armed (``vehicle_armed``) or disarmed (``vehicle_disarmed``, a warning)."""
        if armed:
            self.say("vehicle_armed", "vehicle armed")
        else:
            self.say(
                "vehicle_disarmed",
                "vehicle disarmed: actuator commands stopped"
                if not bench
                else "vehicle disarmed (bench: commands continue)",
                logging.WARNING,
            )


def enum_name(enum: str, value: int) -> str:
    """The dialect's name of ``value`` in ``enum`` (``MAV_RESULT_DENIED``), or the number."""
    entry = _M.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum}({value})"


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    label: str
    attempts: int = 0
    deadline: float = 0.0  # wait for the ack until then (s)
    resend_at: float | None = None  # scheduled resend (after a refusal or timeout)
    refusals: list[str] = field(default_factory=list)


class CommandTracker:
    """Send commands, match their COMMAND_ACKs, retry with backoff.

    Args:
        send: ``send(command, params7, confirmation)`` transmits one COMMAND_LONG.
        ack_timeout_s: how long an attempt waits for its ack (s).
        max_attempts: attempts per command before it is given up (>= 1).
        backoff_s: wait before the first resend (s); doubles on each further one.
    """

    def __init__(
        self,
        send: Callable[[int, tuple[float, ...], int], None],
        ack_timeout_s: float = 0.5,
        max_attempts: int = 4,
        backoff_s: float = 0.25,
    ) -> None:
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts}")
        if not (ack_timeout_s > 0 and backoff_s > 0):
            raise ValueError("ack_timeout_s and backoff_s must be > 0 s")
        self._send = send
        self.ack_timeout_s = ack_timeout_s
        self.max_attempts = max_attempts
        self.backoff_s = backoff_s
        self._pending: list[_Pending] = []
        self.accepted: list[str] = []  # labels of accepted commands, in order
        self.failed: list[str] = []  # labels of commands given up

    @property
    def pending(self) -> list[str]:
        """Labels of the commands still waiting (for an ack or a resend)."""
        return [p.label for p in self._pending]

    def submit(self, command: int, params: Sequence[float], label: str, now: float) -> None:
        """Send ``command`` now (replacing a pending one with the same ``label``)."""
        params7 = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        self._pending = [p for p in self._pending if p.label != label]
        p = _Pending(command, params7[:7], label)
        self._pending.append(p)
        self._attempt(p, now)

    def _attempt(self, p: _Pending, now: float) -> None:
        self._send(p.command, p.params, p.attempts)  # confirmation: 0, 1, 2 ...
        p.attempts += 1
        p.deadline = now + self.ack_timeout_s
        p.resend_at = None

    def _retry_or_give_up(self, p: _Pending, now: float, why: str) -> list[LinkEvent]:
        p.refusals.append(why)
        if p.attempts >= self.max_attempts:
            self._pending.remove(p)
            self.failed.append(p.label)
            detail = f"{p.label}: given up after {p.attempts} attempts ({'; '.join(p.refusals)})"
            _log.error("%s", detail)
            return [LinkEvent("command_failed", detail)]
        p.resend_at = now + self.backoff_s * 2 ** (p.attempts - 1)
        p.deadline = float("inf")
        detail = (
            f"{p.label}: {why}; retrying in {p.resend_at - now:.2f} s (attempt {p.attempts + 1})"
        )
        _log.warning("%s", detail)
        return [LinkEvent("command_refused", detail)]

    def on_ack(self, command: int, result: int, now: float) -> list[LinkEvent]:
        """Handle one COMMAND_ACK; returns the events it causes."""
        for p in self._pending:
            if p.command == command and p.resend_at is None:
                break
        else:
            return []  # an ack for nothing we wait for (a duplicate, or another sender's)
        if result == _M.MAV_RESULT_ACCEPTED:
            self._pending.remove(p)
            self.accepted.append(p.label)
            if p.refusals:
                return [
                    LinkEvent("command_accepted", f"{p.label}: accepted on attempt {p.attempts}")
                ]
            _log.info("%s: accepted", p.label)
            return []
        if result == _M.MAV_RESULT_IN_PROGRESS:
            p.deadline = now + self.ack_timeout_s
            return []
        return self._retry_or_give_up(p, now, f"refused with {enum_name('MAV_RESULT', result)}")

    def tick(self, now: float) -> list[LinkEvent]:
        """Resend what is due and time out what went unanswered; returns the events."""
        events: list[LinkEvent] = []
        for p in list(self._pending):
            if p.resend_at is not None and now >= p.resend_at:
                self._attempt(p, now)
            elif p.resend_at is None and now >= p.deadline:
                events += self._retry_or_give_up(
                    p, now, f"no COMMAND_ACK within {self.ack_timeout_s:.2f} s"
                )
        return events
