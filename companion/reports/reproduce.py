"""The paper's H-infinity table, computed from the models (no paper number is copied).

:func:`reproduce_example` designs one example and returns its measured figures
next to the paper's reference numbers, in the JSON layout of ``ffb design
reproduce --json``.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from companion.design.analysis import LoopNorms, loop_norms
from companion.design.claims import RetuneResult
from companion.design.ffb import FfFbController, ffb_controller
from companion.design.loopshaping import LoopShapingDesign, loopshape
from companion.vehicles.paper_examples import Example


def design_example(
    ex: Example, gamma_factor: float = 1.0
) -> tuple[LoopShapingDesign, FfFbController, FfFbController]:
    """``(design, Ff/Fb controller, feedback-only controller)`` of one example."""
    design = loopshape(ex.plant, ex.W1, ex.W2, gamma_factor=gamma_factor)
    return design, ffb_controller(design), ffb_controller(design, mode="fb")


def _norm_block(shaped: LoopNorms, physical: LoopNorms) -> dict[str, dict[str, float]]:
    return {
        "T_ry_db": {"shaped": shaped.T_ry_db, "physical": physical.T_ry_db},
        "T_ru_db": {"shaped": shaped.T_ru_db, "physical": physical.T_ru_db},
        "peak_rad_s": {
            "T_ry_shaped": shaped.T_ry_peak_rad_s,
            "T_ru_shaped": shaped.T_ru_peak_rad_s,
            "T_ry_physical": physical.T_ry_peak_rad_s,
            "T_ru_physical": physical.T_ru_peak_rad_s,
        },
    }


def reproduce_example(ex: Example, gamma_factor: float = 1.0) -> dict[str, Any]:
    """Measured ``gamma_min``, ``b_max`` and the Ff/Fb and Fb-only norms of ``ex``."""
    design, ffb, fb = design_example(ex, gamma_factor)
    return {
        "gamma_min": design.gamma_min,
        "gamma": design.gamma,
        "b_max": design.b_max,
        "optimal_controller": design.optimal,
        "controller_order": design._K.nstates,
        "F": ffb.F.tolist(),
        "ffb": _norm_block(loop_norms(ffb, "shaped"), loop_norms(ffb, "physical")),
        "fb": _norm_block(loop_norms(fb, "shaped"), loop_norms(fb, "physical")),
        "paper": {"ffb": list(ex.paper_ffb), "fb": list(ex.paper_fb), "b_max": ex.paper_b_max},
    }


def claims_block(result: RetuneResult) -> dict[str, Any]:
    """The ``claims`` entry of the JSON."""
    at_lowest = 100.0 * (1.0 - result.best_bandwidth_rad_s / result.ffb_bandwidth_rad_s)
    return {
        "retune_bandwidth_loss_pct": result.loss_pct,
        # When no design meets 0 dB (loss undefined): the same figure for the
        # lowest-peak design found (negative: wider than Ff/Fb).
        "retune_bandwidth_loss_pct_at_lowest_peak": None if result.feasible else at_lowest,
        "retune_search": asdict(result),
    }
