"""Odometry / Path / velocity builders and Odometry -> pose, on rclpy and rosbags messages."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from msg_adapters import (
    RclpyFactory,
    RosbagsFactory,
    build_odometry,
    build_path,
    build_velocity,
    odometry_to_pose,
    xyz_to_pointcloud2,
)
from msg_adapters.pointcloud import pointcloud2_to_scan
from super4dr_core.geometry import make_pose

FACTORIES = {"rclpy": RclpyFactory(), "rosbags": RosbagsFactory()}


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_odometry_roundtrip_and_covariance(backend):
    rng = np.random.default_rng(1)
    T = make_pose(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), rng.normal(size=3) * 10)
    cov = np.diag([1.0, 2, 3, 4, 5, 6])
    msg = build_odometry(T, 1_600_000_000_500_000_000, "odom", "base_link", FACTORIES[backend],
                         pose_covariance=cov, linear_velocity=np.array([1.0, 0, 0]))
    stamp, T2 = odometry_to_pose(msg)
    assert stamp == 1_600_000_000_500_000_000
    np.testing.assert_allclose(T2, T, atol=1e-12)
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    np.testing.assert_array_equal(np.asarray(msg.pose.covariance).reshape(6, 6), cov)
    assert msg.twist.twist.linear.x == 1.0 and msg.pose.pose.orientation.w >= 0


def test_odometry_without_twist_marks_it_unknown():
    msg = build_odometry(np.eye(4), 0, "odom", "base_link", RosbagsFactory())
    assert msg.twist.covariance[0] == -1.0


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_velocity_message_carries_the_linear_part_and_marks_the_angular_unmeasured(backend):
    cov = np.diag([0.01, 0.02, 0.03])
    msg = build_velocity(np.array([1.5, -0.5, 0.25]), cov, 1_700_000_000_000_000_123, "base_link", FACTORIES[backend])
    assert msg.header.frame_id == "base_link"
    assert msg.header.stamp.sec == 1_700_000_000 and msg.header.stamp.nanosec == 123
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    assert (lin.x, lin.y, lin.z) == (1.5, -0.5, 0.25) and (ang.x, ang.y, ang.z) == (0.0, 0.0, 0.0)
    full = np.asarray(msg.twist.covariance).reshape(6, 6)
    np.testing.assert_array_equal(full[:3, :3], cov)
    assert np.all(np.diag(full)[3:] >= 1e6) and not full[:3, 3:].any()


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_path_and_map_cloud(backend):
    f = FACTORIES[backend]
    poses = [make_pose(t=[i, 0, 0]) for i in range(5)]
    path = build_path(poses, [i * 100 for i in range(5)], "odom", f)
    assert len(path.poses) == 5 and path.header.stamp.nanosec == 400
    assert [p.pose.position.x for p in path.poses] == [0, 1, 2, 3, 4]
    pts = np.random.default_rng(0).normal(size=(100, 3))
    scan = pointcloud2_to_scan(xyz_to_pointcloud2(pts, 7, "odom", f))
    np.testing.assert_allclose(scan.xyz, pts.astype(np.float32))
    assert scan.rrv is None
