"""The PX4 Zenoh route's state source against independent references (scipy's Rotation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from companion.runtime.px4_zenoh import px4_controls
from companion.runtime.px4_zenoh_state import Px4StateSource, body_rates, euler_zyx
from vehicle_defs import default_outputs
from vehicle_defs.outputs import parse_outputs

angles = st.floats(-3.0, 3.0)


def wxyz(r: Rotation) -> list[float]:
    x, y, z, w = r.as_quat()
    return [w, x, y, z]


@settings(max_examples=200, deadline=None)
@given(roll=st.floats(-3.1, 3.1), pitch=st.floats(-1.5, 1.5), yaw=st.floats(-3.1, 3.1))
def test_euler_equals_scipy_intrinsic_zyx(roll, pitch, yaw):
    r = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    got = euler_zyx(wxyz(r))
    want = r.as_euler("ZYX")[::-1]
    assert got == pytest.approx(tuple(want), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    q0=st.tuples(angles, st.floats(-1.4, 1.4), angles),
    w=st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-8, 8)),
    dt=st.floats(0.001, 0.02),
)
def test_body_rates_recover_a_constant_rate(q0, w, dt):
    """q1 = q0 * exp(w dt) (body rate w, body frame): the rate comes back exactly."""
    r0 = Rotation.from_euler("ZYX", q0)
    r1 = r0 * Rotation.from_rotvec(np.array(w) * dt)
    got = body_rates(wxyz(r0), wxyz(r1), dt)
    assert got == pytest.approx(w, abs=1e-6)
    # the same quaternion with the other sign is the same attitude
    neg = [-v for v in wxyz(r1)]
    assert body_rates(wxyz(r0), neg, dt) == pytest.approx(w, abs=1e-6)


def _position(**kw):
    base = dict(xy_valid=True, z_valid=True, x=1.0, y=2.0, z=-3.0, vx=0.1, vy=0.2, vz=-0.3)
    base.update(kw)
    return base


def test_frames_are_in_the_paper_frames():
    """NED/FRD in, NWU/FLU out: (x, -y, -z) and (roll, -pitch, -yaw), rates likewise."""
    src = Px4StateSource()
    src.on_local_position(_position())
    r0 = Rotation.from_euler("ZYX", [0.3, 0.1, 0.2])  # yaw, pitch, roll (NED/FRD)
    w = np.array([0.5, -0.4, 0.3])  # p, q, r FRD
    r1 = r0 * Rotation.from_rotvec(w * 0.004)
    f0 = src.on_attitude(
        {"q": wxyz(r0), "timestamp_sample": 1_000_000, "quat_reset_counter": 0}, 1.0
    )
    f1 = src.on_attitude(
        {"q": wxyz(r1), "timestamp_sample": 1_004_000, "quat_reset_counter": 0}, 2.0
    )
    assert f0.rates.tolist() == [0.0, 0.0, 0.0]  # no previous sample
    roll, pitch, yaw = r1.as_euler("ZYX")[::-1]
    assert f1.attitude == pytest.approx([roll, -pitch, -yaw], abs=1e-7)
    assert f1.rates == pytest.approx([0.5, 0.4, -0.3], abs=1e-4)
    assert f1.position.tolist() == [1.0, -2.0, 3.0]
    assert f1.velocity.tolist() == pytest.approx([0.1, -0.2, 0.3])
    assert f1.time_usec == 1_004_000 and f1.rx_time == 2.0 and f1.actuators is None


def test_a_quaternion_reset_or_a_gap_gives_no_differentiated_rate():
    src = Px4StateSource()
    q0 = wxyz(Rotation.identity())
    q1 = wxyz(Rotation.from_rotvec([0.01, 0, 0]))
    src.on_attitude({"q": q0, "timestamp_sample": 0, "quat_reset_counter": 0}, 0.0)
    f = src.on_attitude({"q": q1, "timestamp_sample": 4000, "quat_reset_counter": 1}, 0.0)
    assert f.rates.tolist() == [0.0, 0.0, 0.0]
    f = src.on_attitude({"q": q0, "timestamp_sample": 4000 + 200_000, "quat_reset_counter": 1}, 0.0)
    assert f.rates.tolist() == [0.0, 0.0, 0.0]


def test_require_position_waits_for_a_valid_position():
    src = Px4StateSource(require_position=True)
    att = {"q": [1.0, 0, 0, 0], "timestamp_sample": 1, "quat_reset_counter": 0}
    assert src.on_attitude(att, 0.0) is None
    src.on_local_position(_position(z_valid=False))
    assert src.on_attitude(att, 0.0) is None
    src.on_local_position(_position())
    assert src.on_attitude(att, 0.0) is not None
    # the trainer (no position needed) gets zeros until a valid one arrives
    free = Px4StateSource()
    assert free.on_attitude(att, 0.0).position.tolist() == [0.0, 0.0, 0.0]


def test_controls_follow_the_output_map_with_unused_entries_nan():
    tri = default_outputs("trirotor")  # motors 1-3 [0, 1], servos 1-3 [-1, 1]
    motors, servos, rev = px4_controls(tri, np.array([0.1, 0.2, 0.3, -0.5, 0.0, 2.0]))
    assert motors[:3] == pytest.approx([0.1, 0.2, 0.3])
    assert all(math.isnan(v) for v in motors[3:])
    assert servos[:3] == [-0.5, 0.0, 1.0]  # clamped to the normalised range
    assert all(math.isnan(v) for v in servos[3:])
    assert rev == 0
    quad = default_outputs("quadrotor")  # reversible rotors [-1, 1] on motors 1-4
    motors, servos, rev = px4_controls(quad, np.array([-0.2, 0.2, 0.0, 1.0]))
    assert motors[:4] == [-0.2, 0.2, 0.0, 1.0] and rev == 0b1111
    assert all(math.isnan(v) for v in servos)


def test_controls_of_a_remapped_vehicle():
    names = ("motor1", "motor2", "motor3", "servo1", "servo2", "servo3")
    tables = [
        dict(
            actuator=n,
            channel=i + 1,
            pwm_min_us=1000,
            pwm_max_us=2000,
            px4_group="motor" if n.startswith("motor") else "servo",
            px4_index=idx,
        )
        for i, (n, idx) in enumerate(zip(names, (5, 1, 3, 8, 2, 4)))
    ]
    outs = parse_outputs(tables, "trirotor", "test")
    motors, servos, _ = px4_controls(outs, np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    assert (motors[4], motors[0], motors[2]) == pytest.approx((0.1, 0.2, 0.3))
    assert (servos[7], servos[1], servos[3]) == pytest.approx((0.4, 0.5, 0.6))
    assert sum(math.isnan(v) for v in motors) == 9 and sum(math.isnan(v) for v in servos) == 5
    with pytest.raises(ValueError, match="5 setpoints for an output map of 6"):
        px4_controls(outs, np.zeros(5))


def _attitude_at(t_us: int) -> dict:
    return {"q": [1.0, 0.0, 0.0, 0.0], "timestamp_sample": t_us, "quat_reset_counter": 0}


def test_a_position_from_before_a_px4_restart_or_a_stopped_stream_is_not_paired():
    """A restarted PX4 may send its attitude before its position: the old position (sampled
    seconds later on the old clock) must not make a frame with it; nor may a position
    sampled longer than its position_max_age_s (LinkConfig's, 0.2 s) before the attitude."""
    src = Px4StateSource(require_position=True)
    src.on_local_position(_position(x=2.5, timestamp_sample=8_000_000))
    assert src.on_attitude(_attitude_at(8_004_000), 0.0).position.tolist() == [2.5, -2.0, 3.0]
    # restarted: the attitude's clock starts again, the position is the old boot's
    assert src.on_attitude(_attitude_at(3_000_000), 0.1) is None
    assert src.positions_unpaired == 1
    src.on_local_position(_position(x=0.0, timestamp_sample=3_002_000))
    f = src.on_attitude(_attitude_at(3_004_000), 0.2)
    assert f is not None and f.position.tolist() == [0.0, -2.0, 3.0]
    # the position stream stops: paired up to the limit, not after it
    assert src.position_max_age_s == 0.2
    limit_us = int(src.position_max_age_s * 1e6)
    assert src.on_attitude(_attitude_at(3_002_000 + limit_us), 0.3) is not None
    assert src.on_attitude(_attitude_at(3_002_001 + limit_us), 0.4) is None
    assert src.positions_unpaired == 2
