"""Packet loss and added delay on the plant's control link, in plant time.

Only the control traffic is impaired: the state frames (plant to companion)
and the actuator commands (companion to plant). HEARTBEAT, FFB_PLANT_STATUS
and STATUSTEXT pass untouched.

**Loss.** The state frame of control step ``k`` (stamp ``t_k = k T``) is lost
with probability ``loss_state``; the command answering it (stamp ``t_k``) with
probability ``loss_command``. Each decision is a pure function of
``(seed, direction, k)`` (:func:`lost`, a counter-based hash), not a random
stream consumed in arrival order, so a run loses the same packets on every
machine, whatever the wall clock, the load or the lockstep re-sends do.

What a loss means to the plant:

* **lockstep**: a lost state frame is never sent. The companion cannot answer
  a frame it never got, so the plant does not wait for that answer: the
  actuators hold the last delivered command for that control period and frame
  ``k + 1`` follows. A lost command is received and discarded; the actuators
  again hold the last delivered command for that period, as a real actuator
  does when no fresh setpoint arrives (zero-order hold). Neither case waits on
  wall time, so a lockstep run never deadlocks and stays bit-identical for
  equal options. Before the first delivered command the hold is the vehicle's
  trim (tri-rotor hover trim, trainer 0 V), as in real time.
* **real time**: a lost frame is not sent, a lost command is discarded on
  arrival, the newest delivered command is held; the plant's command timeout
  (actuator failsafe) and the companion's state timeout (its failsafe) act on
  the gaps as on any lossy link.

**Cut.** Every packet of the control steps ``cut_from <= k < cut_to`` is lost,
both directions (a link that goes quiet for a window of plant time, the same
window on every run): what that means to the plant is the loss above, for every
frame of the window.

**Delay.** Every delivered command takes effect ``delay_steps`` physics steps
(of ``1 / physics_rate_hz`` s of plant time) later than it would on a perfect
link: a FIFO of physics steps, filled with the hold before the first command.
``N`` whole control frames are ``N * substeps`` physics steps. The delay is
put on the command path: for the closed loop a delay anywhere in the loop is
the same loop delay, and the lockstep protocol's stamp echo stays unchanged
(the companion still answers frame ``t_k`` with stamp ``t_k``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

_MASK = (1 << 64) - 1
#: Direction numbers of the two loss streams (the hash's stream argument).
COMMAND, STATE = 1, 2


def _mix(z: int) -> int:
    """SplitMix64's finaliser: a bijective 64-bit hash of ``z``."""
    z = (z + 0x9E3779B97F4A7C15) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def unit(seed: int, stream: int, k: int) -> float:
    """A number in ``[0, 1)`` that is a pure function of ``(seed, stream, k)`` (uniform over them)."""
    return _mix(_mix(_mix(seed & _MASK) ^ stream) ^ (k & _MASK)) / 2.0**64


def lost(seed: int, stream: int, k: int, p: float) -> bool:
    """Whether packet ``k`` of direction ``stream`` is lost, with probability ``p``."""
    return p > 0.0 and unit(seed, stream, k) < p


@dataclass(frozen=True)
class ImpairmentSpec:
    """The link's impairment.

    Attributes:
        loss_command: probability that a command (companion to plant) is lost, in [0, 1].
        loss_state: probability that a state frame (plant to companion) is lost, in [0, 1].
        delay_steps: added delay of every delivered command, in physics steps (>= 0).
        seed: seed of the loss decisions.
        cut_from: first control step of the cut (every packet lost), inclusive.
        cut_to: end of the cut, exclusive (``cut_to <= cut_from``: no cut).
    """

    loss_command: float = 0.0
    loss_state: float = 0.0
    delay_steps: int = 0
    seed: int = 0
    cut_from: int = 0
    cut_to: int = 0

    def __post_init__(self) -> None:
        for name in ("loss_command", "loss_state"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
        if not (isinstance(self.delay_steps, int) and self.delay_steps >= 0):
            raise ValueError(
                f"delay_steps must be an integer >= 0 (physics steps), got {self.delay_steps!r}"
            )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"the link seed must be an integer >= 0, got {self.seed!r}")
        if not all(isinstance(k, int) and k >= 0 for k in (self.cut_from, self.cut_to)):
            raise ValueError(
                f"the cut must be control steps >= 0, got {self.cut_from!r}..{self.cut_to!r}"
            )

    @property
    def enabled(self) -> bool:
        """Whether anything is impaired."""
        return (
            self.loss_command > 0
            or self.loss_state > 0
            or self.delay_steps > 0
            or self.cut_to > self.cut_from
        )

    def in_cut(self, k: int) -> bool:
        """Whether control step ``k`` falls in the cut."""
        return self.cut_from <= k < self.cut_to


def cut_steps(start_s: float, length_s: float, rate_hz: float) -> tuple[int, int]:
    """The control steps ``[k0, k1)`` whose stamps ``k / rate_hz`` fall in ``[start_s, start_s +
    length_s)`` (plant time, s).

    Raises:
        ValueError: a start or length that is negative or not finite.
    """
    if not (math.isfinite(start_s) and start_s >= 0 and math.isfinite(length_s) and length_s >= 0):
        raise ValueError(
            f"--link-cut needs START,LENGTH >= 0 (s of plant time), got {start_s!r},{length_s!r}"
        )

    def first_at_or_after(t: float) -> int:
        return math.ceil(t * rate_hz - 1e-9)

    return first_at_or_after(start_s), first_at_or_after(start_s + length_s)


def delay_steps(
    frames: int, ms: float, substeps: int, physics_rate_hz: int, what: str = "--link-delay-ms"
) -> int:
    """The added delay in physics steps: ``frames`` control frames plus ``ms`` of plant time.

    Raises:
        ValueError: ``frames < 0``, ``ms < 0``, or ``ms`` not a whole number of physics steps.
    """
    if frames < 0:
        raise ValueError(f"the delay in frames must be >= 0, got {frames}")
    if not (math.isfinite(ms) and ms >= 0):
        raise ValueError(f"{what} must be >= 0 ms, got {ms!r}")
    steps = ms * physics_rate_hz / 1000.0
    if abs(steps - round(steps)) > 1e-9:
        raise ValueError(
            f"{what} {ms:g} ms is not a whole number of physics steps "
            f"({1000.0 / physics_rate_hz:g} ms at {physics_rate_hz} Hz)"
        )
    return frames * substeps + int(round(steps))


class LinkImpairment:
    """The impairment of one run: loss decisions, the held command and the delay FIFO.

    ``hold`` is the physical setpoint held before the first delivered command
    (the trim); ``substeps`` the physics steps per control period.
    """

    def __init__(self, spec: ImpairmentSpec, hold: Sequence[float], substeps: int) -> None:
        self.spec = spec
        self.substeps = substeps
        self._held: Sequence[float] = tuple(hold)
        self._fifo: deque[Sequence[float]] = deque([self._held] * spec.delay_steps)
        self.states_lost = 0
        self.commands_lost = 0

    def state_lost(self, k: int) -> bool:
        """Whether the state frame of step ``k`` is lost (counted when it is)."""
        out = self.spec.in_cut(k) or lost(self.spec.seed, STATE, k, self.spec.loss_state)
        self.states_lost += out
        return out

    def command_lost(self, k: int) -> bool:
        """Whether the command stamped ``t_k`` is lost (counted when it is)."""
        out = self.spec.in_cut(k) or lost(self.spec.seed, COMMAND, k, self.spec.loss_command)
        self.commands_lost += out
        return out

    def period_inputs(self, command: Sequence[float] | None) -> list[Sequence[float]]:
        """Lockstep: the setpoints of the next ``substeps`` physics steps (physical units).

        ``command`` is the command delivered for this period, or ``None`` when
        none was (lost command or lost frame): the last delivered one is held.
        """
        if command is not None:
            self._held = tuple(command)
        if not self.spec.delay_steps:
            return [self._held] * self.substeps
        fifo = self._fifo
        fifo.extend([self._held] * self.substeps)
        return [fifo.popleft() for _ in range(self.substeps)]
