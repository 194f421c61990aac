"""The degree-7 smooth step and the blend of a start point into a trajectory with it.

``y(t) = start + sigma(t / T) (target(t) - start)`` leaves ``start`` at rest and is
``target`` itself from ``t = T`` on, with ``target``'s first three derivatives there
(those of ``sigma`` vanish at both ends). The preview's start-up and the take-off
(:class:`companion.trajectories.takeoff.TakeOff`) are this blend.
"""

from __future__ import annotations

import math

import numpy as np

_SIGMA = np.polynomial.Polynomial([0, 0, 0, 0, 35.0, -84.0, 70.0, -20.0])


def smooth_step(tau: float, order: int) -> np.ndarray:
    """``sigma(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7`` on [0, 1] and its derivatives to ``order``.

    1 for ``tau >= 1`` (derivatives 0); derivatives 1 to 3 vanish at both ends.
    """
    out = np.zeros(order + 1)
    if tau >= 1.0:
        out[0] = 1.0
        return out
    for k in range(order + 1):
        out[k] = _SIGMA.deriv(k)(tau) if k else _SIGMA(tau)
    return out


def blend_derivatives(target: np.ndarray, start: np.ndarray, t: float, T: float) -> np.ndarray:
    """Rows ``k = 0..order`` of ``start + sigma(t / T) (target - start)`` (Leibniz's rule).

    Args:
        target: rows ``k = 0..order``: the target's ``k``-th derivatives at ``t``.
        start: the point the blend leaves (one row).
        t: time, s (clamped at 0 below); T: the blend's length, s (> 0).
    """
    order = target.shape[0] - 1
    dev = np.array(target, dtype=float)
    dev[0] = target[0] - start
    sig = smooth_step(max(t, 0.0) / T, order)
    out = np.zeros_like(dev)
    for k in range(order + 1):
        for j in range(k + 1):
            out[k] += math.comb(k, j) * sig[j] / T**j * dev[k - j]
    out[0] += start
    return out


__all__ = ["blend_derivatives", "smooth_step"]
