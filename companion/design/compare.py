"""Ff/Fb, feedback-only and standard 2-DOF loop shaping side by side (``ffb design compare``).

All three designs use the same shaped plant and weights. The 2-DOF design's
reference model is the Ff/Fb nominal response ``T_ref = N_s F`` (shaped
coordinates; physical ``W2^-1 N_s F W2``), so that both aim at the same
response. Figures per design: H-infinity peaks of ``T_ry`` and ``T_ru`` (dB,
shaped and physical), the model-matching error ``||T_ry - T_ref||_inf``, the
robust stability margin ``b(Ps, K_feedback)``, the controller order, and the
unit-step overshoot and actuator peak (physical, worst channel).

The nu-gap rows compare the shaped plant with the shaped plant under the
paper's uncertainty sample ``P Delta^2`` (docs/method.md section 4): a design
with ``b(Ps, K) > delta_nu`` is guaranteed to stay stable under it.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import control as ct
import numpy as np

from companion.design._blas import one_blas_thread
from companion.design._matrices import Matrices, series, static, vstack
from companion.design.analysis import ClosedLoop, loop_norms, split_closed_loop
from companion.design.ffb import ffb_controller
from companion.design.loopshaping import loopshape, shape_plant
from companion.design.margins import stability_margin
from companion.design.norms import hinf_norm_matrices
from companion.design.nugap import nugap
from companion.design.overshoot import step_overshoot_pct
from companion.design.twodof import loopshape_2dof
from companion.design.validate import as_matrices

#: The paper's uncertainty samples ``Delta^2`` on every plant input (docs/method.md section 4).
PAPER_DELTA2: dict[str, ct.TransferFunction] = {
    "trirotor": ct.tf([1.0, 3.504, 3.07], [1.0, 1.1919, 0.9206]),
    "quadrotor": ct.tf([1.0, 1.721], [1.0, 0.9058]) ** 2,
}

DEFAULT_RHOS = (0.5, 1.0, 2.0, 4.0)


class _Loop(ClosedLoop, Protocol):
    def controller_shaped_matrices(self) -> Matrices: ...


def difference(a: Matrices, b: Matrices) -> Matrices:
    """``a - b`` (same input and output sizes)."""
    p = a.noutputs
    return series(static(np.hstack([np.eye(p), -np.eye(p)])), vstack(a, b))


def step_figures(cl: Matrices, p: int, t_end: float, n: int = 2000) -> tuple[float, float]:
    """``(worst overshoot %, worst actuator peak)`` per unit step on each reference channel.

    ``cl`` maps ``r (p) -> [y (p); u]``; overshoot of ``y_j`` over its final value for a step
    on ``r_j`` (:func:`~companion.design.overshoot.step_overshoot_pct`); actuator peak
    ``max_i,t |u_i|``.
    """
    t = np.linspace(0.0, t_end, n)
    resp = ct.step_response(cl.to_statespace(), t)
    y = np.asarray(resp.outputs).reshape(cl.noutputs, cl.ninputs, n)
    overshoot, peak = 0.0, 0.0
    for j in range(p):
        final = float(y[j, j, -1])
        if abs(final) > 1e-9:
            overshoot = max(overshoot, step_overshoot_pct(y[j, j], final))
        peak = max(peak, float(np.max(np.abs(y[p:, j]))))
    return overshoot, peak


def settle_time(cl: Matrices) -> float:
    """Simulation length for step responses: 8 time constants of the slowest pole, 5-60 s."""
    poles = np.linalg.eigvals(cl.A)
    slow = float(np.min(-poles.real)) if poles.size else 1.0
    return float(min(60.0, max(5.0, 8.0 / max(slow, 1e-3))))


def _figures(
    loop: _Loop, Ps: Matrices, K_fb: ct.StateSpace, refs: dict[str, Matrices], t_end: float
) -> dict[str, Any]:
    p = loop.noutputs
    shaped, physical = loop_norms(loop, "shaped"), loop_norms(loop, "physical")
    out: dict[str, Any] = {
        "T_ry_db": {"shaped": shaped.T_ry_db, "physical": physical.T_ry_db},
        "T_ru_db": {"shaped": shaped.T_ru_db, "physical": physical.T_ru_db},
    }
    errors = {}
    for co in ("shaped", "physical"):
        T_ry, _ = split_closed_loop(loop.closed_loop_matrices(co), p)
        errors[co] = hinf_norm_matrices(difference(T_ry, refs[co]))[0]
    out["model_matching_error"] = errors
    cl = loop.closed_loop_matrices("physical")
    poles = np.linalg.eigvals(cl.A)
    out["closed_loop_max_real_pole"] = float(np.max(poles.real)) if poles.size else -math.inf
    out["stable"] = bool(np.all(poles.real < 0))
    out["stability_margin"] = stability_margin(Ps.to_statespace(), K_fb)
    out["controller_order"] = loop.controller_shaped_matrices().nstates
    overshoot, peak = step_figures(cl, p, t_end)
    out["step_overshoot_pct"] = overshoot
    out["step_actuator_peak"] = peak
    return out


@one_blas_thread
def compare_example(ex: Any, rhos: tuple[float, ...] = DEFAULT_RHOS) -> dict[str, Any]:
    """Ff/Fb, feedback-only and 2-DOF loop shaping (each ``rho``) for one paper example."""
    design = loopshape(ex.plant, ex.W1, ex.W2)
    ffb = ffb_controller(design)
    fb = ffb_controller(design, mode="fb")
    Ps = design._Ps
    refs = {
        "shaped": series(design.factors.N, static(ffb.F)),
        "physical": ffb.nominal_response_matrices(),
    }
    t_end = settle_time(ffb.closed_loop_matrices("physical"))
    designs: dict[str, Any] = {
        "ffb": _figures(ffb, Ps, design.K, refs, t_end),
        "fb": _figures(fb, Ps, design.K, refs, t_end),
    }
    for rho in rhos:
        two = loopshape_2dof(ex.plant, ex.W1, ex.W2, rho=rho)
        entry = _figures(two, Ps, two.K_feedback, refs, t_end)
        entry["rho"] = rho
        entry["gamma"] = two.gamma
        entry["model_matching_bound"] = two.gamma / rho**2
        designs[f"2dof_rho_{rho:g}"] = entry
    result: dict[str, Any] = {
        "gamma_min": design.gamma_min,
        "b_max": design.b_max,
        "step_t_end_s": t_end,
        "designs": designs,
    }
    if ex.name in PAPER_DELTA2:
        result["nugap"] = nugap_to_uncertainty(ex, PAPER_DELTA2[ex.name])
    return result


@one_blas_thread
def nugap_to_uncertainty(ex: Any, delta2: ct.TransferFunction) -> dict[str, float]:
    """``delta_nu(Ps, W2 P Delta^2 W1)`` with ``Delta^2`` on every plant input, and ``b_max``."""
    design = loopshape(ex.plant, ex.W1, ex.W2)
    m = design._P.ninputs
    D = as_matrices(ct.append(*([ct.ss(delta2)] * m)) if m > 1 else ct.ss(delta2), "Delta^2")
    perturbed = shape_plant(series(design._P, D), design._W1, design._W2)
    value, w = nugap(design.Ps, perturbed.to_statespace())
    return {"delta_nu": value, "frequency_rad_s": w, "b_max": design.b_max}
