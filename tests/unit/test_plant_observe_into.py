"""The plant's array outputs are its list outputs, to the bit.

:meth:`Plant.observe_into` (the lockstep server's way: the model's arrays straight into
the state frame's values) must give what :meth:`Plant.observe` and
:meth:`Plant.actuator_values` give, with the same noise draws, on a twin plant flown
with the same commands: through model error, disturbance segments, sensor noise, a
clamp, a state changed in place between steps (the next step starts from it), and a
crash (the frozen vehicle).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant.plant import Plant, PlantConfig
from sitl_plant.uncertainty import (
    DisturbanceSpec,
    SensorNoise,
    SensorNoiseSpec,
    UncertaintySpec,
    rng_streams,
)

NOISE = SensorNoiseSpec(attitude_rad=0.002, rate_rad_s=0.01, position_m=0.001, velocity_m_s=0.005)


def _config(vehicle: str) -> PlantConfig:
    n = 6 if vehicle == "trirotor" else 4
    return PlantConfig(
        vehicle=vehicle,
        uncertainty=UncertaintySpec.from_ab(0.5, 2.0),
        disturbance=DisturbanceSpec(amplitude=(0.05,) * n, hold_s=0.013, relative=True),
        noise=NOISE,
        seed=5,
    )


def _bits(values) -> list[str]:
    return [float(v).hex() for v in values]


@pytest.mark.parametrize("vehicle", ["trirotor", "quadrotor"])
def test_observe_into_is_observe_and_actuator_values(vehicle: str) -> None:
    lists, arrays = Plant(_config(vehicle)), Plant(_config(vehicle))
    spec = lists.spec
    trim = list(spec.u_trim) if vehicle == "trirotor" else [2.0, 2.1, 1.9, 2.0]
    y_out, act_out = np.zeros(12), np.full(8, 7.0)
    listed = []  # steps at which observe_into took the lists' way
    observe = arrays.observe
    arrays.observe = lambda: listed.append(k) or observe()  # type: ignore[method-assign]
    for k in range(300):
        u = [v * (1.0 + 0.02 * math.sin(0.05 * k + i)) for i, v in enumerate(trim)]
        if k == 40:
            u = list(spec.u_max)  # a clamp
        if k == 60:  # the state changed in place between steps, in both
            lists.x[0] += 0.01
            arrays.x[0] += 0.01
        if k >= 100 and vehicle == "trirotor":  # motors cut: falls and crashes
            u = [0.0] * 6
        assert lists.advance(u, 4) == arrays.advance(u, 4)
        y, act = lists.observe(), lists.actuator_values()
        n = arrays.observe_into(y_out, act_out)
        assert n == len(act)
        assert _bits(y_out) == _bits(y), k
        assert _bits(act_out[:n]) == _bits(act), k
        assert act_out[n:].tolist() == [7.0] * (8 - n)  # the rest untouched
    assert lists.x == arrays.x and lists.x_filter == arrays.x_filter
    if vehicle == "trirotor":  # the model's arrays until the crash froze the vehicle
        assert lists.crashed and arrays.crashed
        assert listed and listed[0] > 100
        assert listed == list(range(listed[0], 300))
    else:  # the model's arrays throughout
        assert listed == []


def test_noise_into_an_array_is_the_list_noise() -> None:
    a = SensorNoise(NOISE, rng_streams(9, 2)[1])
    b = SensorNoise(NOISE, rng_streams(9, 2)[1])
    y = [0.1 * k - 0.4 for k in range(12)]
    out = np.zeros(12)
    for frame in range(600):  # across block boundaries, the two ways in turn
        if frame % 3:
            b.apply_into(np.array(y), out)
            assert _bits(out) == _bits(a.apply(y)), frame
        else:
            assert _bits(b.apply(y)) == _bits(a.apply(y)), frame
