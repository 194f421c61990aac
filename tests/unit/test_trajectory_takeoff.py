"""The take-off prepended to a tri-rotor trajectory: rest on the ground, C2 join onto it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.trajectories import Helix, Hold, SquareWaves, TakeOff


def test_the_climb_starts_at_rest_on_the_ground_below_the_start() -> None:
    t = TakeOff(Helix(), 4.0)
    d = t.derivatives(0.0, 2)
    # the helix starts at (0, 0, 1): the ground below it is (0, 0, 0), at rest
    np.testing.assert_allclose(d[0], [0, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(d[1:], 0.0, atol=1e-15)
    np.testing.assert_allclose(t.reference(-1.0), d[0])  # before the start: the start


def test_the_join_meets_the_helix_position_velocity_and_acceleration() -> None:
    h = Helix()
    t = TakeOff(h, 4.0)
    w = 2 * math.pi / h.period
    # closed forms of the helix at its start: (x0, y0, z0) = (0, 0, 1), v = (0, R w, c),
    # a = (-R w^2, 0, 0)
    before = t.derivatives(4.0 - 1e-12, 2)
    np.testing.assert_allclose(before[0, 3:], [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(before[1, 3:], [0.0, h.radius * w, h.climb], atol=1e-9)
    np.testing.assert_allclose(before[2, 3:], [-h.radius * w * w, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(t.reference(4.0 + 3.0), h.reference(3.0))
    np.testing.assert_allclose(t.derivatives(4.0 + 3.0, 2), h.derivatives(3.0, 2))


def test_the_derivatives_are_those_of_the_reference() -> None:
    t = TakeOff(Helix(), 3.0)
    eps = 1e-6
    for s in (0.4, 1.5, 2.9):
        d = t.derivatives(s, 2)
        fd1 = (t.reference(s + eps) - t.reference(s - eps)) / (2 * eps)
        fd2 = (t.reference(s + eps) - 2 * t.reference(s) + t.reference(s - eps)) / eps**2
        np.testing.assert_allclose(d[1], fd1, atol=1e-6)
        np.testing.assert_allclose(d[2], fd2, atol=2e-3)


def test_a_given_ground_point_and_a_trajectory_without_derivatives() -> None:
    hold = Hold(values=(0.0, 0.0, 0.3, 1.0, 2.0, 1.5), channels=Helix().channels)
    t = TakeOff(hold, 2.0, ground=(1.0, 2.0, 0.2))
    np.testing.assert_allclose(t.reference(0.0), [0.0, 0.0, 0.3, 1.0, 2.0, 0.2])
    np.testing.assert_allclose(t.reference(1.0)[5], 0.2 + 0.5 * 1.3)  # symmetric quintic
    np.testing.assert_allclose(t.reference(2.0), [0.0, 0.0, 0.3, 1.0, 2.0, 1.5])
    assert t.steps(10.0) == []


@pytest.mark.parametrize("duration", [0.0, -1.0, math.nan, math.inf])
def test_a_bad_duration_is_refused(duration: float) -> None:
    with pytest.raises(ValueError, match="duration must be positive"):
        TakeOff(Helix(), duration)


def test_the_trainer_has_no_take_off() -> None:
    with pytest.raises(ValueError, match="position channels"):
        TakeOff(SquareWaves(), 2.0)
    with pytest.raises(ValueError, match="ground point"):
        TakeOff(Helix(), 2.0, ground=(0.0, math.nan, 0.0))
