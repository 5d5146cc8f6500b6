"""Config of odom_node: the pipeline's config plus the node's own input settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from super4dr_core.pipeline import PipelineConfig


@dataclass
class InputConfig:
    # sensor_data: best effort, depth 5 (the usual for sensor drivers); reliable: reliable, depth 100
    qos: Literal["sensor_data", "reliable"] = "sensor_data"


@dataclass
class OdomNodeConfig(PipelineConfig):
    input: InputConfig = field(default_factory=InputConfig)
