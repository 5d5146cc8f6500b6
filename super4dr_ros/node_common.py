"""What both nodes share: the input QoS choice and the spin/shutdown wrapper of their main()."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from super4dr_core.errors import Super4DRError


def input_qos(kind: str) -> QoSProfile:
    """`sensor_data`: best effort, depth 5 (the sensor drivers' usual); `reliable`: reliable, depth 100 (replay)."""
    if kind == "reliable":
        return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    return qos_profile_sensor_data


def spin_node(make: Callable[[], Any], name: str, args: list[str] | None = None) -> None:
    """Init, build the node, spin until Ctrl-C; a configuration error stops it with one line and exit code 2."""
    rclpy.init(args=args)
    node = None
    try:
        node = make()
        rclpy.spin(node)
    except Super4DRError as err:
        rclpy.logging.get_logger(name).fatal(str(err))
        raise SystemExit(2) from None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            getattr(node, "on_shutdown", lambda: None)()  # e.g. stop a running job
            node.destroy_node()
        rclpy.try_shutdown()


def decode_scan(node: Any, msg: Any, fields: Any) -> Any | None:
    """PointCloud2 -> RadarScan, or None (logged) when the cloud cannot be read."""
    from msg_adapters import pointcloud2_to_scan

    try:
        return pointcloud2_to_scan(msg, fields)
    except Super4DRError as err:
        node.get_logger().error(f"dropping a radar cloud: {err}")
        return None
