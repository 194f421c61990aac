"""Loop-at-a-time margins and frequency-grid figures of a feedback loop (pure math).

For the output loop ``L = P K`` (negative feedback ``u = -K y``) with every loop
closed, ``S = (I + L)^-1``; breaking loop ``i`` alone leaves the scalar loop

    L_i = 1 / S_ii - 1

(the others stay closed). Its crossover (``|L_i| = 1``), classical gain and
phase margins, and the symmetric disk margin (Seiler, Packard and Gahinet,
"An introduction to disk margins", IEEE Control Systems 2020; ``sigma = 0``)

    alpha = 1 / max_w |S_i - 1/2|,   S_i = 1 / (1 + L_i),

with disk gain margin ``[(1 - alpha/2)/(1 + alpha/2), (1 + alpha/2)/(1 - alpha/2)]``
and disk phase margin ``2 atan(alpha/2)``, are evaluated on a log grid
refined by bisection. Frequencies in rad/s, gains in dB, phases in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.design._matrices import Matrices
from companion.design._search import golden_section_max

#: Largest condition number of the eigenvector matrix for the modal evaluation.
MODAL_COND_MAX = 1e8


class FrequencyResponse:
    """``G(jw)`` of a state-space system, evaluated for many frequencies at once.

    Modal form when ``A`` is diagonalisable with well-conditioned eigenvectors
    (``A = V diag(l) V^-1``: ``G(jw) = C V diag(1/(jw - l)) V^-1 B + D``, one
    vectorised product for the whole grid); otherwise one batched dense solve of
    ``(jw I - A) X = B``.
    """

    def __init__(self, sys: Matrices) -> None:
        A, B, C, D = sys
        self.A, self.B, self.C, self.D = A, B, C, D
        self.n = A.shape[0]
        self.modal = False
        if self.n:
            lam, V = np.linalg.eig(A)
            if np.linalg.cond(V, 1) < MODAL_COND_MAX:
                self.modal = True
                self.lam, self.CV, self.ViB = lam, C @ V, np.linalg.solve(V, B)

    def __call__(self, w: np.ndarray) -> np.ndarray:
        """Shape ``(len(w), p, m)``."""
        w = np.atleast_1d(np.asarray(w, dtype=float))
        if self.n == 0:
            return np.broadcast_to(self.D.astype(complex), (len(w),) + self.D.shape).copy()
        if self.modal:
            r = 1.0 / (1j * w[:, None] - self.lam[None, :])
            return (self.CV[None, :, :] * r[:, None, :]) @ self.ViB + self.D
        M = 1j * w[:, None, None] * np.eye(self.n)[None] - self.A[None]
        X = np.linalg.solve(M, np.broadcast_to(self.B.astype(complex), (len(w),) + self.B.shape))
        return self.C @ X + self.D

    def peak(self, w: np.ndarray, iters: int = 30) -> tuple[float, float]:
        """Largest singular value over frequency ``(peak, w_peak)``: the grid ``w``, then a
        golden-section search between the neighbours of the best grid point."""
        return self.peaks(w, [slice(None)], iters)[0]

    def peaks(self, w: np.ndarray, rows: list[slice], iters: int = 30) -> list[tuple[float, float]]:
        """:meth:`peak` of each block of rows of ``G`` (e.g. ``T_ry`` and ``T_ru`` of one
        closed loop ``r -> [y; u]``), with one evaluation of the whole ``G`` on the grid."""
        grid = self(w)
        return [self._peak_of_rows(grid[:, r], w, r, iters) for r in rows]

    def _peak_of_rows(
        self, grid: np.ndarray, w: np.ndarray, rows: slice, iters: int
    ) -> tuple[float, float]:
        sig = np.linalg.norm(grid, ord=2, axis=(1, 2))
        k = int(np.argmax(sig))
        if k in (0, len(w) - 1):
            return float(sig[k]), float(w[k])
        lo, hi = math.log(w[k - 1]), math.log(w[k + 1])

        def f(x: float) -> float:
            return float(np.linalg.norm(self(np.array([math.exp(x)]))[0][rows], 2))

        best = max(*golden_section_max(f, lo, hi, iters), (float(sig[k]), math.log(w[k])))
        return best[0], math.exp(best[1])


def loop_at_a_time(L: np.ndarray) -> np.ndarray:
    """``L_i(jw)`` per channel (shape ``(p, len(w))``) from the loop's response ``L`` ``(len(w), p, p)``."""
    p = L.shape[1]
    S = np.linalg.inv(np.eye(p)[None] + L)
    return np.array([1.0 / S[:, i, i] - 1.0 for i in range(p)])


@dataclass(frozen=True)
class ChannelMargins:
    """Margins of one broken loop ``L_i``.

    Attributes:
        crossover_rad_s: first frequency where ``|L_i|`` falls through 1 (nan if never).
        gain_margin_db: at the first phase crossover (-180 deg) above 0; ``inf`` if none.
        phase_margin_deg: ``180 + angle L_i`` at the crossover.
        disk_alpha: symmetric disk margin ``alpha`` (0 when the loop is unstable).
        disk_gain_margin_db: ``20 log10 ((1 + alpha/2)/(1 - alpha/2))`` (``inf`` for alpha >= 2).
        disk_phase_margin_deg: ``2 atan(alpha/2)`` in degrees.
    """

    crossover_rad_s: float
    gain_margin_db: float
    phase_margin_deg: float
    disk_alpha: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float


def _first_crossing(values: np.ndarray) -> int | None:
    """Index ``k`` with ``values[k] >= 0 > values[k+1]`` (first sign change downwards)."""
    idx = np.nonzero((values[:-1] >= 0) & (values[1:] < 0))[0]
    return int(idx[0]) if idx.size else None


def channel_margins(Li: np.ndarray, w: np.ndarray) -> ChannelMargins:
    """Margins of one broken loop sampled at ``w`` (a fine log grid)."""
    mag = np.abs(Li)
    k = _first_crossing(np.log(mag))
    if k is None:
        wc, pm = math.nan, math.nan
    else:
        # log-linear interpolation of |L| = 1 between the two grid points
        l0, l1 = math.log(mag[k]), math.log(mag[k + 1])
        f = l0 / (l0 - l1)
        wc = float(math.exp(math.log(w[k]) + f * (math.log(w[k + 1]) - math.log(w[k]))))
        ph = np.unwrap(np.angle(Li))
        pm = float(180.0 + np.degrees(ph[k] + f * (ph[k + 1] - ph[k])))
        pm = (pm + 180.0) % 360.0 - 180.0
    # gain margin: where Im L crosses 0 with Re L < 0 (phase -180 mod 360)
    gm = math.inf
    s = np.sign(Li.imag)
    cross = np.nonzero((s[:-1] != s[1:]) & (Li.real[:-1] < 0))[0]
    if cross.size:
        j = int(cross[0])
        f = Li.imag[j] / (Li.imag[j] - Li.imag[j + 1])
        g = abs(Li.real[j] + f * (Li.real[j + 1] - Li.real[j]))
        gm = -20.0 * math.log10(g) if g > 0 else math.inf
    Si = 1.0 / (1.0 + Li)
    peak = float(np.max(np.abs(Si - 0.5)))
    alpha = 1.0 / peak if peak > 0 else math.inf
    if alpha >= 2.0:
        dgm = math.inf
    else:
        dgm = 20.0 * math.log10((1.0 + alpha / 2.0) / (1.0 - alpha / 2.0))
    dpm = math.degrees(2.0 * math.atan(alpha / 2.0))
    return ChannelMargins(wc, gm, pm, alpha, dgm, dpm)


def bandwidth_3db(mag: np.ndarray, w: np.ndarray) -> float:
    """First frequency where ``mag`` (a closed-loop gain, sampled at ``w``) falls below -3 dB."""
    level = 10.0 ** (-3.0 / 20.0)
    k = _first_crossing(np.log(mag / level))
    if k is None:
        return math.nan
    l0, l1 = math.log(mag[k] / level), math.log(mag[k + 1] / level)
    f = l0 / (l0 - l1)
    return float(math.exp(math.log(w[k]) + f * (math.log(w[k + 1]) - math.log(w[k]))))
