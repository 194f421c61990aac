"""NED/FRD <-> paper (NWU/FLU) conversion."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavlink_defs.frames import (
    flip_axes,
    flip_xyz,
    ned_to_paper,
    paper_to_ned,
    quaternion_from_euler,
)


def test_involution_and_values() -> None:
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(ned_to_paper(v), [1.0, -2.0, -3.0])
    assert np.allclose(paper_to_ned(ned_to_paper(v)), v)


def test_euler_flip_is_the_rotation_conjugated_by_the_frame_change() -> None:
    rng = np.random.default_rng(1)
    T = np.diag([1.0, -1.0, -1.0])
    for _ in range(20):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        R_ned = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
        p, t, y = flip_axes([phi, theta, psi])
        R_paper = Rotation.from_euler("ZYX", [y, t, p]).as_matrix()
        assert np.allclose(T @ R_ned @ T, R_paper)


def test_wrong_shape_is_rejected() -> None:
    with pytest.raises(ValueError, match="3-vectors"):
        flip_axes([1.0, 2.0])


@pytest.mark.parametrize(
    "vec", [(1.5, -2.25, 3.0), (0.0, 0.0, 0.0), (-0.0, 7, -1e-300), (math.inf, -math.inf, 1.0)]
)
def test_flip_xyz_is_flip_axes_on_three_floats(vec) -> None:
    """Same values and signs of zero as the array form, float dtype even for ints."""
    got, expected = flip_xyz(*vec), flip_axes(vec)
    assert got.dtype == expected.dtype == np.float64
    assert [math.copysign(1.0, v) for v in got] == [math.copysign(1.0, v) for v in expected]
    np.testing.assert_array_equal(got, expected)


def test_quaternion_from_euler_is_scipys_zyx_rotation_with_w_nonnegative() -> None:
    rng = np.random.default_rng(3)
    angles = rng.uniform(
        [-math.pi, -math.pi / 2, -math.pi], [math.pi, math.pi / 2, math.pi], (200, 3)
    )
    angles[:3] = [(0.0, 0.0, 0.0), (1.2, 0.4, -2.9), (-1.5, 1.5, 3.1)]
    flipped = 0
    for roll, pitch, yaw in angles:
        w, x, y, z = quaternion_from_euler((roll, pitch, yaw))
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # (x, y, z, w)
        ref = ref if ref[3] >= 0.0 else -ref
        flipped += int(
            np.sign(
                np.cos(roll / 2) * np.cos(pitch / 2) * np.cos(yaw / 2)
                + np.sin(roll / 2) * np.sin(pitch / 2) * np.sin(yaw / 2)
            )
            < 0
        )
        np.testing.assert_allclose((x, y, z, w), ref, atol=1e-12)
        assert w >= 0.0
    assert flipped > 0  # the sign choice was exercised
