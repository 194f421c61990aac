"""Closed-loop figures of merit: H-infinity norms of T_ry and T_ru, bandwidth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, freqresp
from companion.design.norms import hinf_norm_matrices


def db(value: float) -> float:
    """``20 log10(value)``; ``inf`` stays ``inf``."""
    return (
        20.0 * math.log10(value)
        if value > 0 and math.isfinite(value)
        else (math.inf if value > 0 else -math.inf)
    )


@dataclass(frozen=True)
class LoopNorms:
    """``20 log10 ||.||_inf`` (dB) of ``T_ry`` and ``T_ru`` with their peak frequencies (rad/s)."""

    T_ry_db: float
    T_ru_db: float
    T_ry_peak_rad_s: float
    T_ru_peak_rad_s: float


def split_closed_loop(cl: Matrices, p: int) -> tuple[Matrices, Matrices]:
    """``(T_ry, T_ru)`` rows of a closed loop ``r -> [y; u]`` with ``p`` outputs."""
    return Matrices(cl.A, cl.B, cl.C[:p], cl.D[:p]), Matrices(cl.A, cl.B, cl.C[p:], cl.D[p:])


class ClosedLoop(Protocol):
    """A two-degree-of-freedom design whose exact closed loop ``r -> [y; u]`` is known."""

    @property
    def noutputs(self) -> int: ...

    def closed_loop_matrices(
        self, coordinates: Literal["shaped", "physical"] = "physical"
    ) -> Matrices: ...


@one_blas_thread
def loop_norms(ctrl: ClosedLoop, coordinates: Literal["shaped", "physical"]) -> LoopNorms:
    """H-infinity norms of the exact closed loop of ``ctrl`` in ``"shaped"`` or ``"physical"`` coordinates."""
    T_ry, T_ru = split_closed_loop(ctrl.closed_loop_matrices(coordinates), ctrl.noutputs)
    ry, wy = hinf_norm_matrices(T_ry)
    ru, wu = hinf_norm_matrices(T_ru)
    return LoopNorms(db(ry), db(ru), wy, wu)


def bandwidth(sys: Matrices, level_db: float = -3.0, w_max: float = 1e4) -> float:
    """Lowest frequency (rad/s) where ``sigma_max(G(jw))`` falls below ``level_db`` dB (absolute).

    Found by a log grid and bisection; ``inf`` if it never falls below up to ``w_max``.
    """
    level = 10.0 ** (level_db / 20.0)
    grid = np.logspace(-4, math.log10(w_max), 400)
    sig = np.array([np.linalg.norm(g, 2) for g in freqresp(sys, grid)])
    below = np.nonzero(sig < level)[0]
    if below.size == 0:
        return math.inf
    k = int(below[0])
    if k == 0:
        return float(grid[0])
    lo, hi = grid[k - 1], grid[k]
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if np.linalg.norm(freqresp(sys, np.array([mid]))[0], 2) < level:
            hi = mid
        else:
            lo = mid
    return float(math.sqrt(lo * hi))
