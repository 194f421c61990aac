"""The trainer's one model source run two ways, and the plant's bookkeeping around it.

sitl_plant.dynamics.quadrotor_kernel (model and input pipeline) is compiled by numba
for the plant and run interpreted for analysis (Plant(compiled=False)); no
fastmath, so both give the same bits (==). Plant.advance must equal Plant.step
repeated. The physics is checked against independent references in
test_sitl_dynamics.py and test_plant_references.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.dynamics import quadrotor
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import DisturbanceSpec, UncertaintySpec

Q = quadrotor.nominal_params()
DT = 1e-3


def test_compiled_and_interpreted_model_compute_the_same_bits() -> None:
    from sitl_plant.dynamics import quadrotor_kernel as qk
    from sitl_plant.dynamics.compiled import kernel_functions

    par = quadrotor.make_kernel(Q, (0.0,) * 4, compiled=False).par
    fast, slow = kernel_functions(qk, True), kernel_functions(qk, False)
    rng = np.random.default_rng(21)
    for _ in range(200):
        x = np.array(list(rng.uniform(-1.4, 1.4, 3)) + list(rng.uniform(-5, 5, 3)))
        u = rng.uniform(-30, 30, 4)
        results = []
        for f in (fast, slow):
            xdot, x_next = np.zeros(6), np.zeros(6)
            f["rhs_into"](x, u, par, xdot)
            f["rk4_into"](x, u, DT, par, np.zeros((5, 6)), x_next)
            results.append((xdot.tolist(), x_next.tolist()))
        assert results[0] == results[1]


_DISTURBANCES = {
    "none": None,
    "additive": DisturbanceSpec((1.0,) * 4, hold_s=0.010),
    "relative": DisturbanceSpec((0.1,) * 4, hold_s=0.007, relative=True),
}


@pytest.mark.parametrize("uncertain", [False, True], ids=["nominal", "delta2"])
@pytest.mark.parametrize("disturbance", list(_DISTURBANCES))
def test_plant_advance_equals_repeated_python_steps(uncertain: bool, disturbance: str) -> None:
    """Plant.advance(u, 4) (filter, disturbance, clamp, RK4) against 4 Plant.step(u) of the
    interpreted plant over 0.6 s of square-wave voltages, saturating ones included."""
    cfg = PlantConfig(
        vehicle="quadrotor",
        uncertainty=UncertaintySpec.paper("quadrotor") if uncertain else None,
        disturbance=_DISTURBANCES[disturbance],
        seed=9,
        initial_attitude=(0.1, -0.2, 0.4),
    )
    fast, ref = Plant(cfg), Plant(cfg, compiled=False)
    assert fast.compiled and not ref.compiled
    rng = np.random.default_rng(2)
    u = [0.0] * 4
    for period in range(150):
        if period % 10 == 0:
            u = list(rng.uniform(-3, 3, 4))
            if period % 30 == 0:
                u[1] = 30.0  # beyond 24 V: clamped
        sat = fast.advance(u, 4)
        ref_sat = False
        for _ in range(4):
            ref.step(u)
            ref_sat = ref_sat or ref.saturated
        assert sat == ref_sat
        assert fast.x == ref.x
        assert (fast.steps, fast.u_applied, fast.saturated) == (
            ref.steps,
            ref.u_applied,
            ref.saturated,
        )
    assert not fast.crashed


def test_plant_advance_divergence_keeps_filtering_as_python_steps() -> None:
    """A NaN command after a while: that step diverges, the state is frozen finite, and the
    filter of the inputs runs on over the frozen steps exactly as in the Python plant."""
    cfg = PlantConfig(vehicle="quadrotor", uncertainty=UncertaintySpec.paper("quadrotor"))
    fast, ref = Plant(cfg), Plant(cfg, compiled=False)
    for u in ([2.0, -1.0, 0.5, 0.0],) * 5 + ([math.nan] * 4,) + ([1.0, 1.0, -1.0, 0.0],) * 3:
        fast.advance(u, 3)
        for _ in range(3):
            ref.step(u)
        assert fast.x == ref.x and fast.steps == ref.steps
        assert fast.crash_reason == ref.crash_reason
    assert fast.crashed and "diverged" in (fast.crash_reason or "")
    assert all(map(math.isfinite, fast.x)) and fast.x[3:6] == [0.0] * 3
    # the filter went NaN with its input in both plants (NaN == NaN for this comparison)
    np.testing.assert_array_equal(fast.u_applied, ref.u_applied)
