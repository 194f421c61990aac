"""The PX4 Zenoh route's state source: VehicleAttitude + VehicleLocalPosition -> StateFrame.

Pure (no I/O). PX4's frames: ``VehicleAttitude.q`` (w, x, y, z, Hamilton) rotates
body FRD into earth NED; ``VehicleLocalPosition`` is NED (m, m/s). The frame given
to the loop is in the paper's frames (earth NWU, body FLU), converted by
:func:`mavlink_defs.frames.flip_xyz` exactly as the MAVLink link converts ATTITUDE
and LOCAL_POSITION_NED: ZYX Euler angles of the NED/FRD quaternion, then
``(roll, -pitch, -yaw)``.

VehicleAttitude carries no body rates, so they are derived from consecutive
quaternions: ``omega_FRD = 2 * angle-axis(conj(q_prev) * q) / dt`` with ``dt`` from
``timestamp_sample`` (exact for a constant rate between samples; PX4 publishes
the attitude at about 200 Hz). The first sample, a sample with ``dt`` outside
``(0, MAX_RATE_DT_S]`` or after a quaternion reset gives zero rates.

Every VehicleAttitude sample closes a frame with the newest local position, when that
belongs with it: its ``timestamp_sample`` within ``position_max_age_s`` of the
attitude's either way (by default ``LinkConfig.position_max_age_s``, the MAVLink link's
limit too). A position outside that window is forgotten (one further ahead is from
before PX4 restarted, one further behind from a position stream that stopped), and the
frame waits for a new position (``require_position``) or carries none. The frame's
``time_usec`` is the attitude's ``timestamp_sample`` (PX4's clock, us).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from companion.runtime.config import LinkConfig
from companion.runtime.link import StateFrame
from mavlink_defs.frames import flip_xyz

#: Longest gap (s) between two attitude samples over which rates are still differentiated.
MAX_RATE_DT_S = 0.05


def euler_zyx(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX, of the unit quaternion ``q`` = (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def body_rates(
    q_prev: Sequence[float], q: Sequence[float], dt: float
) -> tuple[float, float, float]:
    """Body angular velocity (rad/s, in the body frame of ``q``) that turns ``q_prev`` into
    ``q`` in ``dt`` s at a constant rate: ``2 * angle-axis(conj(q_prev) * q) / dt``."""
    w0, x0, y0, z0 = (float(v) for v in q_prev)
    w1, x1, y1, z1 = (float(v) for v in q)
    # d = conj(q_prev) * q
    dw = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    dx = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
    dy = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
    dz = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
    if dw < 0.0:  # the shorter way round
        dw, dx, dy, dz = -dw, -dx, -dy, -dz
    s = math.sqrt(dx * dx + dy * dy + dz * dz)
    if s < 1e-12:
        return 0.0, 0.0, 0.0
    angle = 2.0 * math.atan2(s, dw)
    k = angle / (s * dt)
    return dx * k, dy * k, dz * k


class Px4StateSource:
    """Builds :class:`StateFrame` from decoded PX4 samples; see the module docstring.

    Args:
        require_position: no frame until a VehicleLocalPosition with valid x, y and z
            has arrived (the tri-rotor needs position; the trainer does not).
        position_max_age_s: largest difference (s) between an attitude's and a local
            position's ``timestamp_sample`` for the two to make one frame.
    """

    def __init__(
        self,
        require_position: bool = False,
        position_max_age_s: float = LinkConfig.position_max_age_s,
    ) -> None:
        self.require_position = require_position
        self.position_max_age_s = position_max_age_s
        self._pos: Mapping[str, Any] | None = None
        self._q_prev: Sequence[float] | None = None
        self._t_prev: int | None = None
        self._reset_prev: int | None = None
        self.frames = 0
        self.attitude_samples = 0
        self.position_samples = 0
        #: local positions forgotten because they did not belong with the attitude after them
        self.positions_unpaired = 0

    def reset(self) -> None:
        """Forget the previous samples (PX4 restarted)."""
        self._pos = None
        self._q_prev = None
        self._t_prev = None
        self._reset_prev = None

    def on_local_position(self, values: Mapping[str, Any]) -> None:
        """A decoded VehicleLocalPosition."""
        self.position_samples += 1
        self._pos = values

    def _paired_position(self, attitude_us: int) -> Mapping[str, Any] | None:
        """The newest local position if it belongs with an attitude sampled at
        ``attitude_us`` (PX4 us), else ``None`` (and it is forgotten)."""
        pos = self._pos
        if pos is None:
            return None
        sampled = pos.get("timestamp_sample")
        if sampled is None or abs(attitude_us - int(sampled)) <= self.position_max_age_s * 1e6:
            return pos
        self._pos = None
        self.positions_unpaired += 1
        return None

    def on_attitude(self, values: Mapping[str, Any], rx_time: float) -> StateFrame | None:
        """A decoded VehicleAttitude; the frame it closes, or ``None`` (no position yet)."""
        self.attitude_samples += 1
        q = values["q"]
        t_us = int(values["timestamp_sample"])
        resets = int(values["quat_reset_counter"])
        rates = (0.0, 0.0, 0.0)
        if (
            self._q_prev is not None
            and self._t_prev is not None
            and resets == self._reset_prev
            and 0 < t_us - self._t_prev <= MAX_RATE_DT_S * 1e6
        ):
            rates = body_rates(self._q_prev, q, (t_us - self._t_prev) / 1e6)
        self._q_prev, self._t_prev, self._reset_prev = q, t_us, resets
        pos = self._paired_position(t_us)
        usable = pos is not None and bool(pos["xy_valid"]) and bool(pos["z_valid"])
        if self.require_position and not usable:
            return None
        roll, pitch, yaw = euler_zyx(q)
        if pos is not None and usable:
            position = flip_xyz(pos["x"], pos["y"], pos["z"])
            velocity = flip_xyz(pos["vx"], pos["vy"], pos["vz"])
        else:
            position, velocity = np.zeros(3), np.zeros(3)
        self.frames += 1
        return StateFrame(
            t_us,
            flip_xyz(roll, pitch, yaw),
            flip_xyz(*rates),
            position,
            velocity,
            None,
            rx_time,
        )
