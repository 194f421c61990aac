"""The preview reference generator: feeds the Ff/Fb the reference ``r = T^-1 r_d``.

:class:`PreviewReference` wraps a known trajectory ``r_d`` (one with
``derivatives(t, order)``) and the stable inverse of the designed nominal
response ``T`` (:mod:`companion.design.preview`). The loop asks it for
``reference(t)`` as it asks any trajectory; it answers the reference to feed,
and :meth:`PreviewReference.desired` the true trajectory ``r_d(t)``, against
which tracking is measured.

Start-up and initial state: the inverse starts at rest at ``r_d(0)`` (the state
of ``T`` with constant input ``r_d(0)``), exactly the state the controller's
nominal model starts in when the vehicle starts at rest at ``r_d(0)``. A
trajectory that starts moving (the helix has 0.31 m/s at ``t = 0``) cannot be
followed from rest, so the inverse is driven during the first ``startup_s``
seconds by the blend

    y_target(t) = r_d(0) + sigma(t / startup_s) (r_d(t) - r_d(0)),

``sigma`` the degree-7 smooth step (0 to 1, first three derivatives zero at both
ends): ``y_target`` leaves ``r_d(0)`` at rest and is ``r_d`` itself from
``startup_s`` on. The nominal output follows ``y_target`` exactly, so it is on the
trajectory after ``startup_s``. (Without the blend the first reference sample
would carry the trajectory's initial velocity as a jump, a jerk kick that the
nonlinear vehicle answers with a slow attitude excursion.) Any residual offset of
the inverse's state decays with ``(s + lambda)^rho`` per channel (``lambda`` =
``correction_rate``, rad/s).

Time: the inverse is stepped exactly (first-order hold of the trajectory's
derivatives) on a grid of ``dt`` s; a time between grid points takes one
partial step. Times are expected to increase (plant time); a time before the
last one replays the inverse from the start, so ``reference(t)`` stays a pure
function of ``t``.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.design.preview import (
    DEFAULT_CORRECTION_RATE,
    PreviewError,
    StableInverse,
    foh_matrices,
    stable_inverse,
)
from companion.trajectories.blend import blend_derivatives
from companion.trajectories.template import Step, Trajectory
from companion.vehicles.design_file import SavedDesign
from companion.vehicles.profile import VehicleProfile, load_profile

_log = logging.getLogger(__name__)

#: Default duration of the start-up blend, s.
DEFAULT_STARTUP_S = 2.0


class PreviewReference:
    """``reference(t) = (T^-1 r_d)(t)`` for a trajectory with derivatives; a :class:`Trajectory`.

    Args:
        trajectory: ``r_d``; needs ``derivatives(t, order)`` and ``smoothness`` at
            least the nominal response's largest relative degree.
        inverse: the stable inverse of the nominal response.
        dt: grid step, s (the loop period).

    Raises:
        PreviewError: the trajectory is not smooth enough (steps, linear waypoints).
    """

    def __init__(
        self,
        trajectory: Trajectory,
        inverse: StableInverse,
        dt: float,
        startup_s: float = DEFAULT_STARTUP_S,
    ) -> None:
        order = inverse.max_order
        smooth = getattr(trajectory, "smoothness", -1)
        if not hasattr(trajectory, "derivatives") or smooth < order:
            what = type(trajectory).__name__
            raise PreviewError(
                f"preview needs the trajectory's derivatives up to order {order} (the relative degree "
                f"of the nominal response); {what} has continuous derivatives only up to order "
                f"{smooth} (square waves step; waypoints need --interpolation minsnap)"
            )
        if not dt > 0:
            raise ValueError(f"preview grid step must be positive, got {dt} s")
        if not startup_s >= 0:
            raise ValueError(f"preview start-up time must be >= 0, got {startup_s} s")
        self.startup_s = float(startup_s)
        self.trajectory = trajectory
        self.inverse = inverse
        self.channels = tuple(trajectory.channels)
        self.dt = float(dt)
        self._order = order
        self._grid = foh_matrices(inverse, self.dt)
        self._partial: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._restart()

    def _restart(self) -> None:
        self._k = 0
        w0 = self._w(0.0)
        self._x = self.inverse.rest_state(self.trajectory.reference(0.0))
        self._wk = w0
        self._cache: tuple[float, np.ndarray] | None = None

    def _w(self, t: float) -> np.ndarray:
        return self.inverse.w(self.target_derivatives(t))

    def target_derivatives(self, t: float) -> np.ndarray:
        """Rows ``k = 0..rho``: derivatives of ``y_target`` (the start-up blend, then ``r_d``)."""
        d = self.trajectory.derivatives(t, self._order)
        if t >= self.startup_s:
            return d
        return blend_derivatives(d, self.trajectory.reference(0.0), t, self.startup_s)

    def _step(self, x, w0, w1, mats) -> np.ndarray:
        Phi, G0, G1 = mats
        return Phi @ x + G0 @ w0 + G1 @ (w1 - w0)

    def _partial_mats(self, h: float):
        key = int(round(h * 1e9))
        mats = self._partial.get(key)
        if mats is None:
            if len(self._partial) > 64:
                self._partial.clear()
            mats = foh_matrices(self.inverse, key / 1e9)
            self._partial[key] = mats
        return mats

    def reference(self, t: float) -> np.ndarray:
        """The reference to feed at ``t`` s (m, rad; the trajectory's frame)."""
        if self._cache is not None and self._cache[0] == t:
            return self._cache[1]
        t = max(float(t), 0.0)
        if t < self._k * self.dt - 1e-12:
            _log.debug("preview: time went back to %.6f s, replaying the inverse", t)
            self._restart()
        while (self._k + 1) * self.dt <= t + 1e-12:
            w1 = self._w((self._k + 1) * self.dt)
            self._x = self._step(self._x, self._wk, w1, self._grid)
            self._wk = w1
            self._k += 1
        h = t - self._k * self.dt
        if h > 1e-9:
            w = self._w(t)
            x = self._step(self._x, self._wk, w, self._partial_mats(h))
        else:
            w, x = self._wk, self._x
        r = self.inverse.feed(x, w)
        self._cache = (t, r)
        return r

    def desired(self, t: float) -> np.ndarray:
        """The trajectory itself, ``r_d(t)`` (what tracking is measured against)."""
        return self.trajectory.reference(t)

    def steps(self, duration: float) -> list[Step]:
        """The trajectory's steps (none: a trajectory with steps is refused)."""
        return self.trajectory.steps(duration)


def make_preview(
    trajectory: Trajectory,
    vehicle: str | VehicleProfile,
    mode: str,
    dt: float,
    correction_rate: float = DEFAULT_CORRECTION_RATE,
    startup_s: float = DEFAULT_STARTUP_S,
    design: SavedDesign | None = None,
) -> PreviewReference:
    """Preview for the designed nominal response the companion flies in ``mode`` (``ffb`` only).

    ``vehicle`` is a bundled vehicle's name or a :class:`VehicleProfile`; ``design``
    a saved design for it (``ffb design synthesize --out``), else the paper's weights
    are synthesised, exactly as :func:`companion.runtime.controller.build_law` does.

    Raises:
        PreviewError: feedback-only mode (its nominal response is not ``N_s F``),
            no stable inverse, or a trajectory without the derivatives needed.
        ValueError: a saved design made for another vehicle file.
    """
    if mode != "ffb":
        raise PreviewError(
            "preview inverts the Ff/Fb nominal response N_s F: use it with --mode ffb"
        )
    from companion.runtime.controller import continuous_design

    profile = vehicle if isinstance(vehicle, VehicleProfile) else load_profile(vehicle)
    _, nominal, _, _ = continuous_design(profile, "ffb", design)
    inverse = stable_inverse(nominal, correction_rate)
    return PreviewReference(trajectory, inverse, dt, startup_s)
