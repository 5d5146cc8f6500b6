"""Configuration of the simulator: one dataclass per sensor, the motion, the reference map and the whole run."""

from __future__ import annotations

from dataclasses import dataclass, field

from super4dr_core.errors import ConfigError
from super4dr_core.sim.motion import MotionConfig

__all__ = ["CameraConfig", "MountConfig", "RadarConfig", "ReferenceConfig", "SimConfig"]


@dataclass
class RadarConfig:
    """A 4D radar: VoD-like by default (a few hundred points, +-60 deg azimuth, narrow +-12 deg elevation)."""

    rate_hz: float = 15.0
    azimuth_fov_deg: float = 120.0
    elevation_min_deg: float = -12.0
    elevation_max_deg: float = 12.0
    min_range_m: float = 1.0
    max_range_m: float = 60.0
    azimuth_res_deg: float = 0.5  # the ray grid (detections are drawn from it)
    elevation_res_deg: float = 1.0
    points_per_scan: int = 300  # mean detections per scan (a few thousand for an NTU-like radar)
    range_noise_m: float = 0.08
    azimuth_noise_deg: float = 0.4
    elevation_noise_deg: float = 1.0  # radars resolve elevation worst
    rrv_noise_mps: float = 0.08
    rcs_noise_db: float = 2.0
    ground_reflectivity: float = 0.6  # with the grazing incidence (specular road): ~2% ground returns
    scatterer_cell_m: float = 0.8  # persistent scattering centres: one random strength per world cell
    range_falloff_m: float = 25.0  # detection weight per ray 2 q / (1 + q^2), q = r / falloff
    ghost_fraction: float = 0.04  # multipath ghosts (ground mirror, longer path) per detection
    clutter_fraction: float = 0.03  # uniform outliers per detection

    def validate(self) -> None:
        if self.rate_hz <= 0 or self.points_per_scan < 1:
            raise ConfigError("radar.rate_hz must be > 0 and radar.points_per_scan >= 1")
        if not (0 < self.azimuth_fov_deg <= 180 and self.elevation_min_deg < self.elevation_max_deg):
            raise ConfigError("radar field of view: 0 < azimuth_fov_deg <= 180 and elevation_min < elevation_max")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError("radar ranges: 0 <= min_range_m < max_range_m")
        if not (0 <= self.ghost_fraction < 1 and 0 <= self.clutter_fraction < 1):
            raise ConfigError("radar.ghost_fraction and radar.clutter_fraction must be in [0, 1)")


@dataclass
class CameraConfig:
    """A pinhole camera rendered by ray casting; `mode` rgb (rgb8) or thermal (mono8, 270..310 K)."""

    enabled: bool = True
    rate_hz: float = 10.0
    width: int = 320
    height: int = 240
    hfov_deg: float = 80.0
    mode: str = "rgb"
    night: bool = False
    fog_visibility_m: float = 0.0  # 0: clear air
    noise: float = 0.01  # pixel noise (std, in [0, 1] units)
    max_depth_m: float = 150.0

    def validate(self) -> None:
        if self.mode not in ("rgb", "thermal"):
            raise ConfigError(f"camera.mode must be 'rgb' or 'thermal', got '{self.mode}'")
        if self.width < 8 or self.height < 8 or not 10 <= self.hfov_deg <= 150 or self.rate_hz <= 0:
            raise ConfigError("camera: width, height >= 8, 10 <= hfov_deg <= 150, rate_hz > 0")


@dataclass
class ReferenceConfig:
    """The LiDAR-like reference map: 360 deg sweeps of the static world along the ground-truth path."""

    spacing_m: float = 3.0  # a sweep every spacing_m of travel
    beams: int = 48
    elevation_min_deg: float = -25.0
    elevation_max_deg: float = 20.0
    azimuth_res_deg: float = 0.4
    max_range_m: float = 50.0
    voxel_m: float = 0.15  # the map is voxel-averaged to this resolution
    mount_height_m: float = 1.9


@dataclass
class MountConfig:
    """Sensor mounts on base_link, x y z (m) roll pitch yaw (deg); radar frame x forward, camera optical.

    Empty: the platform's default (vehicle: radar on the front bumper, camera behind the windscreen).
    """

    base_radar: tuple[float, ...] = ()
    base_camera: tuple[float, ...] = ()

    def validate(self) -> None:
        for name in ("base_radar", "base_camera"):
            v = getattr(self, name)
            if len(v) not in (0, 6):
                raise ConfigError(f"mounts.{name} needs 6 values (x y z roll pitch yaw), got {v}")


@dataclass
class SimConfig:
    scene: str = "street"
    seed: int = 0
    seconds: float = 30.0
    start_stamp_s: float = 1_700_000_000.0
    radar: RadarConfig = field(default_factory=RadarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    trajectory: MotionConfig = field(default_factory=MotionConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    mounts: MountConfig = field(default_factory=MountConfig)

    def validate(self) -> None:
        if self.seconds <= 0:
            raise ConfigError(f"seconds must be > 0, got {self.seconds}")
