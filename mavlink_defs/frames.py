"""Frame conversion between MAVLink (earth NED, body FRD) and the paper's frames.

The paper (Kara-Mohamed 2017) uses an earth frame with z up and a body frame
with z up. This project fixes the paper's frames as **earth NWU** (x north,
y west, z up) and **body FLU** (x forward, y left, z up): each is the MAVLink
frame rotated by pi about its x axis, so the conversion is the same involution
both ways:

* positions and velocities: ``(x, y, z) -> (x, -y, -z)``
* Euler angles (ZYX, roll phi, pitch theta, yaw psi): ``(phi, theta, psi) ->
  (phi, -theta, -psi)``
* body rates: ``(p, q, r) -> (p, -q, -r)``

Units pass through unchanged (m, m/s, rad, rad/s). :func:`quaternion_from_euler`
is the one map from ZYX Euler angles to an attitude quaternion (MAVLink's
HIL_STATE_QUATERNION, Foxglove's transforms).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

_FLIP = np.array([1.0, -1.0, -1.0])


def flip_axes(vec: ArrayLike) -> np.ndarray:
    """Convert a 3-vector (or an ``(n, 3)`` array) between NED/FRD and NWU/FLU.

    The map is its own inverse, so one function serves both directions for
    positions, velocities, Euler angles (roll, pitch, yaw) and body rates.
    """
    arr = np.asarray(vec, dtype=float)
    if arr.shape[-1] != 3:
        raise ValueError(f"frame conversion needs 3-vectors, got shape {arr.shape}")
    return arr * _FLIP


def flip_xyz(x: float, y: float, z: float) -> np.ndarray:
    """:func:`flip_axes` of one 3-vector given as three floats: ``[x, -y, -z]``.

    The same numbers (a sign change is exact) without the generic array path:
    the companion converts four 3-vectors of every state frame.
    """
    return np.array((float(x), -float(y), -float(z)))


ned_to_paper = flip_axes
paper_to_ned = flip_axes


def quaternion_from_euler(euler: Sequence[float]) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` of ZYX Euler angles ``(roll, pitch, yaw)`` (rad).

    The rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)``, body to earth, in whichever frame pair
    the angles are given (NED/FRD angles: FRD to NED; the paper's angles: FLU to NWU). Of
    ``q`` and ``-q`` (the same rotation) the one with ``w >= 0``. Plain floats, no arrays:
    the plant converts one attitude per physics step.
    """
    hr, hp, hy = 0.5 * euler[0], 0.5 * euler[1], 0.5 * euler[2]
    sr, cr, sp, cp, sy, cy = (
        math.sin(hr),
        math.cos(hr),
        math.sin(hp),
        math.cos(hp),
        math.sin(hy),
        math.cos(hy),
    )
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
