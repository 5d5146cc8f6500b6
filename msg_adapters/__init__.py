"""Message adapters: ROS messages <-> super4dr_core types.

Duck-typed: every decoder accepts rclpy messages and rosbags messages alike (attribute access only); every builder
takes a `MessageFactory` (rclpy classes by default, or rosbags classes for writing bags).
"""

from msg_adapters.builders import (
    build_odometry,
    build_path,
    build_tf_message,
    build_velocity,
    odometry_to_pose,
    stamp_to_ns,
)
from msg_adapters.factory import MessageFactory, RclpyFactory, RosbagsFactory, default_factory
from msg_adapters.fields import FieldConfig
from msg_adapters.image import (
    CameraIntrinsics,
    camera_info_to_intrinsics,
    compressed_to_numpy,
    image_to_numpy,
    image_to_rgb,
    intrinsics_to_camera_info,
    numpy_to_compressed,
    numpy_to_image,
)
from msg_adapters.pointcloud import (
    pointcloud2_to_scan,
    pointcloud_to_scan,
    scan_to_pointcloud2,
    xyz_rgb_to_pointcloud2,
    xyz_to_pointcloud2,
)

__all__ = [
    "CameraIntrinsics",
    "FieldConfig",
    "MessageFactory",
    "RclpyFactory",
    "RosbagsFactory",
    "build_odometry",
    "build_velocity",
    "build_path",
    "build_tf_message",
    "camera_info_to_intrinsics",
    "compressed_to_numpy",
    "default_factory",
    "image_to_numpy",
    "image_to_rgb",
    "intrinsics_to_camera_info",
    "numpy_to_compressed",
    "numpy_to_image",
    "odometry_to_pose",
    "pointcloud2_to_scan",
    "pointcloud_to_scan",
    "scan_to_pointcloud2",
    "stamp_to_ns",
    "xyz_rgb_to_pointcloud2",
    "xyz_to_pointcloud2",
]
