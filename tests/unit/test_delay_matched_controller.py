"""The delay-matched nominal output: the Ff/Fb split is exact, and the runtime's wiring with
a loop delay equals an independent simulation of the split with an explicit delay line.

References are ``scipy.signal.dlsim`` runs of the separately discretised parts
(feedforward ``U_ff``, feedback ``U_fb``, nominal ``N``), never the runtime's kernels.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal

from companion.design import ffb_controller, loopshape
from companion.design.discretise import DiscreteStateSpace, discretise, discretise_controller
from companion.runtime.config import LoopConfig
from companion.runtime.controller import build_law
from companion.vehicles.profile import load_profile

DT = 1 / 250
VEHICLES = ("quadrotor", "trirotor")


def _design(vehicle: str):
    profile = load_profile(vehicle)
    W1, W2 = profile.paper_weights_matrices()
    return ffb_controller(loopshape(profile.design_plant_matrices(), W1, W2))


def _sim(d: DiscreteStateSpace, u: np.ndarray) -> np.ndarray:
    _, y, _ = signal.dlsim((d.A, d.B, d.C, d.D, d.dt), u)
    return np.asarray(y)


def _delayed(y: np.ndarray, steps: float) -> np.ndarray:
    """``y`` (rows are steps) delayed by ``steps`` (linear interpolation), zeros before the start."""
    n, f = int(math.floor(steps)), steps - math.floor(steps)
    padded = np.vstack([np.zeros((n + 1, y.shape[1])), y])
    k = np.arange(y.shape[0]) + n + 1  # row of y[k] in padded
    return (1.0 - f) * padded[k - n] + f * padded[k - n - 1]


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_split_connected_undelayed_is_the_controller(vehicle):
    """``U_ff r + U_fb (N r - y)`` equals ``controller_physical() [r; y]`` on random inputs,
    discretised as the runtime does (each part on its own), to 1e-12 of the output's size."""
    ctrl = _design(vehicle)
    ff, fb = ctrl.split_physical_matrices()
    p = ctrl.noutputs
    rng = np.random.default_rng(7)
    r, y = rng.standard_normal((2000, p)), rng.standard_normal((2000, p))
    whole = _sim(discretise_controller(ctrl.controller_physical_matrices(), DT), np.hstack([r, y]))
    y_nom = _sim(discretise(ctrl.nominal_response_matrices(), DT), r)
    split = _sim(discretise_controller(ff, DT), r) + _sim(discretise_controller(fb, DT), y_nom - y)
    err = np.abs(split - whole).max() / np.abs(whole).max()
    assert err <= 1e-12, err


def test_feedback_only_has_no_split():
    profile = load_profile("quadrotor")
    W1, W2 = profile.paper_weights_matrices()
    fb = ffb_controller(loopshape(profile.design_plant_matrices(), W1, W2), mode="fb")
    with pytest.raises(ValueError, match="no nominal output"):
        fb.split_physical_matrices()


@pytest.mark.parametrize(
    ("vehicle", "delay_ms"),
    [("quadrotor", 8.0), ("quadrotor", 6.5), ("trirotor", 2.0), ("trirotor", 10.2)],
)
def test_runtime_delay_matched_equals_the_split_with_a_delay_line(vehicle, delay_ms):
    """The flown core (``build_law(loop_delay_s=...)``) against ``U_ff r + U_fb (N r delayed - y)``
    simulated part by part, the delay an explicit (interpolating) delay line."""
    ctrl = _design(vehicle)
    ff, fb = ctrl.split_physical_matrices()
    law, summary = build_law(vehicle, "ffb", DT, loop_delay_s=delay_ms / 1000.0)
    core = law.core
    assert core.delayed and summary["loop_delay_matched_s"] == delay_ms / 1000.0
    p = core.p
    rng = np.random.default_rng(3)
    steps = 1500
    y0 = rng.uniform(-0.5, 0.5, p)
    r = y0 + 0.1 * rng.standard_normal((steps, p))
    y = y0 + 0.1 * rng.standard_normal((steps, p))
    core.reset(y0)
    got = np.empty((steps, ctrl.ninputs))
    nominal = np.empty((steps, p))
    for k in range(steps):
        u = core.compute(r[k], y[k])
        res = core.result(u, u, np.zeros(u.size, bool), y[k], u)
        core.commit(u, u)  # no saturation: no anti-windup correction
        got[k], nominal[k] = u, res.nominal
    y_nom = _sim(discretise(ctrl.nominal_response_matrices(), DT), r - y0)
    ref = _sim(discretise_controller(ff, DT), r - y0) + _sim(
        discretise_controller(fb, DT), _delayed(y_nom, delay_ms / 1000.0 / DT) - (y - y0)
    )
    assert np.abs(nominal - (y_nom + y0)).max() <= 1e-12 * max(1.0, np.abs(y_nom).max())
    err = np.abs(got - ref).max() / np.abs(ref).max()
    assert err <= 1e-11, err
    # and the delay matters: the undelayed split differs, far beyond that tolerance
    undelayed = _sim(discretise_controller(ff, DT), r - y0) + _sim(
        discretise_controller(fb, DT), y_nom - (y - y0)
    )
    assert np.abs(got - undelayed).max() > 1e-6 * np.abs(ref).max()


def test_trainer_law_step_delay_matched_equals_the_split_with_a_delay_line():
    """The trainer law's whole compiled step (``QuadrotorLaw.step``) with a delay-matched
    nominal output against the same part-by-part simulation, no actuator at a limit."""
    from companion.runtime.link import StateFrame

    delay_steps = 6.5 / 1000.0 / DT
    ctrl = _design("quadrotor")
    ff, fb = ctrl.split_physical_matrices()
    law, _ = build_law("quadrotor", "ffb", DT, loop_delay_s=delay_steps * DT)
    rng = np.random.default_rng(5)
    steps = 1200
    y0 = rng.uniform(-0.05, 0.05, 3)
    r = y0 + 0.002 * rng.standard_normal((steps, 3))
    y = y0 + 0.002 * rng.standard_normal((steps, 3))
    z3 = np.zeros(3)

    def frame(att: np.ndarray) -> StateFrame:
        return StateFrame(0, att, z3, z3, z3, np.zeros(4), 0.0)

    law.reset(frame(y0))
    got, nominal = np.empty((steps, 4)), np.empty((steps, 3))
    for k in range(steps):
        res = law.step(r[k], frame(y[k]))
        assert not res.saturated.any(), k
        np.testing.assert_array_equal(res.command, res.virtual)
        got[k], nominal[k] = res.virtual, res.nominal
    y_nom = _sim(discretise(ctrl.nominal_response_matrices(), DT), r - y0)
    ref = _sim(discretise_controller(ff, DT), r - y0) + _sim(
        discretise_controller(fb, DT), _delayed(y_nom, delay_steps) - (y - y0)
    )
    assert np.abs(nominal - (y_nom + y0)).max() <= 1e-12 * max(1.0, np.abs(y_nom).max())
    err = np.abs(got - ref).max() / np.abs(ref).max()
    assert err <= 1e-11, err


def test_reset_clears_the_delay_line():
    law, _ = build_law("quadrotor", "ffb", DT, loop_delay_s=0.008)
    core = law.core
    r, y = np.array([0.05, -0.05, 0.0]), np.zeros(3)

    def run() -> list[np.ndarray]:
        core.reset(np.zeros(3))
        out = []
        for _ in range(20):
            u = core.compute(r, y)
            core.commit(u, u)
            out.append(u)
        return out

    first, second = run(), run()
    assert all(np.array_equal(a, b) for a, b in zip(first, second))


def test_zero_delay_is_the_designed_wiring():
    law, summary = build_law("quadrotor", "ffb", DT)
    assert not law.core.delayed and "loop_delay_matched_s" not in summary


@pytest.mark.parametrize("bad", [-0.001, math.nan, math.inf, 0.2])
def test_bad_loop_delay_is_refused(bad):
    with pytest.raises(ValueError, match="loop delay must be in"):
        build_law("quadrotor", "ffb", DT, loop_delay_s=bad)
    with pytest.raises(ValueError, match="loop delay must be in"):
        LoopConfig(vehicle="quadrotor", loop_delay_s=bad)


def test_feedback_only_refuses_a_loop_delay():
    with pytest.raises(ValueError, match="feedback only has no nominal output"):
        build_law("quadrotor", "fb", DT, loop_delay_s=0.006)
    with pytest.raises(ValueError, match="feedback only has no nominal output"):
        LoopConfig(vehicle="quadrotor", mode="fb", loop_delay_s=0.006)
    LoopConfig(vehicle="quadrotor", mode="fb", loop_delay_s=0.0)  # 0 is the designed wiring


def test_cli_refuses_a_loop_delay_for_feedback_only():
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "demo", "--vehicle", "quadrotor", "--mode", "fb",
         "--loop-delay-ms", "6", "--duration", "1", "--no-telemetry"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode != 0
    assert "feedback only has no nominal output" in proc.stderr + proc.stdout
