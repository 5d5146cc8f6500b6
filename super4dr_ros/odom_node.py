"""odom_node (node `super4dr_odometry`): radar PointCloud2 in; Odometry, path, map and TF out."""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from msg_adapters import build_odometry, build_velocity, xyz_to_pointcloud2
from super4dr_core.config import expand_path
from super4dr_core.errors import Super4DRError
from super4dr_core.pipeline import OdometryPipeline, ScanEstimate
from super4dr_core.warmup import warm_up
from super4dr_ros.config import OdomNodeConfig
from super4dr_ros.node_common import (
    FALLBACKS,
    HeapTrimmer,
    ScanHealth,
    SkipCounter,
    StridedHistory,
    decode_scan,
    input_qos,
    latched_qos,
    spin_node,
)
from super4dr_ros.params import NodeParameters, usage
from super4dr_ros.procs import READY

NODE_NAME = "super4dr_odometry"
# parameters a running node applies (`ros2 param set`): every part holds the config and reads it per scan; the
# others (frames, extrinsics, model, map size, local map, input, fields) are read-only
RUNTIME = ("preprocess.m??_range_m", "preprocess.m??_height_m", "preprocess.min_points", "registration.max_iterations",
           "registration.convergence_m", "registration.*threshold*", "registration.min_motion_m",
           "registration.min_correspondences", "registration.max_rotation_deviation_deg", "registration.motion_*_std",
           "doppler.*", "map.publish_period_s", "output.dir")
SUMMARY = ("Radar odometry: sensor_msgs/PointCloud2 on `radar/points` (x y z, optional radial velocity and RCS) in;\n"
           "nav_msgs/Odometry on `odom`, `path`, the accumulated map on `map`, each scan's static points on\n"
           "`radar/static_points` and the odom -> base TF out.\n"
           "Services ~/reset and ~/save_map (std_srvs/Trigger); health on /diagnostics.")


class OdomNode(Node):
    """Thin shell: decode the cloud, call OdometryPipeline.process, publish."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = NodeParameters(self, OdomNodeConfig, RUNTIME)
        self.config: OdomNodeConfig = self.params.config
        self._health = ScanHealth()
        self.topics = list(self.config.input.topics) or ["radar/points"]
        several = len(self.config.input.topics) > 0  # the k-th topic's radar at input.extrinsics[k]
        self.pipeline = OdometryPipeline(self.config, radars=self.config.input.radar_extrinsics() or None)
        self._out_of_order = 0
        self._fallbacks = 0  # scans skipped or carried by the motion model
        self._warned_xyz_only = False
        self._path = StridedHistory(self.config.map.path_max_poses)  # PoseStamped, thinned over the whole run
        frames = self.config.frames

        # best effort: depth 1, so a node that falls behind takes the newest scan (no queue, bounded latency) and
        # counts the ones it never got (SkipCounter); reliable (replay): every scan, in order
        self._skips = SkipCounter()
        self._skipped_reported = 0
        self._heap = HeapTrimmer(self.config.heap_trim_period_s, self.config.heap_trim_growth_mb)
        in_qos = input_qos(self.config.input.qos, latest_only=True)
        for k, topic in enumerate(self.topics, start=1):
            self.create_subscription(PointCloud2, topic, lambda msg, info, k=k: self.on_cloud(msg, info, k if several
                                                                                               else 0), in_qos)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self.report_input)
        self.odom_pub = self.create_publisher(Odometry, "odom", 50)
        self.path_pub = self.create_publisher(Path, "path", 5)
        # each scan's Doppler velocity of the base frame (what a radar-inertial filter fuses, as REVE's twist)
        self.velocity_pub = self.create_publisher(TwistWithCovarianceStamped, "ego_velocity", 50)
        self.map_pub = self.create_publisher(PointCloud2, "map", latched_qos())
        # each scan's points the odometry kept and registered (movers and ghosts by Doppler, out-of-range and
        # voxel-thinned points removed), in the frame it runs in (the cloud's; the base's with several radars), at
        # the scan's stamp: what its map is made of, and what map_optimizer_node gathers (remap its radar/points)
        self.static_pub = self.create_publisher(PointCloud2, "radar/static_points", 50)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.create_service(Trigger, "~/save_map", self.on_save_map)
        self._map_published = -np.inf  # time.monotonic() of the last map and path publication
        self._timings: list[tuple[float, float]] = []  # per scan since the last report: ms to /odom, ms in all
        self.tf_broadcaster = None
        try:
            from tf2_ros import TransformBroadcaster

            self.tf_broadcaster = TransformBroadcaster(self)
        except ImportError:
            self.get_logger().info("tf2_ros is not installed: the odom->base_link transform is not broadcast")
        # the topics and services are advertised (DDS discovery runs in its own threads); the kernels are
        # compiled or loaded from numba's cache now, before the first scan (`make setup` compiles them)
        warm_up(["odometry"], log=self.get_logger().info)
        self.get_logger().info(
            f"super4dr odometry ({'learned: ' + self.config.model.path if self.config.uses_model else 'geometric'})"
            f" on {', '.join(repr(self.resolve_topic_name(t)) for t in self.topics)}, "
            f"frames {frames.odom} -> {frames.base}; {READY}"
        )

    def on_cloud(self, msg: PointCloud2, info: dict, sensor: int = 0) -> None:
        """One scan; `sensor`: which of several radars (input.topics) sent it, 0 for the one radar."""
        t0 = time.perf_counter()
        self._skips.update(f"{sensor}:{msg.header.frame_id}", info)
        scan = decode_scan(self, msg, self.config.fields)
        if scan is None:
            return
        if not self.pipeline.accepts(scan):  # several radars: arrived after a newer scan of another one
            self._out_of_order += 1
            return
        if scan.rrv is None and not self._warned_xyz_only:
            self._warned_xyz_only = True
            self.get_logger().warning("radar clouds have no radial-velocity field: Doppler prior and moving-point "
                                      "rejection are off (xyz-only odometry)")
        estimate = self.pipeline.register(scan, sensor)
        has_doppler = scan.rrv is not None and self.config.doppler.enabled
        self._health.add(estimate.status, has_doppler, estimate.doppler_velocity is not None, time.monotonic())
        if estimate.step.time_reset:
            self._path.clear()
            self.get_logger().warning("time went backwards (looped bag?): odometry reset")
        if estimate.status in FALLBACKS:  # at most one line a second (a sparse radar fails often)
            self._fallbacks += 1
            self.get_logger().warning(f"scan at {scan.stamp_ns * 1e-9:.3f} s: {estimate.message} ({self._fallbacks} "
                                      "such scans so far; the rate is on /diagnostics)", throttle_duration_sec=1.0)
        self.publish_estimate(estimate)
        t_odom = time.perf_counter()
        if self.static_pub.get_subscription_count():
            frame = self.config.frames.base if sensor else msg.header.frame_id
            self.static_pub.publish(xyz_to_pointcloud2(estimate.step.points_radar, estimate.stamp_ns, frame))
        self.pipeline.integrate(estimate)  # after publishing: the map is not on the latency path
        period = self.config.map.publish_period_s
        if period > 0 and time.monotonic() - self._map_published >= period:
            # here, right after a scan, not on a timer: the cost (a 200,000-point map: 10-40 ms) falls in the gap
            # before the next scan instead of delaying it; the map only changes with scans, and it is latched
            self._map_published = time.monotonic()
            self.publish_map_and_path()
        self._heap.maybe_trim()  # also in the gap after the scan: once a second
        self._timings.append((1e3 * (t_odom - t0), 1e3 * (time.perf_counter() - t0)))

    def publish_estimate(self, e: ScanEstimate) -> None:
        """/odom (and the path, tf) and, when the scan had one, its Doppler velocity."""
        frames = self.config.frames
        msg = build_odometry(e.T_odom_base, e.stamp_ns, frames.odom, frames.base, pose_covariance=e.pose_covariance,
                             linear_velocity=e.linear_velocity, angular_velocity=e.angular_velocity,
                             twist_covariance=e.twist_covariance)
        self.odom_pub.publish(msg)
        pose = PoseStamped()
        pose.header, pose.pose = msg.header, msg.pose.pose
        self._path.append(pose)
        if self.tf_broadcaster is not None:
            from geometry_msgs.msg import TransformStamped

            tf = TransformStamped()
            tf.header = msg.header
            tf.child_frame_id = frames.base
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = p.x, p.y, p.z
            tf.transform.rotation = q
            self.tf_broadcaster.sendTransform(tf)
        if e.doppler_velocity is not None:
            self.velocity_pub.publish(build_velocity(e.doppler_velocity, e.doppler_covariance, e.stamp_ns,
                                                     frames.base))

    def report_input(self) -> None:
        """Once a second: the input's counts on /diagnostics, and a warning when scans were skipped in it."""
        skips = self._skips
        new = skips.skipped - self._skipped_reported
        self._skipped_reported = skips.skipped
        if new:
            self.get_logger().warning(f"falling behind: {new} scans skipped in the last second ({new:.0f}/s), "
                                      "processing the newest")
        topic = ", ".join(self.resolve_topic_name(t) for t in self.topics)
        level, reasons = self._health.report(new, time.monotonic(), topic)
        status = DiagnosticStatus(level=bytes([level]), name=f"{self.get_name()}: radar input",
                                  hardware_id=self.config.frames.base, message="; ".join(reasons) or "keeping up")
        timings = np.asarray(self._timings).reshape(-1, 2)
        self._timings = []
        odom_ms, scan_ms = (timings.max(0) if len(timings) else (0.0, 0.0))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("received", skips.received), ("skipped", skips.skipped), ("skipped_per_s", new),
            ("out_of_order", self._out_of_order),
            ("scans_last_s", len(timings)), ("max_ms_to_odom", f"{odom_ms:.1f}"), ("max_ms_per_scan", f"{scan_ms:.1f}"),
            ("topic", topic), ("qos", self.config.input.qos),
            ("heap_trims", self._heap.calls), ("heap_trim_max_ms", f"{self._heap.max_ms:.1f}"),
            ("odom_subscribers", self.odom_pub.get_subscription_count()),
            ("static_points_subscribers", self.static_pub.get_subscription_count()))]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        array.header.frame_id = self.config.frames.base
        self.diagnostics_pub.publish(array)

    def publish_map_and_path(self) -> None:
        """Both only to subscribers (a late subscriber of the latched map gets it after the next scan)."""
        stamps = self.pipeline.stamps_ns
        if not stamps:
            return
        if self.map_pub.get_subscription_count():
            self.map_pub.publish(xyz_to_pointcloud2(self.pipeline.map.points(), stamps[-1], self.config.frames.odom))
        if self.path_pub.get_subscription_count():
            path = Path(poses=self._path.items())
            path.header.frame_id = self.config.frames.odom
            path.header.stamp = path.poses[-1].header.stamp if path.poses else path.header.stamp
            self.path_pub.publish(path)

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.pipeline.reset()
        self._path.clear()
        response.success, response.message = True, "odometry and map reset"
        self.get_logger().info("reset by service call")
        return response

    def on_save_map(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            paths = self.pipeline.save(expand_path(self.config.output.dir))
        except (OSError, Super4DRError) as err:
            response.success, response.message = False, f"could not save: {err}"
            return response
        response.success = True
        response.message = f"saved {len(self.pipeline.map)} map points and {len(self.pipeline.poses)} poses: " + \
            ", ".join(paths.values())
        return response


def main(args: list[str] | None = None) -> None:
    spin_node(OdomNode, NODE_NAME, args, help_text=usage("odom_node", NODE_NAME, OdomNodeConfig, RUNTIME, SUMMARY))


if __name__ == "__main__":
    main()
