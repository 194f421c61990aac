"""The tri-rotor's one model source run two ways, and the plant's bookkeeping around it.

sitl_plant.dynamics.trirotor_kernel is compiled by numba for the plant and run
interpreted for analysis (Plant(compiled=False)); no fastmath, so both give the
same bits (==). Plant.advance (several steps per call, disturbance segments,
crashes inside a call) must equal Plant.step repeated. The physics itself is
checked against independent references in test_sitl_dynamics.py and
test_plant_references.py. The first test in a process with an empty numba cache
compiles the kernels (several seconds); later ones load them from the disk cache.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from sitl_plant.dynamics import trirotor
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import DisturbanceSpec, UncertaintySpec

P = trirotor.nominal_params()
COMBINATIONS = [(False, False), (True, False), (False, True), (True, True)]
DT = 1e-3


def _random_state(rng: np.random.Generator, uncertain: bool) -> list[float]:
    """A state anywhere in the flight envelope (and beyond): SI units, state order of trirotor."""
    return (
        list(rng.uniform(-3, 3, 6))
        + list(rng.uniform(-1.4, 1.4, 3))
        + list(rng.uniform(-5, 5, 3))
        + list(rng.uniform(0, 900, 3))
        + list(rng.uniform(-1.5, 1.5, 3))
        + (list(rng.uniform(-50, 50, 12)) if uncertain else [])
    )


def _random_input(rng: np.random.Generator) -> list[float]:
    return list(rng.uniform(0, 1000, 3)) + list(rng.uniform(-1.5, 1.5, 3))


@pytest.mark.parametrize(("uncertain", "disturbed"), COMBINATIONS)
def test_compiled_and_interpreted_model_compute_the_same_bits(
    uncertain: bool, disturbed: bool
) -> None:
    """Right-hand side and one RK4 step, on random states, inputs, gains and filter states."""
    from sitl_plant.dynamics import trirotor_kernel as tk
    from sitl_plant.dynamics.compiled import kernel_functions

    form = UncertaintySpec.paper("trirotor").companion_form() if uncertain else None
    par = trirotor.make_kernel(P, form, disturbed, compiled=False).par
    fast, slow = kernel_functions(tk, True), kernel_functions(tk, False)
    assert fast["rk4_into"] is not slow["rk4_into"]
    rng = np.random.default_rng(11 + 2 * uncertain + disturbed)
    n = 30 if uncertain else 18
    for _ in range(100):
        x, u = np.array(_random_state(rng, uncertain)), np.array(_random_input(rng))
        par[tk.GAIN : tk.GAIN + 6] = 1.0 + rng.uniform(-0.2, 0.2, 6)
        results = []
        for f in (fast, slow):
            xdot, x_next = np.zeros(n), np.zeros(n)
            f["rhs_into"](x, u, par, xdot)
            f["rk4_into"](x, u, DT, par, np.zeros((5, n)), x_next)
            results.append((xdot.tolist(), x_next.tolist()))
        assert results[0] == results[1]


def _configs() -> list[PlantConfig]:
    """Every combination, with a disturbance redrawn every 10 steps (segments end inside
    the 4-step periods) and a start attitude away from level."""
    out = []
    for uncertain, disturbed in COMBINATIONS:
        out.append(
            PlantConfig(
                uncertainty=UncertaintySpec.paper("trirotor") if uncertain else None,
                disturbance=DisturbanceSpec((0.1,) * 6, hold_s=0.010, relative=True)
                if disturbed
                else None,
                seed=5,
                initial_attitude=(0.1, -0.05, 0.3),
            )
        )
    return out


def _assert_same(a: Plant, b: Plant) -> None:
    assert a.x == b.x
    assert a.x_filter == b.x_filter
    assert a.steps == b.steps
    assert a.u_applied == b.u_applied
    assert a.saturated == b.saturated
    assert a.rho_gain == b.rho_gain
    assert a.crash_reason == b.crash_reason


@pytest.mark.parametrize("cfg", _configs(), ids=["nominal", "delta2", "dist", "delta2+dist"])
def test_plant_advance_equals_repeated_python_steps(cfg: PlantConfig) -> None:
    """Plant.advance(u, 4) against 4 Plant.step(u), over a flight with varying and
    saturating commands (0.4 s), segment boundaries included; the interpreted plant
    (advance, for 0.1 s) gives the same bits."""
    fast, ref, slow = Plant(cfg), Plant(cfg), Plant(cfg, compiled=False)
    assert fast.compiled and not slow.compiled
    rng = np.random.default_rng(3)
    trim = np.array(fast.spec.u_trim)
    for period in range(100):
        u = (trim * (1.0 + rng.uniform(-0.03, 0.03, 6))).tolist()
        if period % 25 == 7:
            u[0] = 5000.0  # beyond the motor limit: clamped
        sat = fast.advance(u, 4)
        ref_sat = False
        for _ in range(4):
            ref.step(u)
            ref_sat = ref_sat or ref.saturated
        assert sat == ref_sat
        _assert_same(fast, ref)
        if period < 25:
            assert slow.advance(u, 4) == sat
            _assert_same(fast, slow)
    assert not fast.crashed and fast.time_s == pytest.approx(0.4)
    # Plant.step uses the kernel too
    fast.step(list(trim))
    ref.step(list(trim))
    _assert_same(fast, ref)


@pytest.mark.parametrize("cfg", _configs()[1:2] + _configs()[3:], ids=["delta2", "delta2+dist"])
def test_plant_advance_crash_on_the_ground_equals_python_steps(cfg: PlantConfig) -> None:
    """Motor cut at 0.3 m: the ground is hit inside a 7-step advance; the crash message,
    the frozen state and the steps after it are those of single steps."""
    cfg = PlantConfig(
        uncertainty=cfg.uncertainty,
        disturbance=cfg.disturbance,
        seed=cfg.seed,
        initial_position=(0.0, 0.0, 0.3),
    )
    fast, ref = Plant(cfg), Plant(cfg)
    cut = [0.0] * 6
    for _ in range(80):
        fast.advance(cut, 7)
        for _ in range(7):
            ref.step(cut)
        _assert_same(fast, ref)
    assert fast.crashed and "ground" in (fast.crash_reason or "")
    assert fast.x[11] == 0.0 and fast.x[0:6] == [0.0] * 6


def test_plant_advance_divergence_equals_python_steps() -> None:
    """A NaN command: the first step diverges, the state stays finite and frozen."""
    cfg = PlantConfig(uncertainty=UncertaintySpec.paper("trirotor"))
    fast, ref = Plant(cfg), Plant(cfg, compiled=False)  # one call, one step at a time
    fast.advance([math.nan] * 6, 4)
    for _ in range(4):
        ref.step([math.nan] * 6)
    assert fast.crashed and "diverged" in (fast.crash_reason or "")
    assert all(map(math.isfinite, fast.x))
    assert fast.x == ref.x and fast.steps == ref.steps == 4
    assert fast.crash_reason == ref.crash_reason and fast.saturated is ref.saturated is False


def test_filters_of_other_orders_run_compiled() -> None:
    """A third-order Delta^2 runs in the same compiled model (either vehicle), saturating."""
    for vehicle in ("trirotor", "quadrotor"):
        paper = UncertaintySpec.paper(vehicle)
        third = UncertaintySpec(
            tuple(np.polymul(paper.num, [1.0, 1.0])), tuple(np.polymul(paper.den, [1.0, 1.0]))
        )
        plant = Plant(PlantConfig(vehicle=vehicle, uncertainty=third))
        assert plant.compiled
        u = [1e9] * plant.spec.n_inputs
        assert (
            plant.advance(u, 3) and plant.steps == 3 and plant.u_applied == list(plant.spec.u_max)
        )


def test_importing_the_plant_does_not_import_numba() -> None:
    """numba (seconds to import) is imported only when a model is used, not by the plant's
    modules, its configuration or a vehicle's description."""
    code = (
        "import sys, sitl_plant.plant, sitl_plant.server, sitl_plant.vehicles;"
        "sitl_plant.plant.PlantConfig(vehicle='quadrotor');"
        "sitl_plant.vehicles.vehicle_spec('trirotor');"
        "assert 'numba' not in sys.modules, 'numba imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_kernel_outcome_codes_are_the_protocol_s() -> None:
    """The kernels write the outcome codes out (their disk cache would not see an edit of
    sitl_plant.dynamics.compiled); they must be the protocol's."""
    from sitl_plant.dynamics import compiled, quadrotor_kernel, trirotor_kernel

    assert (trirotor_kernel.OK, trirotor_kernel.DIVERGED, trirotor_kernel.GROUND) == (
        compiled.OK,
        compiled.DIVERGED,
        compiled.GROUND,
    )
    assert (quadrotor_kernel.OK, quadrotor_kernel.DIVERGED) == (compiled.OK, compiled.DIVERGED)


def test_published_outputs_computed_in_the_advance_follow_the_state() -> None:
    """The model computes the published vector in its advance call; observe() gives exactly
    the outputs of the current state, also after the state was edited in place or replaced."""
    plant = Plant(PlantConfig(initial_attitude=(0.2, -0.1, 0.4)))
    u = [v * 1.03 for v in plant.spec.u_trim]
    plant.advance(u, 4)
    y = plant.observe()
    assert y == plant.spec.outputs(plant.x) and y[9:12] != [0.0, 0.0, 0.0]
    y[0] = 99.0  # the caller's own list
    assert plant.observe()[0] == plant.x[6]
    plant.x[9] += 1.0  # edited in place: north position
    assert plant.observe()[6] == plant.x[9] and plant.observe() == plant.spec.outputs(plant.x)
    plant.x = plant.spec.initial_state(None, (0.0, 0.0, 0.0))
    assert plant.observe() == [0.0] * 6 + [0.0, 0.0, 1.0] + [0.0] * 3
