"""The paper's frequency-domain figures (and step responses) for one example, as PNGs.

Plotting only: every curve comes from :mod:`companion.design` objects.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.design._matrices import Matrices, freqresp  # noqa: E402
from companion.design.analysis import bandwidth, split_closed_loop  # noqa: E402
from companion.design.discretise import zero_order_hold  # noqa: E402
from companion.design.ffb import FfFbController  # noqa: E402
from companion.design.loopshaping import LoopShapingDesign  # noqa: E402

W = np.logspace(-3, 3, 600)


def _sv_db(sys: Matrices, w: np.ndarray = W) -> np.ndarray:
    resp = freqresp(sys, w)
    return 20 * np.log10(
        np.maximum(np.array([np.linalg.svd(g, compute_uv=False) for g in resp]), 1e-300)
    )


def _bode(sys: Matrices, w: np.ndarray = W) -> tuple[np.ndarray, np.ndarray]:
    g = freqresp(sys, w)[:, 0, 0]
    return 20 * np.log10(np.maximum(np.abs(g), 1e-300)), np.degrees(np.unwrap(np.angle(g)))


def step_response(
    sys: Matrices, t_end: float, n: int = 1500, channel: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Response of all outputs to a unit step on input ``channel`` (exact ZOH discretisation)."""
    dt = t_end / n
    nx = sys.nstates
    Ad, Bd = zero_order_hold(sys.A, sys.B, dt)
    u = np.zeros(sys.ninputs)
    u[channel] = 1.0
    x = np.zeros(nx)
    y = np.empty((n + 1, sys.noutputs))
    for k in range(n + 1):
        y[k] = sys.C @ x + sys.D @ u
        x = Ad @ x + Bd @ u
    return np.linspace(0.0, t_end, n + 1), y


def write_figures(
    name: str, design: LoopShapingDesign, ffb: FfFbController, fb: FfFbController, out: Path
) -> list[Path]:
    """Write the four PNGs of one example into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = design.P.noutputs

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogx(W, _sv_db(design.P), "C0", lw=1)
    ax.semilogx(W, _sv_db(design.Ps), "C3", lw=1)
    ax.plot([], [], "C0", label="plant P")
    ax.plot([], [], "C3", label="shaped plant W2 P W1")
    ax.axhline(0, color="k", lw=0.5)
    ax.set(
        title=f"{name}: singular values of plant and shaped plant",
        xlabel="frequency (rad/s)",
        ylabel="dB",
        ylim=(-150, 150),
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out / f"{name}_plant_sv.png"))

    cf = design.factors
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for sys, label, color in ((cf.N, "N_s", "C0"), (cf.M, "M_s", "C1")):
        mag, ph = _bode(sys)
        axes[0].semilogx(W, mag, color, label=f"{label} (1,1)")
        axes[1].semilogx(W, ph, color, label=f"{label} (1,1)")
    axes[0].semilogx(
        W, _sv_db(cf.factors)[:, 0], "k--", lw=0.8, label="sigma_max [M_s; N_s] (= 0 dB: inner)"
    )
    axes[0].set(
        title=f"{name}: normalised coprime factors of the shaped plant",
        ylabel="magnitude (dB)",
        ylim=(-120, 10),
    )
    axes[1].set(xlabel="frequency (rad/s)", ylabel="phase (deg)")
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_factors.png"))

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ctrl, label, style in ((ffb, "Ff/Fb", "C0"), (fb, "Fb only", "C3")):
        T_ry, T_ru = split_closed_loop(ctrl.closed_loop_matrices("physical"), p)
        S_ry, S_ru = split_closed_loop(ctrl.closed_loop_matrices("shaped"), p)
        axes[0, 0].semilogx(W, _sv_db(T_ry)[:, 0], style, label=f"{label}")
        axes[0, 1].semilogx(W, _sv_db(S_ru)[:, 0], style, label=f"{label} (shaped u_s)")
        axes[0, 1].semilogx(W, _sv_db(T_ru)[:, 0], style, ls=":", label=f"{label} (physical u)")
        mag, ph = _bode(T_ry)
        axes[1, 0].semilogx(W, mag, style, label=f"{label} T_ry(1,1)")
        axes[1, 1].semilogx(W, ph, style, label=f"{label} T_ry(1,1)")
    axes[0, 0].set(title="T_ry: sigma_max", ylabel="dB", ylim=(-80, 10))
    axes[0, 1].set(title="T_ru: sigma_max", ylabel="dB")
    axes[1, 0].set(
        title="T_ry first channel: magnitude",
        ylabel="dB",
        xlabel="frequency (rad/s)",
        ylim=(-80, 10),
    )
    axes[1, 1].set(title="T_ry first channel: phase", ylabel="deg", xlabel="frequency (rad/s)")
    for a in axes.flat:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(f"{name}: Ff/Fb against feedback-only (same K)")
    paths.append(_save(fig, out / f"{name}_closed_loop.png"))

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    T_ry_ffb, _ = split_closed_loop(ffb.closed_loop_matrices("physical"), p)
    t_end = float(np.clip(12.0 / bandwidth(T_ry_ffb), 1.0, 30.0))
    responses = [
        (ctrl, label, style, *step_response(ctrl.closed_loop_matrices("physical"), t_end))
        for ctrl, label, style in ((ffb, "Ff/Fb", "C0"), (fb, "Fb only", "C3"))
    ]
    # the physical input most used by the step (input 1 may not act on output 1)
    u_peak = np.max(np.abs(responses[1][4][:, p:]), axis=0)
    j = int(np.argmax(u_peak))
    for _ctrl, label, style, t, y in responses:
        axes[0].plot(t, y[:, 0], style, label=label)
        axes[1].plot(t, y[:, p + j], style, label=label)
    axes[0].axhline(1.0, color="k", lw=0.5)
    axes[0].set(title="unit step on reference 1: output 1", xlabel="time (s)", ylabel="y")
    axes[1].set(
        title=f"unit step on reference 1: physical input {j + 1}", xlabel="time (s)", ylabel="u"
    )
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend()
    paths.append(_save(fig, out / f"{name}_step.png"))
    return paths


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
