"""The one step-overshoot definition against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.design.overshoot import overshoot_pct_of_reach, step_overshoot_pct


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_unit_step_overshoot_is_the_closed_form(zeta: float) -> None:
    # y(t) = 1 - exp(-zeta wn t) (cos(wd t) + zeta / sqrt(1 - zeta^2) sin(wd t)); peak at pi / wd
    wn = 3.0
    wd = wn * math.sqrt(1.0 - zeta**2)
    t = np.linspace(0.0, 20.0, 200_001)
    y = 1.0 - np.exp(-zeta * wn * t) * (
        np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t)
    )
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta**2))
    assert step_overshoot_pct(y, 1.0) == pytest.approx(expected, rel=1e-6)


def test_a_downward_step_from_an_offset_counts_the_excursion_below_the_new_level() -> None:
    # from 5 to 3 (size -2); the response dips to 2.8: 0.2 past the level, 10 % of the step
    y = [5.0, 4.0, 3.0, 2.8, 2.9, 3.0]
    assert step_overshoot_pct(y, 3.0, start=5.0) == pytest.approx(10.0, rel=1e-12)
    # a rise above the new level is not overshoot for a downward step
    assert step_overshoot_pct([5.0, 3.5, 3.1], 3.0, start=5.0) == 0.0


def test_an_undershooting_response_has_zero_overshoot() -> None:
    assert step_overshoot_pct([0.0, 0.5, 0.9, 0.99], 1.0) == 0.0
    assert overshoot_pct_of_reach(1.7, 2.0) == 0.0  # reaches 85 % of the step
    assert overshoot_pct_of_reach(2.3, -2.0) == pytest.approx(15.0, rel=1e-12)


def test_a_step_of_size_zero_or_no_samples_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="needs a step"):
        step_overshoot_pct([1.0, 2.0], 1.0, start=1.0)
    with pytest.raises(ValueError, match="at least one"):
        step_overshoot_pct([], 1.0)
