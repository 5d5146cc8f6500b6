"""map_optimizer_node (node `super4dr_map_optimizer`): gathers keyframes while odometry runs, optimizes on request.

Subscribes `radar/points` (PointCloud2), `odom` (Odometry, T_odom_base), `camera/image_raw` (Image) and/or
`camera/image_raw/compressed` (CompressedImage), `camera/camera_info`. Keyframes and radar scans are spooled to
`spool_dir` as they arrive (a restarted node resumes the spool). Services (std_srvs/Trigger):
`~/optimize` starts a job in a worker thread and answers at once with the job id and output folder;
`~/cancel` stops the running job (what it has is exported). Topics: `~/status` (diagnostic_msgs/DiagnosticArray,
one status with key-values state, iteration, iterations, loss, psnr_db, gaussians, its_per_s, eta_s, keyframes,
output_dir, odom_publishers (matched with `odom`), poses_received, dropped, ...) every `status_period_s`, the
same status on `/diagnostics` (level WARN / ERROR with the reason: no input, disk low, job failed); images and
scans dropped for want of an odometry pose are logged as a warning, once a period at most; `~/optimized_map`
(PointCloud2 x y z rgb in the odom frame, transient-local) when a job completes.
"""

from __future__ import annotations

import math
import shutil
import time
from typing import TYPE_CHECKING

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_srvs.srv import Trigger

from msg_adapters import (
    camera_info_to_intrinsics,
    compressed_to_numpy,
    image_to_rgb,
    odometry_to_pose,
    stamp_to_ns,
    xyz_rgb_to_pointcloud2,
)
from super4dr_core.config import expand_path
from super4dr_core.errors import Super4DRError
from super4dr_core.warmup import warm_up
from super4dr_ros.config import MapNodeConfig
from super4dr_ros.node_common import decode_scan, input_qos, latched_qos, spin_node
from super4dr_ros.params import NodeParameters, usage
from super4dr_ros.procs import READY

if TYPE_CHECKING:  # imported in the node once its topics are advertised: they bring torch (1.5-2 s)
    from super4dr_core.mapping.job import MapJob

NODE_NAME = "super4dr_map_optimizer"
# applied while it runs: gathering thresholds at once, the job settings from the next ~/optimize on
RUNTIME = ("keyframes.*", "max_keyframes", "map_voxel_m", "optimizer.*", "output_dir")
SUMMARY = ("Gathers keyframes (radar scans on `radar/points`, poses on `odom`, images on `camera/image_raw`\n"
           "and/or `camera/image_raw/compressed` with `camera/camera_info`) into a spool on disk; ~/optimize\n"
           "(std_srvs/Trigger) runs the gaussian map optimization in the background, ~/cancel stops it; progress\n"
           "on ~/status and /diagnostics, the dense map on ~/optimized_map.")
NO_INPUT_S = 5.0  # a WARN when no radar scan, pose or image arrived for this long
DISK_WARN_BYTES, DISK_ERROR_BYTES = 1_000_000_000, 100_000_000  # free space where the spool lives


class MapOptimizerNode(Node):
    """Thin shell: messages into KeyframeGatherer (spool), Trigger services around MapJob."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = NodeParameters(self, MapNodeConfig, RUNTIME)
        self.config: MapNodeConfig = self.params.config
        c = self.config
        self._last_input: float | None = None  # time.monotonic() of the last scan, pose or image
        self.intrinsics = None
        self.job: MapJob | None = None
        self._published_job: str | None = None
        self._dropped_logged = 0  # the gatherer's dropped count the last warning covered
        self._jobs_started = self._existing_jobs()
        in_qos = input_qos(c.input.qos)
        self.radar_sub = self.create_subscription(PointCloud2, "radar/points", self.on_cloud, in_qos)
        self.odom_sub = self.create_subscription(Odometry, "odom", self.on_odom, QoSProfile(depth=200))
        self.create_subscription(CameraInfo, "camera/camera_info", self.on_info, in_qos)
        if c.input.image_transport in ("raw", "both"):
            self.create_subscription(Image, "camera/image_raw", self.on_image, in_qos)
        if c.input.image_transport in ("compressed", "both"):
            self.create_subscription(CompressedImage, "camera/image_raw/compressed", self.on_compressed, in_qos)
        self.map_pub = self.create_publisher(PointCloud2, "~/optimized_map", latched_qos())
        self.status_pub = self.create_publisher(DiagnosticArray, "~/status", 10)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/optimize", self.on_optimize)
        self.create_service(Trigger, "~/cancel", self.on_cancel)
        self.create_timer(max(c.status_period_s, 0.05), self.on_timer)
        # advertised (no callback runs before the node spins); now the mapping modules (torch) and the spool,
        # which a restarted node resumes from disk
        from super4dr_core.mapping.gather import KeyframeGatherer
        from super4dr_core.mapping.spool import KeyframeSpool

        self.spool = KeyframeSpool(expand_path(c.spool_dir), frame_id=c.frames.odom, max_bytes=c.spool_max_bytes)
        self.gatherer = KeyframeGatherer(self.spool, c.keyframes, c.extrinsics.T_base_radar(),
                                         c.extrinsics.T_radar_camera())
        resumed = f", resumed {len(self.spool)} keyframes and {self.spool.scans} scans" if len(self.spool) else ""
        self.get_logger().info(f"super4dr map optimizer: spool {self.spool.path}{resumed}; "
                               f"optimizer {c.optimizer.strategy}, {c.optimizer.iterations} iterations; {READY}")

    def _existing_jobs(self) -> int:
        out = expand_path(self.config.output_dir)
        return len(list(out.glob("job_*"))) if out.exists() else 0

    # --- gathering -------------------------------------------------------------------------------------------
    def on_odom(self, msg: Odometry) -> None:
        self._last_input = time.monotonic()
        stamp, T = odometry_to_pose(msg)
        self._guard(self.gatherer.add_pose, stamp, T)

    def on_cloud(self, msg: PointCloud2) -> None:
        self._last_input = time.monotonic()
        scan = decode_scan(self, msg, self.config.fields)
        if scan is None:
            return
        self._guard(self.gatherer.add_scan, scan.stamp_ns, scan.xyz)

    def on_info(self, msg: CameraInfo) -> None:
        if self.intrinsics is None:
            self.intrinsics = camera_info_to_intrinsics(msg)
            self.get_logger().info(f"camera {self.intrinsics.width}x{self.intrinsics.height}, "
                                   f"fx {self.intrinsics.fx:.1f}")
            i = self.intrinsics
            if self._guard(self.gatherer.set_camera, i.K, i.width, i.height) is False:  # the image that waited
                self.get_logger().error(f"the image before camera_info does not match its {i.width}x{i.height}: "
                                        "dropped")

    def on_image(self, msg: Image) -> None:
        self._add_image(stamp_to_ns(msg.header.stamp), image_to_rgb(msg))

    def on_compressed(self, msg: CompressedImage) -> None:
        self._add_image(stamp_to_ns(msg.header.stamp), compressed_to_numpy(msg))

    def _add_image(self, stamp_ns: int, image: np.ndarray) -> None:
        self._last_input = time.monotonic()
        if self._guard(self.gatherer.add_camera_image, stamp_ns, image) is False:  # not the camera's size
            i = self.intrinsics
            self.get_logger().error(f"image {image.shape[1]}x{image.shape[0]} does not match camera_info "
                                    f"{i.width}x{i.height}: dropped")

    def _guard(self, fn, *args):
        """fn(*args)'s result; None after an error, logged (a spool that cannot be written: keep running)."""
        try:
            return fn(*args)
        except Super4DRError as err:
            self.get_logger().error(str(err))
            return None

    # --- jobs ------------------------------------------------------------------------------------------------
    def on_optimize(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.job is not None and not self.job.finished:
            response.success, response.message = False, f"job {self.job.job_id} is running"
            return response
        self._guard(self.gatherer.finish)  # the images still waiting for the odometry's smoothing window
        if len(self.spool) == 0:
            response.success, response.message = False, "no keyframes gathered yet"
            return response
        from super4dr_core.mapping.job import MapJob

        job_id = f"{self._jobs_started:03d}"
        self._jobs_started += 1
        out = expand_path(self.config.output_dir) / f"job_{job_id}"
        self.job = MapJob(job_id, self.spool, self.config.optimizer, out, voxel_size_m=self.config.map_voxel_m,
                          max_keyframes=self.config.max_keyframes, prepare=self._job_warm_up(job_id)).start()
        self.get_logger().info(f"job {job_id}: started on {len(self.spool)} keyframes -> {out}")
        response.success, response.message = True, f"job {job_id} started; output {out}"
        return response

    def _job_warm_up(self, job_id: str):
        """The numba renderer's kernels, loaded from the cache `make setup` filled (compiled, and logged, when an
        install skipped it): in the job's thread, before it starts."""
        if self.config.optimizer.backend != "numba":
            return None
        log = self.get_logger().info
        return lambda: warm_up(["render"], log=lambda message: log(f"job {job_id}: {message}"))

    def on_cancel(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.job is None or self.job.finished:
            response.success, response.message = False, "no job is running"
            return response
        self.job.cancel()
        response.success, response.message = True, f"job {self.job.job_id} cancelled"
        return response

    def on_timer(self) -> None:
        self.publish_status()
        self._warn_dropped()
        job = self.job
        if job is not None and job.finished and self._published_job != job.job_id:
            self._published_job = job.job_id
            st = job.status()
            if job.dense_points is not None:
                stamp = self.get_clock().now().nanoseconds
                self.map_pub.publish(xyz_rgb_to_pointcloud2(job.dense_points, job.dense_colors, stamp,
                                                            self.config.frames.odom))
            log = self.get_logger().info if st.state != "failed" else self.get_logger().error
            log(f"job {job.job_id} {st.state}: {st.message}")

    def _warn_dropped(self) -> None:
        """Once a timer period at most: the images and scans the gatherer dropped since the last warning."""
        dropped = self.gatherer.stats.dropped
        if dropped > self._dropped_logged:
            self.get_logger().warning(
                f"{dropped - self._dropped_logged} images / scans dropped ({dropped} in all): no odometry pose for "
                f"them (before the first pose on 'odom', in a gap over keyframes.max_pose_gap_s "
                f"{self.config.keyframes.max_pose_gap_s} s, or the odometry stalled); {self.gatherer.stats.poses} "
                "poses received")
            self._dropped_logged = dropped

    def publish_status(self) -> None:
        g = self.gatherer.stats
        values = {"keyframes_gathered": g.keyframes, "scans_gathered": g.scans, "poses_received": g.poses,
                  "dropped": g.dropped,
                  "spool_bytes": self.spool.bytes, "spool_dropped_scans": self.spool.dropped_scans,
                  "spool_dropped_keyframes": self.spool.dropped_keyframes,
                  "odom_publishers": self.odom_sub.get_publisher_count(),
                  "radar_publishers": self.radar_sub.get_publisher_count()}
        state = "idle"
        level, reasons = self._health(values)
        if self.job is not None:
            st = self.job.status()
            state = st.state
            values.update({k: v for k, v in st.as_dict().items() if k != "state"})
            if st.state == "failed":
                level = 2
                reasons.append(f"job {self.job.job_id} failed: {st.message}")
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.config.frames.odom  # the frame of the map it builds
        status = DiagnosticStatus(level=bytes([level]), name=self.get_name(), hardware_id=self.config.frames.base,
                                  message="; ".join([state, *reasons]))
        status.values = [KeyValue(key="state", value=state)] + [
            KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
        msg.status = [status]
        self.status_pub.publish(msg)
        self.diagnostics_pub.publish(msg)

    def _health(self, values: dict) -> tuple[int, list[str]]:
        """Level (0 OK, 1 WARN, 2 ERROR) and reasons: no input lately, little free disk where the spool lives."""
        level, why = 0, []
        idle = None if self._last_input is None else time.monotonic() - self._last_input
        if idle is None or idle > NO_INPUT_S:
            level = 1
            why.append("no input yet" if idle is None else f"no input for {idle:.0f} s")
        where = self.spool.path
        while not where.exists() and where != where.parent:
            where = where.parent
        free = shutil.disk_usage(where).free
        values["disk_free_bytes"] = free
        if free < DISK_WARN_BYTES:
            level = max(level, 2 if free < DISK_ERROR_BYTES else 1)
            why.append(f"disk low: {free / 1e6:.0f} MB free at {where}")
        return level, why

    def on_shutdown(self) -> None:
        if self.job is not None and not self.job.finished:
            self.job.cancel()
            self.job.join(30.0)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def main(args: list[str] | None = None) -> None:
    spin_node(MapOptimizerNode, NODE_NAME, args,
              help_text=usage("map_optimizer_node", NODE_NAME, MapNodeConfig, RUNTIME, SUMMARY))


if __name__ == "__main__":
    main()
