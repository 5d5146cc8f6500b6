"""The camera model: a pinhole rendered by ray casting the world, with ground-truth depth, normals, sky mask
and object ids; optional night, fog and a thermal-like single channel."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from super4dr_core.sim.config import CameraConfig
from super4dr_core.sim.rays import PinholeGrid, cast
from super4dr_core.sim.world import GROUND, MATERIALS, SKY, MaterialId, Primitives, Roads

__all__ = ["THERMAL_RANGE_K", "CameraFrame", "CameraModel"]

THERMAL_RANGE_K = (270.0, 310.0)  # mono8 0..255 spans this
_TEMPS = np.array([MATERIALS[m].temperature_k for m in MaterialId])
_SUN = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])


@dataclass
class CameraFrame:
    """One rendered image and its ground truth (optical frame: x right, y down, z forward).

    image: (H, W, 3) uint8 RGB, or (H, W) uint8 thermal; depth: (H, W) float32 z-depth in m, +inf for sky
    (REP 118); normals: (H, W, 3) float32 unit normals in the camera frame (0 for sky); sky: (H, W) bool;
    object_id: (H, W) int32 (0 ground, -1 sky).
    """

    stamp_ns: int
    image: np.ndarray
    depth: np.ndarray
    normals: np.ndarray
    sky: np.ndarray
    object_id: np.ndarray


class CameraModel:
    def __init__(self, config: CameraConfig) -> None:
        config.validate()
        self.config = config
        f = 0.5 * config.width / np.tan(np.radians(config.hfov_deg) / 2)
        self.K = np.array([[f, 0.0, config.width / 2], [0.0, f, config.height / 2], [0.0, 0.0, 1.0]])
        self.grid = PinholeGrid(self.K, config.width, config.height)
        self._dirs = self.grid.directions()

    @property
    def encoding(self) -> str:
        return "mono8" if self.config.mode == "thermal" else "rgb8"

    def render(self, stamp_ns: int, T_world_camera: np.ndarray, prims: Primitives, roads: Roads,
               rng: np.random.Generator) -> CameraFrame:
        from super4dr_core.sim import _shade  # deferred: numba kernels (compiled or loaded from the cache on first use)

        c = self.config
        hits = cast(T_world_camera, self.grid, prims, c.max_depth_m, dirs_sensor=self._dirs)
        forward = T_world_camera[:3, 2].copy()
        out = _shade.shade(hits.t, hits.index, hits.normal, hits.point, hits.direction, forward,
                           np.ascontiguousarray(prims.center), np.cos(prims.yaw), np.sin(prims.yaw),
                           np.ascontiguousarray(prims.half), prims.material, np.ascontiguousarray(prims.color),
                           _TEMPS, roads.segment_table, roads.lot_table, roads.slot_width_m, _SUN, c.night,
                           float(c.fog_visibility_m), c.mode == "thermal")
        if c.mode == "thermal":
            lo, hi = THERMAL_RANGE_K
            img = (out[..., 0] - lo) / (hi - lo)
        else:
            img = out
        noise = c.noise * (3.0 if c.night else 1.0)
        if noise > 0:
            img = img + rng.normal(0.0, noise, img.shape)
        image = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
        sky = hits.index == SKY
        R = T_world_camera[:3, :3]
        depth = (hits.t * self._dirs[..., 2]).astype(np.float32)
        depth[sky] = np.inf
        normals = (hits.normal @ R).astype(np.float32)
        oid = np.where(hits.index >= 0, prims.object_id[np.maximum(hits.index, 0)], 0)
        oid = np.where(sky, -1, np.where(hits.index == GROUND, 0, oid)).astype(np.int32)
        return CameraFrame(stamp_ns, image, depth, normals, sky, oid)
