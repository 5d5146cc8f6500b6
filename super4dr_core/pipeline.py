"""The odometry pipeline shared by `odom_node` and `super4dr odometry`: odometry + extrinsic + voxel map."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msg_adapters.fields import FieldConfig
from super4dr_core.config import bounded
from super4dr_core.errors import ConfigError
from super4dr_core.frames import ExtrinsicsConfig, FramesConfig
from super4dr_core.geometry import invert, transform_points
from super4dr_core.odometry.config import OdometryConfig
from super4dr_core.odometry.estimator import OdometryStep, RadarOdometry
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

    def process(self, scan: RadarScan, sensor: int = 0) -> tuple[np.ndarray, OdometryStep]:
        """Register one scan and add it to the map: (T_odom_base (4, 4), the odometry's step report)."""
        T_odom_base, step = self.register(scan, sensor)
        self.integrate(T_odom_base, step)
        return T_odom_base, step

    def accepts(self, scan: RadarScan) -> bool:
        """False for a scan of several radars' that is older than the last registered one (but by less than
        REORDER_S: older still is a restarted recording, which resets the odometry as with one radar)."""
        if not self.radars or not self.stamps_ns:
            return True
        behind = (self.stamps_ns[-1] - scan.stamp_ns) * 1e-9
        return not 0 < behind < self.REORDER_S

    def register(self, scan: RadarScan, sensor: int = 0) -> tuple[np.ndarray, OdometryStep]:
        """The pose part of `process` (a node publishes it before `integrate` adds the scan to the map);
        `sensor`: which of several radars (1 .. radars) took the scan."""
        if bool(sensor) != bool(self.radars) or sensor > self.radars:
            raise ConfigError(f"scan of radar {sensor} in a pipeline of {self.radars or 'one'} radar(s)")
        if sensor:
            T_odom_radar = self.odometry.register_scan(scan, T_base_sensor=self._T_base_sensor[sensor - 1],
                                                       sensor=sensor)
        else:
            T_odom_radar = self.odometry.register_scan(scan)
        step = self.odometry.last_step
        assert step is not None
        if step.time_reset:  # the odometry has reset itself
            self._clear_outputs()
        # odom is the base frame at the first scan: T_odom_base = T_base_radar T_radar0_radar T_radar_base
        T_odom_base = self.T_base_radar @ T_odom_radar @ self.T_radar_base
        self.stamps_ns.append(step.stamp_ns)
        self.poses.append(T_odom_base)
        return T_odom_base, step

    def ego_velocity(self, step: OdometryStep) -> tuple[np.ndarray, np.ndarray] | None:
        """The step's Doppler velocity as the base frame's, in the base frame: (v (3,) m/s, covariance (3, 3));
        None where the scan gave none (no radial velocities, too few points, rejected by the checks).

        v_b = R v_r - w x t for a radar mounted at (R, t) in the base frame (w: the motion model's rotation rate);
        with several radars the odometry has already done this per sensor."""
        ego = step.ego_velocity
        if ego is None or not ego.valid:
            return None
        if self.radars:
            return ego.velocity_mps.copy(), ego.covariance.copy()
        R, t = self.T_base_radar[:3, :3], self.T_base_radar[:3, 3]
        omega = R @ self.odometry.angular_velocity
        return R @ ego.velocity_mps - np.cross(omega, t), R @ ego.covariance @ R.T

    def integrate(self, T_odom_base: np.ndarray, step: OdometryStep) -> None:
        """Add the scan's static points to the voxel map."""
        if len(step.points_radar):
            self.map.add(transform_points(T_odom_base @ self.T_base_radar, step.points_radar), T_odom_base[:3, 3])

    def trajectory(self) -> Trajectory:
        return Trajectory(np.asarray(self.stamps_ns, dtype=np.int64),
                          np.asarray(self.poses).reshape(-1, 4, 4),
                          frame_id=self.config.frames.odom, child_frame_id=self.config.frames.base)

    def save(self, out_dir) -> dict[str, str]:
        """Write trajectory.tum, trajectory_kitti.txt, map.ply and the effective config.yaml into out_dir; returns
        the paths."""
        from pathlib import Path

        from super4dr_core.config import dump_yaml
        from super4dr_core.io.ply import write_points_ply
        from super4dr_core.io.trajectory_files import write_kitti, write_tum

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
