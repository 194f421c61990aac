"""Test of the paper's claim that retuning the feedback-only loop to remove its
overshoot costs at least 25 % of the bandwidth (tri-rotor).

The tri-rotor design is six identical decoupled channels (``P = I6/s^3``,
``W1 = w1(s) I6``), so one channel ``1/s^3`` with the scalar weight decides it:
the MIMO Riccati solutions, controller and closed loops are block diagonal
copies of the SISO ones (checked in the tests). The family searched keeps the
paper's weight structure, ``w1(s) = k (s + z)^2 / (s + p)^2`` (the paper's is
``k = 105, z = 0.6, p = 8``), over gain, double zero and double pole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.optimize as so

from companion.design._blas import one_blas_thread
from companion.design._matrices import freqresp
from companion.design.analysis import bandwidth, split_closed_loop
from companion.design.ffb import ffb_controller
from companion.design.loopshaping import loopshape
from companion.design.norms import hinf_norm_matrices

_GRID = np.logspace(-2, 3, 300)


@dataclass(frozen=True)
class RetuneResult:
    """Outcome of the retuning search.

    Attributes:
        ffb_bandwidth_rad_s: -3 dB bandwidth of the Ff/Fb tracking loop (paper's weight).
        fb_bandwidth_rad_s: -3 dB bandwidth of the paper's feedback-only loop.
        fb_peak_db: tracking peak of the paper's feedback-only loop.
        best_weight: ``(k, z, p)`` of the widest-bandwidth feedback-only design with
            tracking peak <= ``peak_limit_db`` (or of the lowest peak found, if none).
        best_bandwidth_rad_s, best_peak_db: that design's bandwidth and peak.
        best_T_ru_db: that design's peak actuator excitation (physical ``nu``), dB.
        fb_T_ru_db: the paper's feedback-only design's, dB.
        feasible: whether any design of the family met the peak limit.
        loss_pct: ``100 (1 - best_bandwidth / ffb_bandwidth)``; ``None`` if not feasible.
        designs_evaluated: number of loop-shaping designs computed.
    """

    ffb_bandwidth_rad_s: float
    fb_bandwidth_rad_s: float
    fb_peak_db: float
    best_weight: tuple[float, float, float]
    best_bandwidth_rad_s: float
    best_peak_db: float
    best_T_ru_db: float
    fb_T_ru_db: float
    feasible: bool
    loss_pct: float | None
    designs_evaluated: int


def weight(k: float, z: float, p: float) -> ct.TransferFunction:
    """``k (s + z)^2 / (s + p)^2``."""
    return ct.tf([k, 2 * k * z, k * z * z], [1.0, 2 * p, p * p])


def _fb_loop(k: float, z: float, p: float, with_input: bool = False):
    plant = ct.ss(ct.tf([1.0], [1.0, 0.0, 0.0, 0.0]))
    design = loopshape(plant, ct.ss(weight(k, z, p)))
    T_ry, T_ru = split_closed_loop(
        ffb_controller(design, mode="fb").closed_loop_matrices("physical"), 1
    )
    return (design, T_ry, T_ru) if with_input else (design, T_ry)


def _screen(k: float, z: float, p: float) -> tuple[float, float]:
    """``(peak dB, bandwidth)``: exact peak, bandwidth from a frequency grid (search only)."""
    try:
        _, T_ry = _fb_loop(k, z, p)
    except (ValueError, np.linalg.LinAlgError):
        return math.inf, 0.0
    mag = np.abs(freqresp(T_ry, _GRID)[:, 0, 0])
    peak = 20 * math.log10(hinf_norm_matrices(T_ry, rtol=1e-8, method="hamiltonian")[0])
    below = np.nonzero(mag < 10 ** (-3 / 20))[0]
    bw = float(_GRID[below[0]]) if below.size else math.inf
    return peak, bw


@one_blas_thread
def search_retune(peak_limit_db: float = 0.0, seed_grid: int = 7, progress=None) -> RetuneResult:
    """Search ``(k, z, p)`` for the widest-bandwidth feedback-only design with peak <= limit.

    A log grid over ``k in [1, 1e4]``, ``z in [0.01, 10]``, ``p/z in [1.5, 300]``
    screens the family; the best candidates are refined with Nelder-Mead on
    the log parameters; the final design's peak and bandwidth are computed
    exactly (Hamiltonian H-infinity norm, bisection for the -3 dB point).
    ``progress(i, n)``, if given, is called during the grid phase.
    """
    ex_k, ex_z, ex_p = 105.0, 0.6, 8.0
    plant = ct.ss(ct.tf([1.0], [1.0, 0.0, 0.0, 0.0]))
    paper = loopshape(plant, ct.ss(weight(ex_k, ex_z, ex_p)))
    ffb_T, _ = split_closed_loop(ffb_controller(paper).closed_loop_matrices("physical"), 1)
    _, fb_T, fb_U = _fb_loop(ex_k, ex_z, ex_p, with_input=True)
    ffb_bw = bandwidth(ffb_T)
    fb_bw = bandwidth(fb_T)
    fb_peak = 20 * math.log10(hinf_norm_matrices(fb_T, method="hamiltonian")[0])

    ks = np.logspace(0, 4, seed_grid + 4)
    zs = np.logspace(-2, 1, seed_grid)
    ratios = np.logspace(math.log10(1.5), math.log10(300), seed_grid)
    evaluated = 0
    rows = []
    total = len(ks) * len(zs) * len(ratios)
    for k in ks:
        for z in zs:
            for r in ratios:
                peak, bw = _screen(k, z, z * r)
                evaluated += 1
                rows.append((peak, bw, k, z, z * r))
                if progress is not None:
                    progress(evaluated, total)
    feasible_rows = [row for row in rows if row[0] <= peak_limit_db + 1e-6]

    def objective(x: np.ndarray) -> float:
        nonlocal evaluated
        k, z, p = np.exp(x)
        peak, bw = _screen(k, z, p)
        evaluated += 1
        if not math.isfinite(peak):
            return 1e6
        penalty = max(0.0, peak - peak_limit_db) * 1e3
        return -math.log(max(bw, 1e-9)) + penalty

    if feasible_rows:
        starts = sorted(feasible_rows, key=lambda row: -row[1])[:3]
        best = None
        for row in starts:
            res = so.minimize(
                objective,
                np.log(row[2:]),
                method="Nelder-Mead",
                options={"xatol": 1e-3, "fatol": 1e-4, "maxiter": 150},
            )
            k, z, p = np.exp(res.x)
            peak, bw = _screen(k, z, p)
            if peak <= peak_limit_db + 1e-6 and (best is None or bw > best[1]):
                best = (peak, bw, k, z, p)
        if best is None:
            best = max(feasible_rows, key=lambda row: row[1])
    else:
        # No design meets the limit: find the family's lowest tracking peak.
        def peak_of(x: np.ndarray) -> float:
            nonlocal evaluated
            evaluated += 1
            peak, _ = _screen(*np.exp(x))
            return peak if math.isfinite(peak) else 1e6

        start = min(rows, key=lambda row: row[0])
        res = so.minimize(
            peak_of,
            np.log(start[2:]),
            method="Nelder-Mead",
            options={"xatol": 1e-3, "fatol": 1e-5, "maxiter": 120},
        )
        k, z, p = np.exp(res.x)
        peak, bw = _screen(k, z, p)
        best = (peak, bw, k, z, p) if peak < start[0] else start
    _, _, k, z, p = best
    _, T_best, U_best = _fb_loop(k, z, p, with_input=True)
    best_peak = 20 * math.log10(hinf_norm_matrices(T_best, method="hamiltonian")[0])
    best_bw = bandwidth(T_best)
    feasible = best_peak <= peak_limit_db + 1e-6
    loss = 100.0 * (1.0 - best_bw / ffb_bw) if feasible else None
    return RetuneResult(
        ffb_bandwidth_rad_s=ffb_bw,
        fb_bandwidth_rad_s=fb_bw,
        fb_peak_db=fb_peak,
        best_weight=(float(k), float(z), float(p)),
        best_bandwidth_rad_s=best_bw,
        best_peak_db=best_peak,
        best_T_ru_db=20 * math.log10(hinf_norm_matrices(U_best, method="hamiltonian")[0]),
        fb_T_ru_db=20 * math.log10(hinf_norm_matrices(fb_U, method="hamiltonian")[0]),
        feasible=feasible,
        loss_pct=loss,
        designs_evaluated=evaluated,
    )
