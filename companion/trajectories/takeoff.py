"""A take-off prepended to a tri-rotor trajectory: from the ground below its start to the path.

An autopilot's vehicle stands on the ground when the companion engages, while a
trajectory such as the helix starts in the air (1 m up). Flown as it is, the
reference's first sample is a step of the start's height. :class:`TakeOff` puts
a smooth take-off of ``duration_s`` seconds in front of the trajectory instead:

    r(t) = g + sigma(t / T) (r_inner(t - T) - g)     for 0 <= t < T,
    r(t) = r_inner(t - T)                            for t >= T,

``g`` the ground point below the trajectory's start (its x, y and attitude,
``ground_z`` for z), ``sigma`` the degree-7 smooth step
(:func:`companion.trajectories.blend.smooth_step`). The
vehicle leaves the ground at rest (first three derivatives of ``r`` zero at
``t = 0``) and meets the trajectory at ``t = T`` with the trajectory's own
position, velocity, acceleration and jerk, so the reference has no step and no
kink: the model's response to it (the model match) is that of the whole
flight, take-off included. Time ``t`` is the loop's (plant s from the first
state), so the trajectory's own clock starts ``T`` later.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.trajectories.blend import blend_derivatives, smooth_step
from companion.trajectories.template import TRIROTOR_CHANNELS, Step, Trajectory

#: Index of the height channel z (m, up) in :data:`TRIROTOR_CHANNELS`.
Z_CHANNEL = TRIROTOR_CHANNELS.index("z")


@dataclass(frozen=True)
class TakeOff:
    """``inner`` (a tri-rotor trajectory) after a take-off of ``duration_s`` s from ``ground_z``.

    Attributes:
        inner: the trajectory flown from ``t = duration_s`` on (its time ``t - duration_s``).
        duration_s: length of the take-off, s (> 0).
        ground_z: height the take-off starts from, m (earth NWU, z up; the vehicle's pad).
    """

    inner: Trajectory
    duration_s: float
    ground_z: float = 0.0

    def __post_init__(self) -> None:
        if tuple(self.inner.channels) != TRIROTOR_CHANNELS:
            raise ValueError(
                f"a take-off is for the tri-rotor's channels {TRIROTOR_CHANNELS}, "
                f"not {tuple(self.inner.channels)}"
            )
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"take-off duration must be positive, got {self.duration_s} s")
        if not math.isfinite(self.ground_z):
            raise ValueError(f"take-off ground height must be finite, got {self.ground_z} m")
        if self.inner.steps(self.duration_s):
            raise ValueError("a take-off needs a trajectory without steps")

    @property
    def channels(self) -> tuple[str, ...]:
        return TRIROTOR_CHANNELS

    @property
    def smoothness(self) -> int:
        """Continuous derivatives: those of the inner trajectory, at most 3 (the smooth step's)."""
        return min(int(getattr(self.inner, "smoothness", 0)), 3)

    @property
    def ground(self) -> np.ndarray:
        """Where the take-off starts: the trajectory's start with z at ``ground_z``."""
        g = np.array(self.inner.reference(0.0), dtype=float)
        g[Z_CHANNEL] = self.ground_z
        return g

    def reference(self, t: float) -> np.ndarray:
        """``(roll, pitch, yaw, x, y, z)`` at loop time ``t`` s (rad, m)."""
        T = self.duration_s
        r = np.asarray(self.inner.reference(t - T), dtype=float)
        if t >= T:
            return r
        g = self.ground
        return g + smooth_step(t / T, 0)[0] * (r - g)

    def derivatives(self, t: float, order: int) -> np.ndarray:
        """Rows ``k = 0..order``: the ``k``-th time derivative of :meth:`reference` (Leibniz)."""
        T = self.duration_s
        derivatives = getattr(self.inner, "derivatives", None)
        if derivatives is None:
            raise TypeError(f"{type(self.inner).__name__} has no derivatives")
        d = np.array(derivatives(t - T, order), dtype=float)
        if t >= T:
            return d
        return blend_derivatives(d, self.ground, t, T)

    def steps(self, duration: float) -> list[Step]:
        """The inner trajectory's steps, later by the take-off (none: refused at build)."""
        return []


__all__ = ["TakeOff"]
