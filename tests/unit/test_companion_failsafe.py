"""The failsafe state machine: triggers, safe output, recovery only on fresh valid state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.runtime.config import FailsafeConfig
from companion.runtime.failsafe import Failsafe
from companion.runtime.link import StateFrame

HOVER_W = math.sqrt(1.5 * 9.81 / (3 * 1.8e-5 * math.cos(math.atan(2.88e-7 / (0.25 * 1.8e-5)))))


def frame(att=(0, 0, 0), rates=(0, 0, 0), pos=(0, 0, 1), vel=(0, 0, 0), act=None):
    return StateFrame(
        0,
        np.array(att, float),
        np.array(rates, float),
        np.array(pos, float),
        np.array(vel, float),
        None if act is None else np.array(act, float),
        0.0,
    )


@pytest.mark.parametrize(
    "f, match",
    [
        (frame(att=(math.nan, 0, 0)), "non-finite"),
        (frame(act=[1, 2, math.inf, 0, 0, 0]), "non-finite"),
        (frame(att=(0, 1.2, 0)), "tilt"),
        (frame(rates=(0, 0, 12.0)), "rate"),
        (frame(vel=(25.0, 0, 0)), "speed"),
        (frame(pos=(0, 0, 2000.0)), "position"),
    ],
)
def test_bad_states_are_named(f, match):
    fs = Failsafe(FailsafeConfig(), "trirotor")
    assert match in fs.validate(f)


def test_good_state_passes_and_large_yaw_is_fine():
    fs = Failsafe(FailsafeConfig(), "trirotor")
    assert fs.validate(frame(att=(0.3, -0.3, 3.1), rates=(1, 1, 1), vel=(3, 0, -1))) is None


def test_timeout_enters_once_and_only_a_fresh_valid_state_leaves():
    fs = Failsafe(FailsafeConfig(state_timeout_s=0.1), "quadrotor")
    assert fs.tick(100.0) is None  # clock starts at the first valid state
    fs.mark_fresh(0.0)
    assert fs.tick(0.05) is None and not fs.active
    tr = fs.tick(0.11)
    assert tr.kind == "failsafe_enter" and "100 ms" in tr.reason and fs.active
    assert fs.tick(0.5) is None and fs.entries == 1  # no repeated entries
    out = fs.leave(0.6)
    assert out.kind == "failsafe_leave" and not fs.active
    assert fs.leave(0.7) is None


def test_trainer_safe_output_is_zero_volts():
    fs = Failsafe(FailsafeConfig(), "quadrotor")
    fs.enter(0.0, "test")
    np.testing.assert_array_equal(fs.safe_output(0.0), np.zeros(4))
    np.testing.assert_array_equal(fs.safe_output(50.0), np.zeros(4))


def test_trirotor_safe_output_hovers_level_then_descends():
    cfg = FailsafeConfig(hover_hold_s=1.0, descent_thrust_fraction=0.97)
    fs = Failsafe(cfg, "trirotor")
    fs.enter(10.0, "test")
    hold = fs.safe_output(10.5)
    np.testing.assert_allclose(hold[:3], HOVER_W, rtol=1e-9)
    np.testing.assert_allclose(hold[3:], math.atan(2.88e-7 / (0.25 * 1.8e-5)), rtol=1e-9)
    desc = fs.safe_output(11.5)
    # thrust ~ w^2: 97 % of hover thrust
    np.testing.assert_allclose((desc[:3] / HOVER_W) ** 2, 0.97, rtol=1e-9)
    np.testing.assert_allclose(desc[3:], hold[3:])


def test_bad_config_refused():
    with pytest.raises(ValueError, match="timeout"):
        FailsafeConfig(state_timeout_s=0)
    with pytest.raises(ValueError, match="descent"):
        FailsafeConfig(descent_thrust_fraction=1.5)


def test_envelope_is_the_largest_magnitude_against_each_limit_at_the_boundaries():
    cfg = FailsafeConfig()
    fs = Failsafe(cfg, "trirotor")
    rng = np.random.default_rng(3)
    limits = [cfg.max_tilt_rad, cfg.max_rate_rad_s, cfg.max_speed_m_s, cfg.max_distance_m]
    for _ in range(3000):
        # each vector near its limit: exactly at it, an ulp either side, or anywhere
        parts = []
        for lim in limits:
            near = [
                lim,
                math.nextafter(lim, math.inf),
                math.nextafter(lim, 0.0),
                lim * rng.random(),
            ]
            parts.append([float(rng.choice([-1.0, 1.0])) * near[rng.integers(4)] for _ in range(3)])
        att, rates, vel, pos = parts
        f = frame(att=att, rates=rates, pos=pos, vel=vel)
        expected = None  # the definition: the first vector whose largest |component| exceeds
        if max(abs(att[0]), abs(att[1])) > cfg.max_tilt_rad:
            expected = "tilt"
        elif max(abs(v) for v in rates) > cfg.max_rate_rad_s:
            expected = "rate"
        elif max(abs(v) for v in vel) > cfg.max_speed_m_s:
            expected = "speed"
        elif max(abs(v) for v in pos) > cfg.max_distance_m:
            expected = "position"
        got = fs.validate(f)
        assert (got is None) == (expected is None) and (got is None or expected in got), (
            parts,
            got,
        )
