"""The odometry pipeline shared by `odom_node` and `super4dr odometry`: odometry + extrinsic + voxel map."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters.fields import FieldConfig
from super4dr_core.config import bounded, dump_yaml
from super4dr_core.errors import ConfigError
from super4dr_core.frames import ExtrinsicsConfig, FramesConfig
from super4dr_core.geometry import adjoint, invert, transform_points
from super4dr_core.io.ply import write_points_ply
from super4dr_core.io.trajectory_files import write_kitti, write_tum
from super4dr_core.odometry.config import OdometryConfig
from super4dr_core.odometry.estimator import OdometryStep, RadarOdometry, Status, base_velocity, baseline_index
from super4dr_core.types import RadarScan, Trajectory
from super4dr_core.voxel_map import VoxelMap


@dataclass
class MapConfig:
    voxel_size_m: float = bounded(0.3, 0.01)  # voxel of the accumulated radar map (m)
    max_voxels: int = bounded(200_000, 1)  # the map keeps at most this many voxels (the oldest go first)
    publish_period_s: float = bounded(1.0, 0.0)  # map and path published at most this often (s; 0: never)
    # the published path (nav_msgs/Path) keeps at most this many poses over the whole run, evenly thinned as it
    # grows (0: every pose); the full-rate trajectory is in ~/save_map's trajectory.tum
    path_max_poses: int = bounded(2000, 0)

    def validate(self) -> None:
        if self.path_max_poses < 0:
            raise ConfigError("map.path_max_poses must be >= 0 (0: no bound)")


@dataclass
class OutputConfig:
    dir: str = "$ROS_HOME/super4dr/odometry"  # where ~/save_map writes (created then); $ROS_HOME: ~/.ros if unset


@dataclass
class PipelineConfig(OdometryConfig):
    """OdometryConfig plus what a running odometry needs around it; dotted names = ROS parameter names."""

    fields: FieldConfig = field(default_factory=FieldConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    extrinsics: ExtrinsicsConfig = field(default_factory=ExtrinsicsConfig)
    map: MapConfig = field(default_factory=MapConfig)
    output: OutputConfig = field(default_factory=OutputConfig)

    def odometry_config(self) -> OdometryConfig:
        return OdometryConfig(estimator=self.estimator, preprocess=self.preprocess,
                              registration=self.registration, doppler=self.doppler, model=self.model)


@dataclass(frozen=True)
class ScanEstimate:
    """The pipeline's estimate at one scan, in REP 105's frames: the pose of the base in odom (the first base
    frame), the twist and the Doppler velocity in the base frame. Covariances are 6x6 in (x, y, z, rot x, rot y,
    rot z) order (the twist's per s^2); None where there is no estimate (the first scan's twist; a scan without a
    Doppler velocity that passed its checks)."""

    stamp_ns: int
    T_odom_base: np.ndarray
    pose_covariance: np.ndarray
    status: Status
    message: str
    step: OdometryStep  # the odometry's own report (its frame; the static points used)
    linear_velocity: np.ndarray | None = None  # m/s, from the previous pose
    angular_velocity: np.ndarray | None = None  # rad/s, rotation vector rate
    twist_covariance: np.ndarray | None = None
    doppler_velocity: np.ndarray | None = None  # m/s, of this scan's radial velocities (lever arm applied)
    doppler_covariance: np.ndarray | None = None  # (3, 3)


class OdometryPipeline:
    """Scans in, T_odom_base out; keeps the trajectory and the accumulated voxel map (in the odom frame).

    One radar (`radars` empty): the odometry runs in the radar's frame, moved to the base by
    `extrinsics.base_radar`. Several (`radars`: the names of their extrinsics, e.g. ["base_radar_2",
    "base_radar_3"]): each scan says which (`register(scan, sensor=k)`, k = 1 .. K); its filters and its Doppler
    velocity are of its own frame (the line of sight from its own origin), its registration is against its own
    past scans (another sensor sees other scatterers of the same objects) and the odometry runs in the base frame,
    one trajectory for all. A scan older than the last one by less than `REORDER_S` (interleaved sensors) is not
    registered (`accepts`).
    """

    REORDER_S = 1.0
    RATE_WINDOW_S = 0.5  # the rotation rate for a mount's lever arm is averaged over this

    def __init__(self, config: PipelineConfig | None = None, radars: list[str] | None = None) -> None:
        self.config = config or PipelineConfig()
        self.radars = len(radars or [])
        if radars and self.config.uses_model:
            raise ConfigError("several radars need the geometric estimator (the network takes one radar's scans)")
        # the frame the odometry runs in: the radar's, or the base's with several radars
        self.T_base_radar = self.config.extrinsics.T_base_radar() if not radars else np.eye(4)
        self.T_radar_base = invert(self.T_base_radar)
        self._T_base_sensor = [self.config.extrinsics.pose(name) for name in radars or []]
        self.odometry = RadarOdometry(self.config.odometry_config())
        self.map = VoxelMap(self.config.map.voxel_size_m, self.config.map.max_voxels)
        self.stamps_ns: list[int] = []
        self.poses: list[np.ndarray] = []

    def reset(self) -> None:
        self.odometry.reset()
        self._clear_outputs()

    def _clear_outputs(self) -> None:
        self.map.clear()
        self.stamps_ns.clear()
        self.poses.clear()

    def process(self, scan: RadarScan, sensor: int = 0) -> ScanEstimate:
        """Register one scan and add it to the map."""
        estimate = self.register(scan, sensor)
        self.integrate(estimate)
        return estimate

    def accepts(self, scan: RadarScan) -> bool:
        """False for a scan of several radars' that is older than the last registered one (but by less than
        REORDER_S: older still is a restarted recording, which resets the odometry as with one radar)."""
        if not self.radars or not self.stamps_ns:
            return True
        behind = (self.stamps_ns[-1] - scan.stamp_ns) * 1e-9
        return not 0 < behind < self.REORDER_S

    def register(self, scan: RadarScan, sensor: int = 0) -> ScanEstimate:
        """The pose part of `process` (a node publishes it before `integrate` adds the scan to the map);
        `sensor`: which of several radars (1 .. radars) took the scan."""
        if bool(sensor) != bool(self.radars) or sensor > self.radars:
            raise ConfigError(f"scan of radar {sensor} in a pipeline of {self.radars or 'one'} radar(s)")
        if sensor:
            step = self.odometry.estimate(scan, T_base_sensor=self._T_base_sensor[sensor - 1], sensor=sensor)
        else:
            step = self.odometry.estimate(scan)
        if step.time_reset:  # the odometry has reset itself
            self._clear_outputs()
        # odom is the base frame at the first scan: T_odom_base = T_base_radar T_radar0_radar T_radar_base
        T_odom_base = self.T_base_radar @ step.T_odom_radar @ self.T_radar_base
        self.stamps_ns.append(step.stamp_ns)
        self.poses.append(T_odom_base)
        # the odometry's covariances are of its own frame's pose and twist: the base's move by the mount's adjoint
        Ad = adjoint(self.T_base_radar)
        twist: dict = {}
        if len(self.stamps_ns) >= 2 and self.stamps_ns[-1] > self.stamps_ns[-2]:  # from the previous pose
            dt = (self.stamps_ns[-1] - self.stamps_ns[-2]) * 1e-9
            delta = invert(self.poses[-2]) @ T_odom_base
            twist = dict(linear_velocity=delta[:3, 3] / dt,
                         angular_velocity=Rotation.from_matrix(delta[:3, :3]).as_rotvec() / dt,
                         twist_covariance=None if step.twist_covariance is None
                         else Ad @ step.twist_covariance @ Ad.T)
        doppler = self._doppler_in_base(step)
        return ScanEstimate(stamp_ns=step.stamp_ns, T_odom_base=T_odom_base,
                            pose_covariance=Ad @ step.covariance @ Ad.T, status=step.status, message=step.message,
                            step=step, doppler_velocity=None if doppler is None else doppler[0],
                            doppler_covariance=None if doppler is None else doppler[1], **twist)

    def _doppler_in_base(self, step: OdometryStep) -> tuple[np.ndarray, np.ndarray] | None:
        """The step's Doppler velocity as the base frame's, in the base frame, with its covariance.

        `base_velocity` of the radar's mount, with the base's rotation rate over the last RATE_WINDOW_S (one step's
        rate is too noisy: 0.2 rad/s on the simulated street, 0.7 m/s at a 3.6 m lever arm); with several radars the
        odometry has already done this per sensor."""
        ego = step.ego_velocity
        if ego is None or not ego.valid:
            return None
        if self.radars:
            return ego.velocity_mps.copy(), ego.covariance.copy()
        return base_velocity(ego.velocity_mps, ego.covariance, self.T_base_radar, self._rotation_rate())

    def _rotation_rate(self) -> np.ndarray:
        """The base's mean rotation rate (rad/s, base frame) over the last RATE_WINDOW_S of poses."""
        j = baseline_index(self.stamps_ns, self.stamps_ns[-1], self.RATE_WINDOW_S)
        span = (self.stamps_ns[-1] - self.stamps_ns[j]) * 1e-9
        if span <= 0:
            return np.zeros(3)
        return Rotation.from_matrix(self.poses[j][:3, :3].T @ self.poses[-1][:3, :3]).as_rotvec() / span

    def integrate(self, estimate: ScanEstimate) -> None:
        """Add the scan's static points to the voxel map."""
        points = estimate.step.points_radar
        if len(points):
            T = estimate.T_odom_base
            self.map.add(transform_points(T @ self.T_base_radar, points), T[:3, 3])

    def trajectory(self) -> Trajectory:
        return Trajectory(np.asarray(self.stamps_ns, dtype=np.int64),
                          np.asarray(self.poses).reshape(-1, 4, 4),
                          frame_id=self.config.frames.odom, child_frame_id=self.config.frames.base)

    def save(self, out_dir) -> dict[str, str]:
        """Write trajectory.tum, trajectory_kitti.txt, map.ply and the effective config.yaml into out_dir; returns
        the paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        traj = self.trajectory()
        paths = {"tum": out / "trajectory.tum", "kitti": out / "trajectory_kitti.txt", "map": out / "map.ply",
                 "config": out / "config.yaml"}
        write_tum(traj, paths["tum"])
        write_kitti(traj, paths["kitti"])
        write_points_ply(paths["map"], self.map.points())
        dump_yaml(self.config, paths["config"])
        return {k: str(v) for k, v in paths.items()}
