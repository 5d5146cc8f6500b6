"""The simulator: a scene, a platform moving through it, a 4D radar and a camera on it, and ground truth.

Frames: `world` (the scene, ground z = 0), `odom` (= base_link at the first instant, REP 105), `base_link`,
`radar` (x forward, y left, z up) and `camera` (optical: x right, y down, z forward). Every output is
deterministic from the config (its seed included): item k of each stream has its own random generator.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from super4dr_core.geometry import invert, make_pose, pose_to_xyz_quat, transform_points
from super4dr_core.sim.camera import CameraFrame, CameraModel
from super4dr_core.sim.config import SimConfig
from super4dr_core.sim.motion import Motion
from super4dr_core.sim.radar import RadarModel, SimRadarScan
from super4dr_core.sim.reference import reference_map
from super4dr_core.sim.scenes import make_scene
from super4dr_core.types import Trajectory

__all__ = ["Simulator", "mount_pose"]

# optical axes (x right, y down, z forward) in a body frame (x forward, y left, z up)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
DEFAULT_MOUNTS = {  # x y z roll pitch yaw (deg); pitch > 0 tilts down
    "vehicle": {"base_radar": (3.6, 0.0, 0.7, 0.0, 0.0, 0.0), "base_camera": (1.9, 0.0, 1.45, 0.0, 4.0, 0.0)},
    "handheld": {"base_radar": (0.15, 0.0, 1.25, 0.0, 0.0, 0.0), "base_camera": (0.15, 0.0, 1.35, 0.0, 3.0, 0.0)},
}
_RADAR, _CAMERA, _MOTION = 1, 2, 3  # random streams


def mount_pose(values: tuple[float, ...]) -> np.ndarray:
    """T_base_sensor from x y z roll pitch yaw (deg)."""
    x, y, z, roll, pitch, yaw = values
    return make_pose(Rotation.from_euler("ZYX", [yaw, pitch, roll], degrees=True).as_matrix(), [x, y, z])


class Simulator:
    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = c = config or SimConfig()
        for section in (c, c.radar, c.camera, c.trajectory, c.mounts):
            section.validate()
        top_speed = c.trajectory.max_speed_mps or 15.0
        self.world, info = make_scene(c.scene, c.seed, c.seconds * top_speed + 60.0)
        self.motion = Motion(self.world.route, c.seconds, c.trajectory, self._rng(_MOTION, 0),
                             info.speed_limit_mps)
        self.radar = RadarModel(c.radar)
        self.camera = CameraModel(c.camera)
        mounts = DEFAULT_MOUNTS[c.trajectory.platform]
        self.T_base_radar = mount_pose(c.mounts.base_radar or mounts["base_radar"])
        T_base_cam_body = mount_pose(c.mounts.base_camera or mounts["base_camera"])
        self.T_base_camera = T_base_cam_body @ make_pose(R_BODY_OPTICAL)
        self.T_radar_camera = invert(self.T_base_radar) @ self.T_base_camera
        self.T_odom_world = invert(self.motion.poses(0.0))
        self.start_ns = int(round(c.start_stamp_s * 1e9))
        self.radar_times = np.arange(0.0, c.seconds - 1e-9, 1.0 / c.radar.rate_hz)
        self.camera_times = (np.arange(0.0, c.seconds - 1e-9, 1.0 / c.camera.rate_hz) if c.camera.enabled
                             else np.zeros(0))
        self.radar_stamps_ns = np.array([self.stamp_ns(t) for t in self.radar_times], dtype=np.int64)
        self.camera_stamps_ns = np.array([self.stamp_ns(t) for t in self.camera_times], dtype=np.int64)

    def _rng(self, stream: int, k: int) -> np.random.Generator:
        return np.random.default_rng([self.config.seed, stream, k])

    def stamp_ns(self, t: float) -> int:
        return self.start_ns + int(round(t * 1e9))

    def T_world_base(self, t: np.ndarray | float) -> np.ndarray:
        return self.motion.poses(t)

    def T_odom_base(self, t: np.ndarray | float) -> np.ndarray:
        return self.T_odom_world @ self.motion.poses(t)

    def radar_scan(self, k: int) -> SimRadarScan:
        """Scan k (radar frame) with its per-point ground truth."""
        t = float(self.radar_times[k])
        T_world_radar = self.T_world_base(t) @ self.T_base_radar
        v, _ = self.motion.frame_velocity(t, self.T_base_radar)
        return self.radar.scan(int(self.radar_stamps_ns[k]), "radar", T_world_radar, v, self.world.primitives(t),
                               self._rng(_RADAR, k))

    def camera_frame(self, k: int) -> CameraFrame:
        t = float(self.camera_times[k])
        T_world_camera = self.T_world_base(t) @ self.T_base_camera
        return self.camera.render(int(self.camera_stamps_ns[k]), T_world_camera, self.world.primitives(t), self.world.roads,
                                  self._rng(_CAMERA, k))

    def ground_truth(self, times: np.ndarray | None = None) -> Trajectory:
        """T_odom_base at `times` (s from the start; default: every radar and camera instant), with stamps."""
        if times is None:  # on the stamps (ns) so that coinciding radar and camera instants appear once
            stamps = np.union1d(self.radar_stamps_ns, self.camera_stamps_ns)
            times = (stamps - self.start_ns) * 1e-9
        else:
            times = np.asarray(times, dtype=np.float64)
            stamps = np.array([self.stamp_ns(t) for t in times], dtype=np.int64)
        return Trajectory(stamps, self.T_odom_base(times), frame_id="odom", child_frame_id="base_link")

    def body_twist(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular velocity of base_link in base_link (the twist of nav_msgs/Odometry)."""
        v_world, w = self.motion.frame_velocity(t, np.eye(4))
        return self.T_world_base(t)[:3, :3].T @ v_world, w

    def extrinsics(self) -> dict[str, list[float]]:
        """The `extrinsics` section of the pipeline/node config: base_radar and radar_camera, x y z qx qy qz qw."""
        def xyzq(T: np.ndarray) -> list[float]:
            xyz, q = pose_to_xyz_quat(T)
            return [round(float(v), 9) for v in (*xyz, *q)]

        return {"base_radar": xyzq(self.T_base_radar), "radar_camera": xyzq(self.T_radar_camera)}

    def reference_map(self) -> np.ndarray:
        """The static world as a survey LiDAR along the path would map it, in the odom frame."""
        t = np.arange(0.0, self.config.seconds, 0.05)
        return transform_points(self.T_odom_world, reference_map(self.world, self.T_world_base(t),
                                                                 self.config.reference))
