"""Configuration of the map optimizer: one dataclass per part (the YAML/ROS parameter layout)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from super4dr_core.config import bounded
from super4dr_core.errors import ConfigError

__all__ = ["ABLATION_STEPS", "CoarseToFineConfig", "GatherConfig", "HeldoutAlignConfig", "LossConfig",
           "MapOptimizerConfig", "ModulesConfig", "PoseRefineConfig", "PriorsConfig"]


@dataclass
class GatherConfig:
    """Keyframe and scan gathering of map_optimizer_node (no torch: odom_node imports it through the node config)."""

    min_distance_m: float = bounded(1.0, 0.0)  # keyframe spacing: moved this far,
    min_angle_deg: float = bounded(10.0, 0.0)  # or turned this much,
    max_interval_s: float = bounded(2.0, 0.0)  # or this long since the last (0: criterion off; all 0: every image)
    max_pose_gap_s: float = 0.5  # scans and images between odometry poses further apart are dropped
    min_range_m: float = 1.0  # radar points kept for the map
    max_range_m: float = bounded(80.0, 0.0)  # radar points further away are not kept for the map
    buffer_s: float = 10.0  # how long odometry poses and waiting items are kept
    smooth_window_s: float = bounded(1.0, 0.0)  # keyframe poses: the odometry's yaw and x y z smoothed over this
    # window centred on the image (a local quadratic fit, as a Savitzky-Golay filter; 0: off, the interpolated pose)

    def validate(self) -> None:
        if self.max_pose_gap_s <= 0 or self.buffer_s <= 0 or not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError("keyframes: max_pose_gap_s > 0, buffer_s > 0 and 0 <= min_range_m < max_range_m")
        if self.smooth_window_s >= self.buffer_s:
            raise ConfigError("keyframes: smooth_window_s must be shorter than buffer_s (the poses kept)")


@dataclass
class ModulesConfig:
    """The paper's modules (each one switchable: the ablation). All are off under strategy `vanilla`."""

    ground_completion: bool = True  # ground points completed under the radar map (Sec. IV-B)
    nb_pruning: bool = True  # neighbourhood-based pruning of radar noise
    ga_densification: bool = True  # geometry-aware densification (radar-guided growth)
    sky_decoupling: bool = True  # the sky rendered apart from the scene
    depth_normal_loss: bool = True  # depth and normal regularization (Eq. 32)
    multiview: bool = True  # multi-view consistency loss (Eq. 33)


# the rows of the paper's module ablation, each adding one module to the previous
ABLATION_STEPS = ("baseline", "ground_completion", "nb_pruning", "ga_densification", "sky_decoupling",
                  "depth_normal_loss", "multiview")


@dataclass
class LossConfig:
    ssim_lambda: float = 0.1  # lambda of Eq. 32
    gamma: float = 1.0  # exponent of the L1 term of Eq. 32
    multiview_lambda: float = 3.0  # lambda_mvc of Eq. 33
    multiview_step: int = 1  # L: neighbours at -2L, -L, L, 2L keyframes
    multiview_views: int = 1  # neighbours rendered per iteration (4: Eq. 33 exactly; fewer: a random subset)
    multiview_coarse: bool = True  # the neighbours at the coarse-to-fine schedule's coarse width throughout
    depth_weight: float = bounded(0.05, 0.0)  # weight of the depth term
    normal_weight: float = bounded(0.05, 0.0)  # weight of the normal term

    def validate(self) -> None:
        if not 0 <= self.ssim_lambda <= 1 or self.gamma <= 0:
            raise ConfigError("loss: 0 <= ssim_lambda <= 1 and gamma > 0")
        if not 1 <= self.multiview_views <= 4 or self.multiview_step < 1:
            raise ConfigError("loss: 1 <= multiview_views <= 4 and multiview_step >= 1")


@dataclass
class PriorsConfig:
    """Local model paths ("" = the geometric fallback; nothing is downloaded)."""

    depth_model: str = ""  # Depth Anything V2 folder (transformers)
    sky_model: str = ""  # semantic segmentation folder (transformers), classes named "sky"
    normal_model: str = ""  # TorchScript file


@dataclass
class PoseRefineConfig:
    """Keyframe pose refinement (super4dr_core.mapping.poses): a per-keyframe SE(3) correction of the camera pose
    learned with the gaussians, regularized toward the input (odometry) pose."""

    enabled: bool = False  # off for given poses; map_optimizer_node's default: on, rotation only
    start_iter: int = bounded(100, 0)  # frozen before: the gaussians settle on the input poses first
    lr_rotation: float = bounded(1e-3, 0.0)  # Adam learning rate of the rotation vector (rad)
    lr_translation: float = bounded(1e-3, 0.0)  # Adam learning rate of the translation (x scene scale)
    final_lr_fraction: float = bounded(1.0, 0.0, 1.0)  # the rates decay to this fraction by the end (1: constant)
    reg_weight: float = bounded(1e-2, 0.0)  # L2 pull toward the input pose (rad^2 and scene-scale^2 units)


@dataclass
class HeldoutAlignConfig:
    """Test-time pose alignment of the held-out views (the protocol of BARF and of 3DGS from estimated poses): before
    the aligned rendering metrics, each held-out view's pose is optimized against its own image with the map frozen,
    so that an error of the given pose (the odometry's) is not counted as an error of the map. The metrics at the
    given poses are always reported too; a cancelled job skips the alignment."""

    iterations: int = bounded(30, 0)  # Adam steps per held-out view (0: off, metrics at the given poses only)
    lr_rotation: float = bounded(1e-3, 0.0)  # Adam learning rate of the rotation vector (rad)
    lr_translation: float = bounded(1e-3, 0.0)  # Adam learning rate of the translation (x scene scale)
    # coarse to fine (a render costs (width / render width)^2):
    width: int = bounded(160, 0)  # the first steps' render width (0, or not below the render width: it throughout)
    fine_iterations: int = bounded(10, 0)  # of the steps, the last ones, at the render width


@dataclass
class CoarseToFineConfig:
    """A resolution schedule (as DashGaussian's and the progressive-resolution variants of 3DGS): the first `fraction`
    of the iterations renders and compares the images downscaled to `width`, the rest at the render width. The
    early iterations place and colour the gaussians, which needs no fine detail, at (width / render width)^2 of
    the cost; the view priors are built at each resolution."""

    width: int = bounded(160, 0)  # the early iterations' width (0, or not below the render width: off)
    fraction: float = bounded(0.8, 0.0, 1.0)  # of the iterations at that width (0: off)


@dataclass
class MapOptimizerConfig:
    iterations: int = bounded(1500, 1)  # optimization iterations of a job
    strategy: str = "radar"  # radar (RadarGrowth) or vanilla (Vanilla3DGS)
    backend: str = "numba"  # numba, torch, gsplat
    width: int = bounded(320, 16)  # render width (images are downscaled to it)
    sh_degree: int = bounded(0, 0, 3)  # spherical-harmonics degree of the colours
    seed: int = 0  # random seed of the optimizer
    holdout_every: int = 8  # every n-th keyframe is held out for rendering metrics (0: none)
    eval_every: int = 0  # held-out PSNR every n iterations, into OptimizedMap.evaluations (gsplat: eval_steps)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)  # world up (REP 103: z)
    scene_scale_m: float = 0.0  # 0: the median depth of the map points in the views
    lr_means: float = 1.6e-4  # x scene scale, decays to 1% over the run (3DGS)
    lr_scales: float = bounded(5e-3, 0.0)  # Adam learning rate of the log-scales
    lr_quats: float = bounded(1e-3, 0.0)  # Adam learning rate of the rotations
    lr_opacities: float = bounded(5e-2, 0.0)  # Adam learning rate of the opacities
    lr_sh: float = bounded(2.5e-3, 0.0)  # Adam learning rate of the colours
    background: str = "learned"  # learned (one colour, optimized with the gaussians), black or white
    min_map_opacity: float = 0.02  # gaussians below are left out of the dense map
    max_gaussians: int = 300_000  # growth stops at this count (memory and time)
    threads: int = 0  # torch/numba threads (0: all cores)
    modules: ModulesConfig = field(default_factory=ModulesConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    priors: PriorsConfig = field(default_factory=PriorsConfig)
    poses: PoseRefineConfig = field(default_factory=PoseRefineConfig)
    heldout_align: HeldoutAlignConfig = field(default_factory=HeldoutAlignConfig)
    coarse_to_fine: CoarseToFineConfig = field(default_factory=CoarseToFineConfig)
    densify: dict = field(default_factory=dict)  # overrides of the strategy's dataclass fields

    def validate(self) -> None:
        if self.strategy not in ("radar", "vanilla"):
            raise ConfigError(f"strategy must be 'radar' or 'vanilla', got '{self.strategy}'")
        if self.backend not in ("numba", "torch", "gsplat"):
            raise ConfigError(f"backend must be numba, torch or gsplat, got '{self.backend}'")
        if self.background not in ("learned", "black", "white"):
            raise ConfigError(f"background must be learned, black or white, got '{self.background}'")
        if self.iterations < 1 or self.width < 16 or not 0 <= self.sh_degree <= 3 or self.eval_every < 0:
            raise ConfigError("iterations >= 1, width >= 16, 0 <= sh_degree <= 3, eval_every >= 0")

    def active_modules(self) -> ModulesConfig:
        if self.strategy == "vanilla":
            return ModulesConfig(**{f.name: False for f in fields(ModulesConfig)})
        return self.modules

    @staticmethod
    def ablation(step: str) -> ModulesConfig:
        """The modules of ablation row `step` (every module up to and including it)."""
        if step not in ABLATION_STEPS:
            raise ConfigError(f"unknown ablation step '{step}'")
        on = ABLATION_STEPS[1:ABLATION_STEPS.index(step) + 1]
        return ModulesConfig(**{f.name: f.name in on for f in fields(ModulesConfig)})
