"""The take-off prepended to a tri-rotor trajectory (companion.trajectories.takeoff), against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.trajectories import Helix, Hold, SquareWaves, TakeOff

T = 4.0


def helix_point(t: float) -> np.ndarray:
    """The default helix (R 1 m, period 20 s, climb 0.1 m/s, start (0, 0, 1)) written out."""
    w = 2.0 * math.pi / 20.0
    return np.array([0, 0, 0, -1.0 + math.cos(w * t), math.sin(w * t), 1.0 + 0.1 * t])


def test_it_starts_at_rest_on_the_ground_below_the_start():
    d = TakeOff(Helix(), T).derivatives(0.0, 3)
    np.testing.assert_allclose(d[0], [0, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(d[1:], 0.0, atol=1e-15)  # velocity, acceleration, jerk zero


def test_halfway_it_is_halfway_between_the_ground_and_the_earlier_helix():
    # sigma(1/2) = 35/16 - 84/32 + 70/64 - 20/128 = 1/2
    r = TakeOff(Helix(), T).reference(T / 2)
    ground = np.array([0, 0, 0, 0, 0, 0.0])
    np.testing.assert_allclose(r, ground + 0.5 * (helix_point(-T / 2) - ground), atol=1e-12)


def test_it_meets_the_helix_with_its_velocity_acceleration_and_jerk():
    traj, helix = TakeOff(Helix(), T), Helix()
    w = 2.0 * math.pi / 20.0
    np.testing.assert_allclose(traj.reference(T), helix_point(0.0), atol=1e-12)
    just_before = traj.derivatives(T - 1e-9, 3)
    # helix at t = 0: velocity (0, w, 0.1), acceleration (-w^2, 0, 0), jerk (0, -w^3, 0)
    np.testing.assert_allclose(just_before[1, 3:], [0.0, w, 0.1], atol=1e-6)
    np.testing.assert_allclose(just_before[2, 3:], [-(w**2), 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(just_before[3, 3:], [0.0, -(w**3), 0.0], atol=1e-5)
    for t in (T, T + 3.7):
        np.testing.assert_allclose(traj.reference(t), helix_point(t - T), atol=1e-12)
        np.testing.assert_allclose(traj.derivatives(t, 3), helix.derivatives(t - T, 3), atol=1e-12)


def test_the_derivatives_are_those_of_the_reference():
    traj = TakeOff(Hold(values=(0.0, 0.0, 0.3, 0.5, -0.2, 1.5), channels=Helix().channels), T)
    # a hold: z(t) = 1.5 sigma(t / T); sigma'(tau) = 140 tau^3 (1 - tau)^3
    tau = 0.3
    d = traj.derivatives(tau * T, 1)
    assert d[0, 5] == pytest.approx(1.5 * (35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7))
    assert d[1, 5] == pytest.approx(1.5 * 140 * tau**3 * (1 - tau) ** 3 / T)
    np.testing.assert_allclose(d[0, :5], [0.0, 0.0, 0.3, 0.5, -0.2])  # x, y, yaw held
    assert traj.steps(60.0) == []
    assert traj.smoothness == 3  # the smooth step's, below the hold's 64


@pytest.mark.parametrize(
    "inner, duration, message",
    [
        (SquareWaves(), T, "tri-rotor"),
        (Helix(), 0.0, "positive"),
        (Helix(), math.nan, "positive"),
    ],
)
def test_bad_take_offs_are_refused(inner, duration, message):
    with pytest.raises(ValueError, match=message):
        TakeOff(inner, duration)
