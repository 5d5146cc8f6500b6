"""nav_msgs/Odometry, nav_msgs/Path and geometry_msgs/TwistWithCovarianceStamped builders, and Odometry -> pose."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from msg_adapters.factory import MessageFactory, default_factory
from msg_adapters.header import build_header, stamp_to_ns
from super4dr_core.geometry import matrix_to_quat, pose_from_xyz_quat

__all__ = [
    "build_odometry", "build_path", "build_pose", "build_tf_message", "build_velocity", "odometry_to_pose",
    "stamp_to_ns",
]


def build_pose(T: np.ndarray, factory: MessageFactory) -> Any:
    """geometry_msgs/Pose from a 4x4 transform."""
    q = matrix_to_quat(T[:3, :3])
    return factory.make(
        "geometry_msgs/msg/Pose",
        position=factory.make("geometry_msgs/msg/Point", x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=factory.make(
            "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


def _vector3(v: np.ndarray, factory: MessageFactory) -> Any:
    return factory.make("geometry_msgs/msg/Vector3", x=float(v[0]), y=float(v[1]), z=float(v[2]))


def build_tf_message(transforms: Sequence[tuple[np.ndarray, str, str]], stamp_ns: int,
                     factory: MessageFactory | None = None) -> Any:
    """tf2_msgs/TFMessage from (T_parent_child, parent, child) triples (for /tf or /tf_static)."""
    factory = factory or default_factory()
    out = []
    for T, parent, child in transforms:
        q = matrix_to_quat(T[:3, :3])
        out.append(factory.make(
            "geometry_msgs/msg/TransformStamped",
            header=build_header(stamp_ns, parent, factory),
            child_frame_id=child,
            transform=factory.make("geometry_msgs/msg/Transform", translation=_vector3(T[:3, 3], factory),
                                   rotation=factory.make("geometry_msgs/msg/Quaternion", x=float(q[0]),
                                                         y=float(q[1]), z=float(q[2]), w=float(q[3]))),
        ))
    return factory.make("tf2_msgs/msg/TFMessage", transforms=out)


def build_odometry(
    T_frame_child: np.ndarray,
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    factory: MessageFactory | None = None,
    *,
    pose_covariance: np.ndarray | None = None,
    linear_velocity: np.ndarray | None = None,
    angular_velocity: np.ndarray | None = None,
    twist_covariance: np.ndarray | None = None,
) -> Any:
    """Odometry: pose of `child_frame_id` in `frame_id`; twist in the child frame (REP 105).

    Covariances are 6x6 in (x, y, z, rot x, rot y, rot z) order; an unestimated twist gets -1 in its first
    covariance element (the ROS convention for "not estimated").
    """
    factory = factory or default_factory()
    pose_cov = np.zeros(36) if pose_covariance is None else np.asarray(pose_covariance, np.float64).reshape(36)
    if twist_covariance is None:
        twist_cov = np.zeros(36)
        if linear_velocity is None:
            twist_cov[0] = -1.0
    else:
        twist_cov = np.asarray(twist_covariance, np.float64).reshape(36)
    zero = np.zeros(3)
    return factory.make(
        "nav_msgs/msg/Odometry",
        header=build_header(stamp_ns, frame_id, factory),
        child_frame_id=child_frame_id,
        pose=factory.make("geometry_msgs/msg/PoseWithCovariance", pose=build_pose(T_frame_child, factory),
                          covariance=pose_cov),
        twist=factory.make(
            "geometry_msgs/msg/TwistWithCovariance",
            twist=factory.make(
                "geometry_msgs/msg/Twist",
                linear=_vector3(zero if linear_velocity is None else linear_velocity, factory),
                angular=_vector3(zero if angular_velocity is None else angular_velocity, factory),
            ),
            covariance=twist_cov,
        ),
    )


# the variance given to what a message carries but nothing estimated (robot_localization and the like then give
# it no weight); the ROS "-1 in the first element" convention would mark the whole covariance unknown
UNKNOWN_VARIANCE = 1e6


def build_velocity(linear: np.ndarray, linear_covariance: np.ndarray, stamp_ns: int, frame_id: str,
                   factory: MessageFactory | None = None) -> Any:
    """geometry_msgs/TwistWithCovarianceStamped of a linear velocity (3,) in `frame_id` with its (3, 3)
    covariance; the angular part is zero with UNKNOWN_VARIANCE (not measured)."""
    factory = factory or default_factory()
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.asarray(linear_covariance, np.float64)
    cov[3:, 3:] = np.eye(3) * UNKNOWN_VARIANCE
    zero = np.zeros(3)
    twist = factory.make("geometry_msgs/msg/Twist", linear=_vector3(linear, factory), angular=_vector3(zero, factory))
    return factory.make(
        "geometry_msgs/msg/TwistWithCovarianceStamped",
        header=build_header(stamp_ns, frame_id, factory),
        twist=factory.make("geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=cov.reshape(36)),
    )


def build_path(
    poses: Sequence[np.ndarray], stamps_ns: Sequence[int], frame_id: str, factory: MessageFactory | None = None
) -> Any:
    """nav_msgs/Path of PoseStamped in `frame_id`; the path header carries the last stamp."""
    factory = factory or default_factory()
    stamped = [
        factory.make("geometry_msgs/msg/PoseStamped", header=build_header(s, frame_id, factory),
                     pose=build_pose(T, factory))
        for T, s in zip(poses, stamps_ns, strict=True)
    ]
    last = int(stamps_ns[-1]) if len(stamps_ns) else 0
    return factory.make("nav_msgs/msg/Path", header=build_header(last, frame_id, factory), poses=stamped)


def odometry_to_pose(msg: Any) -> tuple[int, np.ndarray]:
    """(stamp_ns, T_frame_child) of an Odometry message (rclpy or rosbags)."""
    p = msg.pose.pose
    T = pose_from_xyz_quat(
        np.array([p.position.x, p.position.y, p.position.z]),
        np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]),
    )
    return stamp_to_ns(msg.header.stamp), T
