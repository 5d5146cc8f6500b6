"""SE(3) identities and the weighted Kabsch solver."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from super4dr_core.geometry import (
    interpolate_pose, invert, make_pose, matrix_to_quat, quat_to_matrix, se3_exp, se3_log, so3_exp, so3_log,
    transform_points, weighted_kabsch,
)


def _random_pose(rng, scale=5.0):
    return make_pose(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3) * scale)


def test_pose_times_inverse_is_identity():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = _random_pose(rng)
        np.testing.assert_allclose(T @ invert(T), np.eye(4), atol=1e-12)


def test_quaternion_roundtrip_and_sign():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        q = matrix_to_quat(R)
        assert q[3] >= 0
        np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)


def test_se3_exp_log_inverse():
    rng = np.random.default_rng(2)
    for _ in range(20):
        xi = np.concatenate([rng.normal(size=3), rng.normal(size=3) * 0.5])
        np.testing.assert_allclose(se3_log(se3_exp(xi)), xi, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-6, 1e-3, 0.1, 1.0, 3.0, np.pi - 1e-2, np.pi - 1e-6, np.pi])
def test_so3_exp_and_log_equal_scipys(angle):
    """The closed forms give scipy's rotations and rotation vectors at every angle, the small ones of a radar
    step and those near pi (where the log takes scipy's own)."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        axis = rng.normal(size=3)
        v = axis / np.linalg.norm(axis) * angle
        R = Rotation.from_rotvec(v).as_matrix()
        np.testing.assert_allclose(so3_exp(v), R, atol=1e-14)
        log = so3_log(R)
        np.testing.assert_allclose(so3_exp(log), R, atol=1e-12)
        if angle < np.pi - 1e-3:  # at pi, v and -v are one rotation
            np.testing.assert_allclose(log, Rotation.from_matrix(R).as_rotvec(), atol=1e-13)


def test_weighted_kabsch_recovers_transform_and_ignores_zero_weight_outliers():
    rng = np.random.default_rng(3)
    src = rng.uniform(-20, 20, (200, 3))
    T = _random_pose(rng)
    dst = transform_points(T, src)
    np.testing.assert_allclose(weighted_kabsch(src, dst), T, atol=1e-9)
    w = np.ones(200)
    dst[:30] += rng.normal(size=(30, 3)) * 10
    w[:30] = 0
    np.testing.assert_allclose(weighted_kabsch(src, dst, w), T, atol=1e-9)
    with pytest.raises(ValueError):
        weighted_kabsch(src[:2], dst[:2])


def test_interpolate_pose_endpoints_and_middle():
    T0 = make_pose(t=[0, 0, 0])
    T1 = make_pose(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [2, 0, 0])
    np.testing.assert_allclose(interpolate_pose(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(T0, T1, 1.0), T1, atol=1e-12)
    mid = interpolate_pose(T0, T1, 0.5)
    assert mid[0, 3] == pytest.approx(1.0)
    assert Rotation.from_matrix(mid[:3, :3]).as_euler("zyx", degrees=True)[0] == pytest.approx(45.0)


def test_with_yaw_of_takes_the_heading_of_one_and_the_tilt_of_the_other():
    from scipy.spatial.transform import Rotation

    from super4dr_core.geometry import with_yaw_of

    tilt = Rotation.from_euler("ZYX", [0.3, 0.05, -0.02]).as_matrix()
    heading = Rotation.from_euler("ZYX", [-0.1, 0.4, 0.2]).as_matrix()
    np.testing.assert_allclose(Rotation.from_matrix(with_yaw_of(tilt, heading)).as_euler("ZYX"), [-0.1, 0.05, -0.02],
                               atol=1e-12)
    np.testing.assert_allclose(with_yaw_of(tilt, tilt), tilt, atol=1e-12)
