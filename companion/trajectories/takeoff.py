"""A take-off prepended to a tri-rotor trajectory: a smooth climb from the ground to its start.

A vehicle that starts on the ground (an autopilot's simulator, a real vehicle) cannot
jump to a trajectory that starts in the air (the helix starts 1 m up): a step of the
reference saturates the motors and the model match then measures the step, not the
tracking. :class:`TakeOff` flies first from ``ground`` (by default the point on the
ground, ``z = 0`` m, below the trajectory's start: the local origin of an autopilot
that armed there) to the trajectory's start over ``duration`` s, and then the
trajectory itself, shifted by ``duration``.

The climb is a quintic per position channel (x, y, z; m, earth NWU, z up) that leaves
the ground at rest (velocity and acceleration zero) and meets the trajectory's
position, velocity and acceleration at its start, so the joined reference is twice
continuously differentiable. The attitude channels hold the trajectory's start
values during the climb. The model match of a run compares the vehicle with the
model's response to this same joined reference, so the prepended climb is part of
what is matched, not hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.trajectories.template import TRIROTOR_CHANNELS, Step, Trajectory

#: The channels (indices of ``TRIROTOR_CHANNELS``) the climb moves: x, y, z.
POSITION = slice(3, 6)


def quintic_coefficients(
    p0: np.ndarray, p1: np.ndarray, v1: np.ndarray, a1: np.ndarray, duration: float
) -> np.ndarray:
    """Coefficients ``c[k]`` (rows k = 0..5, one column per channel) of
    ``p(t) = sum c[k] t^k`` with ``p(0) = p0``, ``p'(0) = p''(0) = 0`` and ``p``, ``p'``,
    ``p''`` equal to ``p1``, ``v1``, ``a1`` at ``t = duration``."""
    T = duration
    m = np.array(
        [
            [T**3, T**4, T**5],
            [3 * T**2, 4 * T**3, 5 * T**4],
            [6 * T, 12 * T**2, 20 * T**3],
        ]
    )
    rhs = np.vstack([p1 - p0, v1, a1])
    c = np.zeros((6, len(p0)))
    c[0] = p0
    c[3:] = np.linalg.solve(m, rhs)
    return c


def _start_derivatives(then: Trajectory) -> np.ndarray:
    """Rows 0..2: position, velocity, acceleration of ``then`` at ``t = 0`` (zero velocity
    and acceleration for a trajectory without analytic derivatives)."""
    derivatives = getattr(then, "derivatives", None)
    if derivatives is not None:
        return np.asarray(derivatives(0.0, 2), dtype=float)
    out = np.zeros((3, len(then.channels)))
    out[0] = then.reference(0.0)
    return out


@dataclass(frozen=True)
class TakeOff:
    """``then`` preceded by a climb of ``duration`` s from ``ground`` (see the module docstring).

    Attributes:
        then: the trajectory flown after the climb (tri-rotor channels).
        duration: climb time, s (> 0).
        ground: where the climb starts, m (x, y, z; earth NWU); default the point on the
            ground (z = 0) below the start of ``then``.

    Raises:
        ValueError: a trajectory without the tri-rotor's position channels, a duration
            that is not positive and finite, a ground point that is not finite.
    """

    then: Trajectory
    duration: float
    ground: tuple[float, float, float] | None = None
    _c: np.ndarray = field(init=False, repr=False, compare=False)
    _hold: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if tuple(self.then.channels) != TRIROTOR_CHANNELS:
            raise ValueError(
                f"a take-off needs the tri-rotor's position channels {TRIROTOR_CHANNELS}, "
                f"got {tuple(self.then.channels)}"
            )
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"take-off duration must be positive, got {self.duration} s")
        start = _start_derivatives(self.then)
        ground = (
            np.array([start[0, 3], start[0, 4], 0.0])
            if self.ground is None
            else np.asarray(self.ground, dtype=float)
        )
        if ground.shape != (3,) or not np.all(np.isfinite(ground)):
            raise ValueError(
                f"take-off ground point must be 3 finite values (m), got {self.ground}"
            )
        c = quintic_coefficients(
            ground, start[0, POSITION], start[1, POSITION], start[2, POSITION], self.duration
        )
        object.__setattr__(self, "_c", c)
        object.__setattr__(self, "_hold", start[0].copy())

    @property
    def channels(self) -> tuple[str, ...]:
        return TRIROTOR_CHANNELS

    #: derivatives continuous up to the acceleration at the join
    smoothness = 2

    def derivatives(self, t: float, order: int) -> np.ndarray:
        """Rows ``k = 0..order``: the ``k``-th time derivative of :meth:`reference`."""
        if t >= self.duration:
            inner = getattr(self.then, "derivatives", None)
            if inner is not None:
                return np.asarray(inner(t - self.duration, order), dtype=float)
            out = np.zeros((order + 1, len(TRIROTOR_CHANNELS)))
            out[0] = self.then.reference(t - self.duration)
            return out
        tc = max(t, 0.0)
        out = np.zeros((order + 1, len(TRIROTOR_CHANNELS)))
        out[0] = self._hold
        for k in range(order + 1):
            # d^k/dt^k sum c_j t^j = sum_{j>=k} c_j j!/(j-k)! t^(j-k)
            row = np.zeros(3)
            for j in range(k, 6):
                row += self._c[j] * (math.factorial(j) / math.factorial(j - k)) * tc ** (j - k)
            out[k, POSITION] = row
        return out

    def reference(self, t: float) -> np.ndarray:
        """``(roll, pitch, yaw, x, y, z)`` at ``t`` s (rad, m)."""
        if t >= self.duration:
            return np.asarray(self.then.reference(t - self.duration), dtype=float)
        return self.derivatives(t, 0)[0]

    def steps(self, duration: float) -> list[Step]:
        """The steps of ``then``, shifted by the climb."""
        return [
            Step(s.t + self.duration, s.channel, s.before, s.after)
            for s in self.then.steps(max(0.0, duration - self.duration))
        ]
