"""Design for any vehicle: weights from a specification, synthesis, and what to check (pure math).

Weights from a specification (in the spirit of MATLAB's ``loopsyn`` with a
target loop shape). Both families' design plants are ``P = G0 / s^n`` (the
feedback-linearised tri-rotor ``I6/s^3``, the trainer's Eq. 32 ``B/s^2``). For a
requested crossover ``wc`` the weights are

    W2 = diag(g_max / g_i)          (g_i = |row i of G0|: equal loop gain per output)
    W1 = k w(s) I,   w(s) = ((s + a wc) / (s + b wc))^(n-1)

and with integral action a factor ``(s + c wc)/s`` on every input channel of
``W1`` (square plants) or on every output channel of ``W2`` (the trainer: 3
outputs, 4 inputs; an input integrator along the null space of ``G0`` would be
invisible at the output),

so the shaped loop ``W2 P W1`` falls at ``-20 n`` dB/decade below ``a wc`` (one
decade steeper with integral action below ``c wc``), at -20 dB/decade through
crossover, and at ``-20 n`` dB/decade again above ``b wc`` (``a = 1/4``,
``b = 5``, ``c = 1/10``). The gain ``k`` first puts the shaped loop's crossover
at ``wc``; the loop-shaping controller then moves the loop's crossover a
little, so ``k`` is corrected once from the measured loop-at-a-time crossovers
(per channel for square plants). A specification the vehicle cannot meet
(reference steps the actuators cannot follow at that bandwidth, a margin below
what the loop shape gives) is refused with :class:`InfeasibleSpec`, naming
the binding constraint and the nearest feasible value.

Frequencies in rad/s, gains in dB, references in the channels' units (rad, m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.design import loopshape
from companion.design._matrices import Matrices, series
from companion.design.analysis import split_closed_loop
from companion.design.discretise import zero_order_hold
from companion.design.ffb import FfFbController, ffb_controller
from companion.design.loopshaping import LoopShapingDesign
from companion.design.margins_loop import (
    FrequencyResponse,
    bandwidth_3db,
    channel_margins,
    loop_at_a_time,
)
from companion.design.overshoot import step_overshoot_pct
from companion.design.realisation import diagonal
from companion.vehicles.profile import VehicleProfile

#: Template corners relative to the crossover: zeros at ``a wc``, poles at ``b wc``, PI corner ``c wc``.
TEMPLATE_A, TEMPLATE_B, INTEGRAL_C = 0.25, 5.0, 0.1
#: Relative crossover error accepted after the gain correction.
CROSSOVER_TOL = 0.15


class InfeasibleSpec(ValueError):
    """A specification the vehicle cannot meet (the message names the binding constraint)."""


@dataclass(frozen=True)
class Spec:
    """A design specification.

    Attributes:
        bandwidth_rad_s: target loop crossover, one value or one per output channel (rad/s).
        integral: add integral action (a weight pole at s = 0) below ``INTEGRAL_C * wc``.
        max_step: largest reference step (channel units: rad or m) each channel must follow
            without saturating an actuator, one value or one per channel; ``None`` for none.
        min_margin: smallest acceptable robust stability margin ``b_max``, or ``None``.
    """

    bandwidth_rad_s: tuple[float, ...]
    integral: bool = False
    max_step: tuple[float, ...] | None = None
    min_margin: float | None = None

    def __post_init__(self) -> None:
        if not self.bandwidth_rad_s or not all(
            math.isfinite(b) and b > 0 for b in self.bandwidth_rad_s
        ):
            raise ValueError(f"bandwidth must be positive rad/s values, got {self.bandwidth_rad_s}")
        if self.max_step is not None and not (
            self.max_step and all(math.isfinite(v) and v > 0 for v in self.max_step)
        ):
            raise ValueError(f"max step must be positive, got {self.max_step}")
        if self.min_margin is not None and not 0 < self.min_margin < 1:
            raise ValueError(f"min margin must be in (0, 1), got {self.min_margin}")


@dataclass(frozen=True)
class Synthesis:
    """A design for one vehicle: the loop-shaping design and both controllers."""

    profile: VehicleProfile
    design: LoopShapingDesign
    ffb: FfFbController
    fb: FfFbController
    gamma_factor: float
    weights_kind: str
    spec: Spec | None = None
    weights_note: dict[str, Any] = field(default_factory=dict)


def plant_form(P: Matrices) -> tuple[int, np.ndarray]:
    """``(n, G0)`` with ``P = G0 / s^n`` (every channel an ``n``-fold integrator).

    Raises:
        ValueError: the plant is not of this form.
    """
    A, B, C, D = P
    if np.any(D != 0):
        raise ValueError("weights from a specification need a strictly proper plant G0/s^n")
    M = B
    for n in range(1, A.shape[0] + 1):
        G0 = C @ M
        if np.any(np.abs(G0) > 1e-12):
            if np.any(np.abs(np.linalg.matrix_power(A, A.shape[0])) > 1e-9):
                break
            return n, G0
        M = A @ M
    raise ValueError("weights from a specification need a plant of the form G0/s^n")


def _shape(wc: float, n: int, integral: bool) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of the unit-gain template ``w(s)`` at crossover ``wc``."""
    num, den = np.array([1.0]), np.array([1.0])
    for _ in range(n - 1):
        num = np.polymul(num, [1.0, TEMPLATE_A * wc])
        den = np.polymul(den, [1.0, TEMPLATE_B * wc])
    if integral:
        num = np.polymul(num, [1.0, INTEGRAL_C * wc])
        den = np.polymul(den, [1.0, 0.0])
    return num, den


def _synth(profile: VehicleProfile, W1: Any, W2: Any, gamma_factor: float) -> LoopShapingDesign:
    return loopshape(profile.design_plant_matrices(), W1, W2, gamma_factor=gamma_factor)


def synthesize(
    profile: VehicleProfile,
    W1: Any,
    W2: Any,
    gamma_factor: float = 1.0,
    weights_kind: str = "given",
    spec: Spec | None = None,
    weights_note: dict[str, Any] | None = None,
) -> Synthesis:
    """Loop-shaping design on the vehicle's design plant and its Ff/Fb and feedback-only controllers."""
    d = _synth(profile, W1, W2, gamma_factor)
    return Synthesis(
        profile,
        d,
        ffb_controller(d),
        ffb_controller(d, mode="fb"),
        gamma_factor,
        weights_kind,
        spec,
        weights_note or {},
    )


def frequency_grid(design: LoopShapingDesign, points: int = 300) -> np.ndarray:
    """A log grid spanning three decades either side of the shaped loop's poles and zeros."""
    A = design._Ps.A
    ev = np.abs(np.linalg.eigvals(A)) if A.size else np.array([1.0])
    ev = ev[ev > 1e-9]
    lo = float(np.min(ev)) if ev.size else 1.0
    hi = float(np.max(ev)) if ev.size else 1.0
    return np.logspace(math.log10(lo) - 3, math.log10(hi) + 3, points)


def loop_margins(syn: Synthesis, w: np.ndarray) -> tuple[list, np.ndarray]:
    """Per-channel loop-at-a-time margins of the physical loop ``P K`` and ``T = I - S``."""
    d = syn.design
    L = np.einsum(
        "wij,wjk->wik",
        FrequencyResponse(d._P)(w),
        FrequencyResponse(series(d._W1, series(d._K, d._W2)))(w),
    )
    Li = loop_at_a_time(L)
    p = L.shape[1]
    T = np.eye(p)[None] - np.linalg.inv(np.eye(p)[None] + L)
    return [channel_margins(li, w) for li in Li], T


def crossovers(syn: Synthesis, w: np.ndarray | None = None) -> np.ndarray:
    """Loop-at-a-time crossover per output channel, rad/s."""
    w = frequency_grid(syn.design) if w is None else w
    return np.array([m.crossover_rad_s for m in loop_margins(syn, w)[0]])


def step_peaks(ctrl: FfFbController, profile: VehicleProfile) -> tuple[np.ndarray, np.ndarray]:
    """Unit reference steps on each channel of the nominal linear loop.

    Returns ``(overshoot_pct[p], actuator_peak[m, p])``: the overshoot of each
    channel's own output over the unit reference
    (:func:`~companion.design.overshoot.step_overshoot_pct`), and the largest
    actuator setpoint deviation from trim (physical units per unit step) per
    actuator and stepped channel.
    """
    cl = ctrl.closed_loop_matrices("physical")
    T_ry, T_ru = split_closed_loop(cl, ctrl.noutputs)
    A, B = cl.A, cl.B
    p = ctrl.noutputs
    slow = np.abs(np.linalg.eigvals(A))
    slow = slow[slow > 1e-9]
    w_lo = float(np.min(slow)) if slow.size else 1.0
    w_hi = float(np.max(slow)) if slow.size else 1.0
    horizon = 12.0 / w_lo
    steps = int(min(2000, max(400, horizon * w_hi / 2.0)))
    dt = horizon / steps
    n = A.shape[0]
    Ad, Bd = zero_order_hold(A, B, dt)
    # states after each sample, X[k] (n x p, one column per stepped channel)
    X = np.empty((steps, n, p))
    x = np.zeros((n, p))
    for k in range(steps):
        x = Ad @ x + Bd
        X[k] = x
    to_act = profile.input_to_actuators()
    Cu, Du = to_act @ T_ru.C, to_act @ T_ru.D
    Cy, dy = T_ry.C, np.diag(T_ry.D)
    # channel j's own output after a unit step on channel j: row j of C times column j of X
    y = np.einsum("jn,knj->kj", Cy, X) + dy
    u_peak = np.max(np.abs(Cu @ X + Du), axis=0)
    return np.array([step_overshoot_pct(y[:, j], 1.0) for j in range(p)]), u_peak


def headroom(profile: VehicleProfile) -> np.ndarray:
    """Per actuator: the smaller distance from trim to a limit (physical units)."""
    return np.minimum(profile.upper - profile.trim, profile.trim - profile.lower)


def largest_steps(u_peak: np.ndarray, profile: VehicleProfile) -> tuple[np.ndarray, list[str]]:
    """Largest reference step per channel without saturation, and the binding actuator."""
    room = headroom(profile)[:, None]
    ratio = np.where(u_peak > 0, room / np.where(u_peak > 0, u_peak, 1.0), np.inf)
    k = np.argmin(ratio, axis=0)
    return ratio[k, np.arange(ratio.shape[1])], [profile.actuator_names[i] for i in k]


def _spec_design(
    profile: VehicleProfile, spec: Spec, wc: np.ndarray, gamma_factor: float
) -> tuple[Synthesis, np.ndarray]:
    """Weights for crossovers ``wc`` (one per channel), calibrated; ``(synthesis, crossovers)``."""
    n, G0 = plant_form(profile.design_plant_matrices())
    p, m = G0.shape
    g = np.linalg.norm(G0, axis=1)
    W2 = np.diag(g.max() / g)
    square = p == m
    if not square and np.ptp(wc) > 0:
        raise InfeasibleSpec(
            f"one bandwidth per channel needs a square design plant; {profile.name}'s has "
            f"{p} outputs and {m} inputs: give one --bandwidth"
        )
    wcs = wc if square else np.full(m, wc[0])
    # integral action on the inputs for square plants; on the outputs otherwise (an input
    # integrator along the null space of G0 would be invisible at the output)
    shapes = [_shape(float(x), n, spec.integral and square) for x in wcs]
    W2_sys: Any = W2
    if spec.integral and not square:
        pi_num, pi_den = np.array([1.0, INTEGRAL_C * wc[0]]), np.array([1.0, 0.0])
        W2_sys = diagonal([(gi * pi_num, pi_den) for gi in np.diag(W2)])
    # |W2 P W1 (j wc)| = 1 per channel with the shaped loop's gain g_max / wc^n
    pi_gain = abs(1.0 + INTEGRAL_C / 1j) if spec.integral and not square else 1.0
    gains = np.array(
        [
            x**n / (g.max() * pi_gain * abs(np.polyval(num, 1j * x) / np.polyval(den, 1j * x)))
            for x, (num, den) in zip(wcs, shapes)
        ]
    )
    note = {
        "template": f"k ((s + {TEMPLATE_A} wc)/(s + {TEMPLATE_B} wc))^{n - 1}"
        + (f" (s + {INTEGRAL_C} wc)/s" if spec.integral and square else ""),
        "W2_integral": bool(spec.integral and not square),
        "plant_integrators": n,
        "W2_diag": np.diag(W2).tolist(),
    }
    syn = None
    measured = np.full(p, np.nan)
    for attempt in range(2):
        W1 = diagonal([(k * num, den) for k, (num, den) in zip(gains, shapes)])
        try:
            syn = synthesize(profile, W1, W2_sys, gamma_factor, "spec", spec, note)
        except ValueError as exc:
            if spec.integral:
                raise InfeasibleSpec(
                    f"--integral puts a weight pole at s = 0, which this loop-shaping synthesis "
                    f"refuses: {exc}"
                ) from None
            raise
        measured = crossovers(syn)
        if attempt == 0:
            ratio = wc / measured
            gains = gains * (ratio if square else float(np.exp(np.mean(np.log(ratio)))))
    note["W1_gain"] = gains.tolist()
    assert syn is not None
    return syn, measured


def design_from_spec(profile: VehicleProfile, spec: Spec, gamma_factor: float = 1.0) -> Synthesis:
    """Choose the weights from ``spec``, synthesise, and check the specification.

    Raises:
        InfeasibleSpec: the crossover is not reached within 15 %, an actuator cannot follow
            ``max_step`` at this bandwidth (with the nearest feasible bandwidth and step),
            or ``b_max`` is below ``min_margin``.
    """
    p = len(profile.channels)
    bw = np.asarray(spec.bandwidth_rad_s, dtype=float)
    if bw.size == 1:
        bw = np.full(p, bw[0])
    if bw.size != p:
        raise InfeasibleSpec(
            f"--bandwidth needs 1 or {p} values ({', '.join(profile.channels)}), got {bw.size}"
        )
    syn, measured = _spec_design(profile, spec, bw, gamma_factor)
    err = np.abs(measured / bw - 1.0)
    if not np.all(err <= CROSSOVER_TOL):
        i = int(np.nanargmax(err))
        raise InfeasibleSpec(
            f"crossover of {profile.channels[i]} is {measured[i]:.3g} rad/s for a request of "
            f"{bw[i]:.3g} rad/s (more than {100 * CROSSOVER_TOL:.0f} % off): the loop shape "
            f"cannot place it; nearest feasible bandwidth {measured[i]:.3g} rad/s"
        )
    if spec.min_margin is not None and syn.design.b_max < spec.min_margin:
        raise InfeasibleSpec(
            f"robust stability margin b_max = {syn.design.b_max:.4f} is below the requested "
            f"{spec.min_margin:.4f}: this loop shape on this plant permits at most "
            f"{syn.design.b_max:.4f}"
        )
    if spec.max_step is not None:
        want = np.asarray(spec.max_step, dtype=float)
        if want.size == 1:
            want = np.full(p, want[0])
        if want.size != p:
            raise InfeasibleSpec(f"--max-step needs 1 or {p} values, got {want.size}")
        _, u_peak = step_peaks(syn.ffb, profile)
        steps, binding = largest_steps(u_peak, profile)
        j = int(np.argmin(steps / want))
        if steps[j] < want[j]:
            n = plant_form(profile.design_plant_matrices())[0]
            # actuator peaks scale as wc^n on these plants: the bandwidth at which the step fits
            scale = (steps[j] / want[j]) ** (1.0 / n)
            unit = profile.channel_units[j]
            raise InfeasibleSpec(
                f"a {want[j]:g} {unit} step on {profile.channels[j]} saturates "
                f"{binding[j]} at {bw[j]:.3g} rad/s (largest step without saturation "
                f"{steps[j]:.3g} {unit}): nearest feasible bandwidth about "
                f"{bw[j] * scale:.3g} rad/s, or a step of at most {steps[j]:.3g} {unit}"
            )
    return syn


def _db(x: float) -> float:
    return 20.0 * math.log10(x) if x > 0 else -math.inf


def _norm_peaks(ctrl: FfFbController, w: np.ndarray) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {"T_ry_db": {}, "T_ru_db": {}}
    p = ctrl.noutputs
    for coords in ("shaped", "physical"):
        # the closed loop r -> [y; u]: T_ry its first p rows, T_ru the others
        cl = FrequencyResponse(ctrl.closed_loop_matrices(coords))
        (ry, _), (ru, _) = cl.peaks(w, [slice(0, p), slice(p, None)])
        out["T_ry_db"][coords] = _db(ry)
        out["T_ru_db"][coords] = _db(ru)
    return out


def report(syn: Synthesis) -> dict[str, Any]:
    """What an engineer checks before flying, as a JSON-ready dict (see ``ffb design synthesize``)."""
    prof, d = syn.profile, syn.design
    w = frequency_grid(d)
    margins, T = loop_margins(syn, w)
    N = FrequencyResponse(syn.ffb.nominal_response_matrices())(w)
    over_ffb, u_peak = step_peaks(syn.ffb, prof)
    over_fb, u_peak_fb = step_peaks(syn.fb, prof)
    steps, binding = largest_steps(u_peak, prof)
    channels = {}
    for i, (name, unit) in enumerate(zip(prof.channels, prof.channel_units)):
        mg = margins[i]
        channels[name] = {
            "unit": unit,
            "crossover_rad_s": mg.crossover_rad_s,
            "bandwidth_3db_fb_rad_s": bandwidth_3db(np.abs(T[:, i, i]), w),
            "bandwidth_3db_ffb_rad_s": bandwidth_3db(np.abs(N[:, i, i]), w),
            "gain_margin_db": mg.gain_margin_db,
            "phase_margin_deg": mg.phase_margin_deg,
            "disk_alpha": mg.disk_alpha,
            "disk_gain_margin_db": mg.disk_gain_margin_db,
            "disk_phase_margin_deg": mg.disk_phase_margin_deg,
            "overshoot_ffb_pct": float(over_ffb[i]),
            "overshoot_fb_pct": float(over_fb[i]),
            "max_step_without_saturation": float(steps[i]),
            "binding_actuator": binding[i],
        }
    room = headroom(prof)
    actuators = {
        name: {
            "unit": unit,
            "trim": float(prof.trim[k]),
            "lower": float(prof.lower[k]),
            "upper": float(prof.upper[k]),
            "headroom": float(room[k]),
            "peak_per_unit_step_ffb": u_peak[k].tolist(),
            "peak_per_unit_step_fb": u_peak_fb[k].tolist(),
        }
        for k, (name, unit) in enumerate(zip(prof.actuator_names, prof.actuator_units))
    }
    out: dict[str, Any] = {
        "vehicle": {
            "name": prof.name,
            "family": prof.family,
            "source": prof.vehicle.source,
            "sha256": prof.vehicle.sha256,
        },
        "weights": {"kind": syn.weights_kind, **syn.weights_note},
        "gamma_min": d.gamma_min,
        "b_max": d.b_max,
        "gamma": d.gamma,
        "gamma_factor": syn.gamma_factor,
        "optimal_controller": d.optimal,
        "controller_order": d._K.nstates,
        "channels": channels,
        "peaks": {"ffb": _norm_peaks(syn.ffb, w), "fb": _norm_peaks(syn.fb, w)},
        "actuators": actuators,
        "frequency_grid": {"points": len(w), "from_rad_s": float(w[0]), "to_rad_s": float(w[-1])},
    }
    if syn.spec is not None:
        out["spec"] = {
            "bandwidth_rad_s": list(syn.spec.bandwidth_rad_s),
            "integral": syn.spec.integral,
            "max_step": list(syn.spec.max_step) if syn.spec.max_step else None,
            "min_margin": syn.spec.min_margin,
        }
    return out
