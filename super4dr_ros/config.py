"""Config of odom_node: the pipeline's config plus the node's own input settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from msg_adapters.fields import FieldConfig
from super4dr_core.config import bounded
from super4dr_core.errors import ConfigError
from super4dr_core.frames import ExtrinsicsConfig, FramesConfig, radar_extrinsic_names
from super4dr_core.mapping.config import GatherConfig, MapOptimizerConfig, PoseRefineConfig
from super4dr_core.pipeline import PipelineConfig


@dataclass
class InputConfig:
    # sensor_data: best effort (depth 5, the sensor drivers' usual; odom_node: depth 1, the newest scan); reliable:
    # reliable, keep all (every scan in order, however far behind)
    qos: Literal["sensor_data", "reliable"] = "sensor_data"
    # several radars: one PointCloud2 topic each (empty: the one radar on `radar/points`, at extrinsics.base_radar)
    topics: list[str] = field(default_factory=list)
    # the extrinsic of each topic's radar, by name (e.g. base_radar_2 base_radar_3 of a recording's
    # extrinsics.yaml; empty: base_radar_1 .. base_radar_K in the order of input.topics)
    extrinsics: list[str] = field(default_factory=list)

    def validate(self) -> None:
        if len(set(self.topics)) != len(self.topics):
            raise ConfigError(f"input.topics: each topic once, got {self.topics}")
        try:
            self.radar_extrinsics()
        except ConfigError as err:
            raise ConfigError(f"input.topics / input.extrinsics: {err}") from None

    def radar_extrinsics(self) -> list[str]:
        """Several radars: the extrinsic of each topic (empty for the one radar)."""
        return radar_extrinsic_names(len(self.topics), self.extrinsics) if self.topics else []


@dataclass
class OdomNodeConfig(PipelineConfig):
    input: InputConfig = field(default_factory=InputConfig)
    heap_trim_period_s: float = bounded(1.0, 0.0)  # free heap pages back to the system this often (glibc; 0: off)
    heap_trim_growth_mb: float = bounded(16.0, 0.0)  # trim only when RSS grew this much since the last (0: always)


@dataclass
class MapNodeInputConfig:
    qos: Literal["sensor_data", "reliable"] = "sensor_data"  # sensor_data: best effort, depth 5; reliable: keep all
    image_transport: Literal["raw", "compressed", "both"] = "both"  # camera/image_raw and/or .../compressed


def node_optimizer_config() -> MapOptimizerConfig:
    """The node's optimizer defaults: the library's, with the keyframe pose refinement on for the rotation only. The
    node's poses are the odometry's, whose translation (Doppler velocity, scan registration) beats what the images'
    gradients make of it, while its rotation is the noisier part (docs/mapping.md, 2026-12-25, evening)."""
    return MapOptimizerConfig(poses=PoseRefineConfig(enabled=True, lr_translation=0.0))


@dataclass
class MapNodeConfig:
    """Parameters of map_optimizer_node (node super4dr_map_optimizer); dotted names mirror these fields."""

    frames: FramesConfig = field(default_factory=FramesConfig)
    extrinsics: ExtrinsicsConfig = field(default_factory=ExtrinsicsConfig)
    fields: FieldConfig = field(default_factory=FieldConfig)
    input: MapNodeInputConfig = field(default_factory=MapNodeInputConfig)
    keyframes: GatherConfig = field(default_factory=GatherConfig)
    # keyframes and scans land here as they arrive (created with the first; resumed on restart)
    spool_dir: str = "$ROS_HOME/super4dr/map_optimizer/spool"
    # the spool's bound on disk: past it the oldest radar scans are deleted, then the oldest keyframes (0: none)
    spool_max_bytes: int = bounded(2_000_000_000, 0)
    output_dir: str = "$ROS_HOME/super4dr/map_optimizer"  # each optimization job writes <output_dir>/job_<n>/
    map_voxel_m: float = bounded(0.3, 0.01)  # the radar map handed to the optimizer (as odom_node's map)
    max_keyframes: int = bounded(0, 0)  # keyframes given to a job (evenly picked; 0: all)
    status_period_s: float = bounded(1.0, 0.05)  # ~/status and /diagnostics published this often (s)
    optimizer: MapOptimizerConfig = field(default_factory=node_optimizer_config)
