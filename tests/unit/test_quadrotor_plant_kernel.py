"""The compiled trainer (numba kernels) against the Python model and the Python plant.

The kernels are claimed bit-identical to sitl_plant.dynamics.quadrotor and to the
plant's Python input pipeline (same expressions, same order, no fastmath), so the
comparisons are exact (==).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.dynamics import quadrotor
from sitl_plant.dynamics.integrate import rk4_step
from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import DisturbanceSpec, UncertaintySpec

Q = quadrotor.nominal_params()
DT = 1e-3


def test_kernel_rhs_and_rk4_equal_the_python_model() -> None:
    from sitl_plant.dynamics.quadrotor_kernel import rhs_into, rk4_into

    kernel = quadrotor.make_kernel(Q, (0.0,) * 4, None, None)
    assert kernel is not None
    f = quadrotor.make_rhs(Q)
    rng = np.random.default_rng(21)
    out, x_next, work = np.zeros(6), np.zeros(6), np.zeros((5, 6))
    for _ in range(300):
        x = list(rng.uniform(-1.4, 1.4, 3)) + list(rng.uniform(-5, 5, 3))
        u = list(rng.uniform(-30, 30, 4))
        xa, ua = np.array(x), np.array(u)
        rhs_into(xa, ua, kernel.par, out)
        assert out.tolist() == f(x, u)
        rk4_into(xa, ua, DT, kernel.par, work, x_next)
        assert x_next.tolist() == rk4_step(f, x, u, DT)


_DISTURBANCES = {
    "none": None,
    "additive": DisturbanceSpec((1.0,) * 4, hold_s=0.010),
    "relative": DisturbanceSpec((0.1,) * 4, hold_s=0.007, relative=True),
}


@pytest.mark.parametrize("uncertain", [False, True], ids=["nominal", "delta2"])
@pytest.mark.parametrize("disturbance", list(_DISTURBANCES))
def test_plant_advance_equals_repeated_python_steps(uncertain: bool, disturbance: str) -> None:
    """Plant.advance(u, 4) (compiled: filter, disturbance, clamp, RK4) against 4 Plant.step(u)
    of the Python plant over 0.6 s of square-wave voltages, saturating ones included."""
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
    # the filter's state is shared with the Python pipeline: applied_input continues it
    assert fast.applied_input(u) == ref.applied_input(u)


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
