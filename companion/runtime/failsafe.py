"""The companion's failsafe: a two-state machine, one module (no scattered ifs).

States: ``NOMINAL`` and ``FAILSAFE``. Triggers (enter):

* no fresh state for ``state_timeout_s`` (default 100 ms; the link dropped, the
  plant stopped answering),
* a state with a NaN/Inf or out of the envelope (tilt, rate, speed, distance),
* a failed control step (the tri-rotor's feedback-linearisation law refused).

Recovery (leave) only when a *fresh* state arrives, passes validation, and the
control step on it succeeds; the loop then restarts the controller from that
state (see :mod:`companion.runtime.loop`).

Safe output, sent at the loop rate while in failsafe (never the last command),
is the vehicle profile's (:meth:`companion.vehicles.profile.VehicleProfile.safe_output`):

* trainer: 0 V on every rotor;
* tri-rotor: level hover trim of its vehicle file (servos at the trim angle,
  motors at hover speed) for ``hover_hold_s``, then a descent with
  ``descent_thrust_fraction`` of the hover thrust. It is open loop on purpose: it
  must not depend on the state or the law that just failed.

Clock: every ``now`` given to the machine is on one clock, which the state
timeout and the safe output's schedule (hover hold, then descent) count in.
The loop (:mod:`companion.runtime.loop`) gives it plant time in lockstep (the
``time_usec`` of the frames, s since the first) and monotonic wall time (s) in
real time, so a lockstep run's failsafe falls on the same frames however fast
the machine runs. In lockstep plant time moves only with the frames: a gap in
them longer than ``state_timeout_s`` (frames the link lost while the plant went
on) is seen on the first frame after it, which enters the failsafe and, being
fresh and valid, leaves it again (the controller restarts from that state).
"""

from __future__ import annotations

import enum
import logging
import math
import sys
from dataclasses import dataclass

import numpy as np

from companion.runtime.config import FailsafeConfig
from companion.vehicles.compiled import compiled, kernel
from companion.vehicles.profile import VehicleProfile, load_profile

_log = logging.getLogger(__name__)

NOMINAL = "nominal"
FAILSAFE = "failsafe"


class FailsafeCause(enum.Enum):
    """Why the failsafe was entered (the text of :attr:`Transition.reason` gives the detail)."""

    NO_STATE = "no state"
    """No fresh state for ``state_timeout_s``."""
    INVALID_STATE = "invalid state"
    """A state with a NaN/Inf or out of the envelope."""
    CONTROL_FAILED = "control failed"
    """The control step refused the state (tri-rotor feedback linearisation)."""


@dataclass(frozen=True)
class Transition:
    """A failsafe event: ``kind`` is ``failsafe_enter`` or ``failsafe_leave``.

    ``reason`` is the human-readable detail; ``cause`` is the machine-readable
    cause of the episode (on a leave: the cause of the episode that ended).
    """

    kind: str
    reason: str
    time: float
    cause: FailsafeCause


#: :func:`state_problem`'s answers: a usable state, then each reason a state is not.
USABLE, NON_FINITE, TILT, RATE, SPEED, DISTANCE = 0, 1, 2, 3, 4, 5
_NO_ACTUATORS = np.zeros(0)


@kernel
def _finite(a):
    """Whether every number of the 1-D ``a`` is finite."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@kernel
def _beyond(a, n, limit):
    """Whether ``|a[i]| > limit`` for one of the first ``n`` (finite) numbers of ``a``."""
    for i in range(n):
        if a[i] > limit or -a[i] > limit:
            return True
    return False


@kernel
def state_problem(attitude, rates, position, velocity, actuators, limits):
    """Why a state (paper frames: attitude rad, body rates rad/s, position m, velocity m/s,
    the actuator states) is not usable: :data:`USABLE`, or the first of :data:`NON_FINITE`
    (any number, actuators included), :data:`TILT` (``|roll|`` or ``|pitch|`` beyond
    ``limits[0]`` rad), :data:`RATE` (a body rate beyond ``limits[1]``), :data:`SPEED` (a
    velocity component beyond ``limits[2]``), :data:`DISTANCE` (a position component
    beyond ``limits[3]``)."""
    if not (
        _finite(attitude)
        and _finite(rates)
        and _finite(position)
        and _finite(velocity)
        and _finite(actuators)
    ):
        return NON_FINITE
    if _beyond(attitude, 2, limits[0]):
        return TILT
    if _beyond(rates, rates.shape[0], limits[1]):
        return RATE
    if _beyond(velocity, velocity.shape[0], limits[2]):
        return SPEED
    if _beyond(position, position.shape[0], limits[3]):
        return DISTANCE
    return USABLE


class Failsafe:
    """The failsafe state machine for one vehicle (its profile, or a bundled vehicle's name)."""

    def __init__(self, cfg: FailsafeConfig, vehicle: VehicleProfile | str) -> None:
        self.cfg = cfg
        self.profile = vehicle if isinstance(vehicle, VehicleProfile) else load_profile(vehicle)
        self.state = NOMINAL
        self.entries = 0
        self.exits = 0
        self.reason = ""
        self._cause = FailsafeCause.INVALID_STATE  # of the current (or last) episode
        self._entered_at = -math.inf  # the safe output's schedule starts here
        self._last_valid: float | None = None
        # the check compiled (numba: compiled, or loaded from its cache, now), on the limits
        # of the configuration it was given (again if another is set)
        self._state_problem = compiled(sys.modules[__name__]).state_problem
        self._limits_of: FailsafeConfig | None = None
        self._limits = np.zeros(4)
        z3 = np.zeros(3)
        self._state_problem(z3, z3, z3, z3, _NO_ACTUATORS, self._limits)

    @property
    def active(self) -> bool:
        """True while the safe output is in force."""
        return self.state == FAILSAFE

    @property
    def cause(self) -> FailsafeCause | None:
        """Why the failsafe is in force, or ``None`` while nominal."""
        return self._cause if self.active else None

    # -- triggers ---------------------------------------------------------------------------
    def validate(self, frame) -> str | None:
        """Why ``frame`` (a :class:`~companion.runtime.link.StateFrame`) is not usable, or
        ``None`` (:func:`state_problem`, one compiled call)."""
        c = self.cfg
        act = frame.actuators
        problem = self._state_problem(
            frame.attitude, frame.rates, frame.position, frame.velocity,
            act if act is not None else _NO_ACTUATORS, self.limits(),
        )  # fmt: skip
        if problem == USABLE:
            return None
        if problem == NON_FINITE:
            return "non-finite state"
        if problem == TILT:
            return f"tilt beyond {c.max_tilt_rad} rad"
        if problem == RATE:
            return f"body rate beyond {c.max_rate_rad_s} rad/s"
        if problem == SPEED:
            return f"speed beyond {c.max_speed_m_s} m/s"
        return f"position beyond {c.max_distance_m} m"

    def limits(self) -> np.ndarray:
        """The envelope :func:`state_problem` judges a state against: tilt (rad), body rate
        (rad/s), speed (m/s), distance (m) of the configuration in force."""
        c = self.cfg
        if self._limits_of is not c:
            self._limits_of = c
            self._limits = np.array(
                [c.max_tilt_rad, c.max_rate_rad_s, c.max_speed_m_s, c.max_distance_m], dtype=float
            )
        return self._limits

    def enter(
        self,
        now: float,
        reason: str,
        cause: FailsafeCause = FailsafeCause.INVALID_STATE,
    ) -> Transition | None:
        """Enter failsafe (no-op if already in it) at ``now`` for ``cause``, ``reason``
        saying the detail; the safe output's schedule starts there. Returns the transition, if any.
        """
        if self.active:
            return None
        self.state = FAILSAFE
        self.entries += 1
        self.reason = reason
        self._cause = cause
        self._entered_at = now
        _log.warning("failsafe entered: %s", reason)
        return Transition("failsafe_enter", reason, now, cause)

    def leave(self, now: float) -> Transition | None:
        """Leave failsafe after a fresh valid state and a successful step (no-op if nominal)."""
        self._last_valid = now
        if not self.active:
            return None
        self.state = NOMINAL
        self.exits += 1
        _log.warning("failsafe left after %.3f s (%s)", now - self._entered_at, self.reason)
        reason, self.reason = self.reason, ""
        return Transition("failsafe_leave", f"fresh valid state (was: {reason})", now, self._cause)

    def mark_fresh(self, now: float) -> None:
        """A valid state arrived at ``now`` (s): restarts the timeout."""
        self._last_valid = now

    def timed_out(self, now: float) -> bool:
        """Whether :meth:`tick` at ``now`` (s) would enter the failsafe (nothing changes)."""
        last = self._last_valid
        return last is not None and not self.active and now - last > self.cfg.state_timeout_s

    def tick(self, now: float) -> Transition | None:
        """Check the state timeout at ``now`` (s); the clock starts at the first valid state."""
        if self.timed_out(now):
            return self.enter(
                now,
                f"no state for {1e3 * self.cfg.state_timeout_s:.0f} ms",
                FailsafeCause.NO_STATE,
            )
        return None

    # -- output -----------------------------------------------------------------------------
    def safe_output(self, now: float) -> np.ndarray:
        """The safe actuator setpoints (physical units) at ``now`` (s, the clock of :meth:`enter`)."""
        return self.profile.safe_output(now - self._entered_at, self.cfg)
