"""Configuration of the odometry (one model; the node's parameters use the same dotted names)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from super4dr_core.config import bounded
from super4dr_core.errors import ConfigError


@dataclass
class PreprocessConfig:
    """Point filters applied before registration (paper Sec. V: height filter [-3, 3] m)."""

    min_range_m: float = bounded(1.0, 0.0)  # points closer to the radar are dropped (m)
    max_range_m: float = bounded(100.0, 0.0)  # points further away are dropped (m)
    min_height_m: float = -3.0  # points below this height in the radar frame are dropped (m)
    max_height_m: float = 3.0  # points above this height in the radar frame are dropped (m)
    min_points: int = bounded(10, 3)  # a scan with fewer usable points is skipped (pose from the motion model)
    # dense radars: a scan with more points (after the filters and the Doppler mover check) is voxel-subsampled
    # to at most this many for registration and the local map (0: no budget). VoD's scans (at most 522 points)
    # pass unchanged; 5,000-point scans cost about 4x less.
    max_points: int = bounded(1000, 0)

    def validate(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(f"preprocess: need 0 <= min_range_m < max_range_m, got {self.min_range_m}, "
                              f"{self.max_range_m}")
        if self.min_height_m >= self.max_height_m:
            raise ConfigError("preprocess: min_height_m must be below max_height_m")
        if self.min_points < 3:
            raise ConfigError("preprocess: min_points must be >= 3")
        if self.max_points and self.max_points < self.min_points:
            raise ConfigError("preprocess: max_points must be 0 (no budget) or >= min_points")


@dataclass
class RegistrationConfig:
    """Scan-to-local-map registration by distance-weighted Kabsch iterations (the paper's teacher, Eq. 12-13)."""

    max_iterations: int = bounded(10, 1, 100)  # ICP iterations per scan at most
    convergence_m: float = bounded(0.01, 0.0)  # ICP stops when a step moves less than this (m)
    initial_threshold_m: float = bounded(2.0, 0.0)  # correspondence distance before the motion is known (m)
    min_threshold_m: float = bounded(0.3, 0.0)  # floor of the adaptive correspondence distance, 3-D scans (m)
    # The floor for planar scans (2-D radars: every z = 0, e.g. RadarScenes). With a Doppler velocity the guess is
    # so good that the adaptive threshold falls to its floor; at 0.3 m, below the scatter of automotive radar
    # points at range, RadarScenes' front radars lost their matches and rotated away (t_rel 0.70-0.94; 1.0 m:
    # 0.010-0.018). 3-D scans keep the lower floor: a wider one let the height drift on the simulated street
    # (6.6 m in 15 s instead of 1.0 m; a narrow vertical field of view biases point-to-point matches in z).
    min_threshold_planar_m: float = bounded(1.0, 0.0)
    max_threshold_m: float = bounded(3.0, 0.0)  # ceiling of the adaptive correspondence distance (m)
    min_motion_m: float = bounded(0.1, 0.0)  # steps shorter than this do not update the adaptive threshold (m)
    threshold_sigmas: float = bounded(2.0, 0.0)  # adaptive threshold: this many RMS deviations of the motion model
    local_map_scans: int = bounded(150, 1)  # the local map registered against: the last this many scans
    # ... and at most this many points (the oldest scans leave first; 0: no bound). VoD's windows stay below it
    # (54,785 points at most); dense radars (scans budgeted to 1,000 points) keep about 80 scans: the search and
    # its grid cost less, and the simulated street's accuracy is unchanged (docs/odometry.md)
    local_map_points: int = bounded(80_000, 0)
    min_correspondences: int = bounded(8, 3)  # fewer matches: the registration failed (pose from the motion model)
    # a result rotated further than this from the motion-model guess is a failed registration (a flip)
    max_rotation_deviation_deg: float = bounded(10.0, 0.0, 180.0)
    # per-scan deviation from the constant-velocity guess a platform can make, std of x y z (m) roll pitch
    # yaw (deg) in its own frame: fused with the registration by covariance, so directions the scan leaves
    # unconstrained (height, pitch and roll under a narrow vertical field of view) follow the guess; () = off
    motion_prior_std: tuple[float, ...] = (1.0, 1.0, 0.03, 0.3, 0.3, 3.0)
    # uncertainty a step carried by the constant-velocity model adds (skipped scans, failed registrations): std
    # of x y z (m/s) roll pitch yaw (deg/s) of the velocity, times the time since the last scan (>= 0.1 s)
    motion_model_std: tuple[float, ...] = (1.0, 1.0, 0.3, 2.0, 2.0, 5.0)
    # the registration's guess (and its motion prior's mean) keeps the constant-velocity turn about z but no roll
    # or pitch rate: each scan starts at the tilt the last one ended with, and roll and pitch change only as far
    # as the registration finds them (a radar's narrow elevation makes them its noisiest part: extrapolated, a
    # step's error there went on turning the next guesses, roll reached 20 deg in 30 s on the simulated street).
    # z of the frame the registration works in (the radar's; the base's with several radars). Geometric mode
    # (the network makes its own step); skipped scans still move by the full constant velocity; false: off
    level_guess: bool = True
    # each registered step reduced to its yaw and x, y in the frame the registration works in (the radar's, the
    # base's with extrinsics): for ground vehicles on level ground, whose radar's narrow elevation makes roll,
    # pitch and height the noisiest part of a step; slopes are then not tracked (height and tilt keep the first)
    planar: bool = False

    def validate(self) -> None:
        if self.max_iterations < 1 or self.local_map_scans < 1:
            raise ConfigError("registration: max_iterations and local_map_scans must be >= 1")
        if self.threshold_sigmas <= 0:
            raise ConfigError("registration: threshold_sigmas must be positive")
        for floor in ("min_threshold_m", "min_threshold_planar_m"):
            if not 0 < getattr(self, floor) <= self.initial_threshold_m <= self.max_threshold_m:
                raise ConfigError(f"registration: need 0 < {floor} <= initial_threshold_m <= max_threshold_m")
        if len(self.motion_prior_std) not in (0, 6) or any(v <= 0 for v in self.motion_prior_std):
            raise ConfigError("registration.motion_prior_std needs 6 positive values (x y z m, roll pitch yaw "
                              f"deg) or none, got {self.motion_prior_std}")
        if len(self.motion_model_std) != 6 or any(v <= 0 for v in self.motion_model_std):
            raise ConfigError("registration.motion_model_std needs 6 positive values (x y z m/s, roll pitch yaw "
                              f"deg/s), got {self.motion_model_std}")


@dataclass
class DopplerConfig:
    """Ego-velocity from radial velocities (robust least squares), used as motion prior and to drop movers."""

    enabled: bool = True  # ego velocity from the radial velocities (when the cloud has them): prior and mover check
    inlier_threshold_mps: float = bounded(0.25, 0.0)  # RANSAC: a point agrees within this radial speed (m/s)
    ransac_iterations: int = bounded(300, 1)  # RANSAC hypotheses per scan (60 let one RadarScenes run of 3 diverge)
    min_inliers: int = bounded(8, 3)  # fewer agreeing points: no velocity for this scan
    min_inlier_ratio: float = bounded(0.3, 0.0, 1.0)  # a smaller agreeing fraction: no velocity for this scan
    max_residual_rms_mps: float = bounded(0.2, 0.0)  # a worse fit of the inliers: no velocity for this scan (m/s)
    dynamic_threshold_mps: float = bounded(0.5, 0.0)  # points off the ego velocity by more are movers, dropped (m/s)
    max_prior_deviation_m: float = bounded(0.5, 0.0)  # registration further from the Doppler step: Doppler wins (m)
    # a velocity that jumps by more than max_acceleration_mps2 * dt + 1 m/s from the tracked one is rejected
    # (a large mover can outvote the static scene); after max_rejections in a row it is trusted again
    max_acceleration_mps2: float = bounded(15.0, 0.0)
    max_rejections: int = bounded(3, 0)  # rejected velocities in a row before one is trusted again
    # a radar slower than this (m/s, its own frame) is at rest: the step's rotation guess is none instead of the
    # constant-velocity one, which a weak registration (a few dozen points) otherwise kept turning (0: off)
    rest_speed_mps: float = bounded(0.05, 0.0)
    seed: int = 0  # RANSAC random seed (runs are repeatable)


@dataclass
class ModelConfig:
    """The learned estimator: a checkpoint of `super4dr train` (empty: none). `refine`: the network's step is the
    motion guess of the scan-to-map registration (which then runs as usual); off: the network's poses alone.
    `rotation` (refined mode): whose rotation the step keeps, the network's (x, y from the registration:
    measured best, the network drifts half as much in rotation; by default its roll, pitch and height under the
    registration's heading and x, y, `tilt` and `yaw`) or the registration's."""

    path: str = ""  # checkpoint of `super4dr train` (empty: the geometric estimator)
    refine: bool = True  # the network's step refined by the scan-to-map registration (off: the network alone)
    rotation: Literal["network", "registration"] = "network"  # whose rotation a refined step keeps
    # with rotation "network": the roll, pitch and height (z) of a step, the network's (planar: its first tilt and
    # its height are kept: level ground) or the registration's (tracks slopes; on the shared VoD bags it doubles
    # r_rel, 0.034 -> 0.070 deg/m: the registration's tilt drifts under a radar's narrow elevation). The network's
    # height too lowers the held-out VoD t_rel from 0.0292 to 0.0255 m/m, r_rel unchanged (docs/odometry.md)
    tilt: Literal["network", "registration"] = "network"
    # with rotation "network": the yaw of a step, the registration's (solved from the network's guess; with tilt
    # "network", the network's roll and pitch under the registration's heading: held out on the VoD bags, r_rel
    # 0.034 -> 0.031 deg/m over three training seeds, docs/odometry.md) or the network's
    yaw: Literal["network", "registration"] = "registration"
    threads: int = bounded(1, 0)  # torch threads at inference: one is fastest for a 256-point pair (0: torch's default)
    # per-step uncertainty of the network alone (`refine: false`), std of x y z (m) roll pitch yaw (deg): the pose
    # covariance grows by it at every scan
    step_std: tuple[float, ...] = (0.05, 0.05, 0.05, 0.1, 0.1, 0.2)

    def validate(self) -> None:
        if len(self.step_std) != 6 or any(v <= 0 for v in self.step_std):
            raise ConfigError(f"model.step_std needs 6 positive values (x y z m, roll pitch yaw deg), got "
                              f"{self.step_std}")


@dataclass
class OdometryConfig:
    """Everything `RadarOdometry` needs; `estimator` picks the method (a model path selects `learned`)."""

    estimator: Literal["geometric", "learned"] = "geometric"  # learned needs model.path (a model.path selects it)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    doppler: DopplerConfig = field(default_factory=DopplerConfig)
    model: ModelConfig = field(default_factory=ModelConfig)

    def validate(self) -> None:
        if self.estimator == "learned" and not self.model.path:
            raise ConfigError("estimator 'learned' needs model.path (a checkpoint of `super4dr train`)")

    @property
    def uses_model(self) -> bool:
        return self.estimator == "learned" or bool(self.model.path)


@dataclass
class NetworkConfig:
    n_points: int = 256
    use_features: bool = False  # RRV and RCS as point features (the shared VoD bags have xyz only)
    use_clusters: bool = True  # the cluster feature generator and cluster-aware cost volume
    width: int = 24  # channels of the first set-conv scale (the second has twice as many)
    k_small: int = 8  # set-conv neighbourhoods
    k_large: int = 16
    k_cost: int = 8  # target neighbours per source point in the cost volume
    k_patch: int = 8  # source neighbours aggregated per point (patch-to-patch)
    # correspondence steps: warp the source by the current estimate (from the motion prior), soft-match it to
    # its target neighbours by the cost volume, solve the confidence-weighted Kabsch step; 0: heads alone
    iterations: int = 2
    # the correspondence steps solve yaw and x, y only (a ground vehicle: a radar's narrow elevation leaves
    # height, pitch and roll weakly observed); those follow the prior and the heads' residual
    planar: bool = True
    # the Eq. 6 regression heads add a residual after the correspondence steps (always used when iterations is
    # 0); off by default: on held-out VoD sequences their per-step noise made the rotation drift (see docs/odometry.md)
    residual_heads: bool = False
    # the target: the last `target_scans` scans, posed into the previous scan's frame and sampled (FPS) to
    # `target_points` (a scan-to-submap step; 1: the paper's scan-to-scan, the previous scan as it is)
    target_scans: int = 1
    target_points: int = 1024
    dbscan_eps_m: float = 3.0  # the paper: 3 m and 3 points for VoD
    dbscan_min_samples: int = 3
    min_height_m: float = -3.0
    max_height_m: float = 3.0

    def validate(self) -> None:
        if self.n_points < 16 or self.width < 4:
            raise ConfigError("network: n_points >= 16 and width >= 4")
        if min(self.k_small, self.k_large, self.k_cost, self.k_patch) < 1:
            raise ConfigError("network: neighbourhood sizes must be >= 1")
        if self.iterations < 0:
            raise ConfigError("network: iterations must be >= 0")
        if self.target_scans < 1 or self.target_points < 16:
            raise ConfigError("network: target_scans >= 1 and target_points >= 16")

    @property
    def feature_dim(self) -> int:
        return 2 if self.use_features else 0
