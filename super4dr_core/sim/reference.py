"""The reference map: what a survey LiDAR on the platform would map of the static world (moving objects left
out), voxel-averaged; the ground truth for map metrics (Chamfer, F-score)."""

from __future__ import annotations

import numpy as np

from super4dr_core.sim.config import ReferenceConfig
from super4dr_core.sim.rays import SphericalGrid, cast
from super4dr_core.sim.world import SKY, World

__all__ = ["reference_map", "voxel_average"]


def voxel_average(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Mean point of each occupied voxel, in voxel-key order (deterministic)."""
    if len(points) == 0:
        return points.reshape(0, 3)
    ijk = np.floor(points / voxel_m).astype(np.int64) + (1 << 20)  # +-100 km at 0.1 m in 21 bits per axis
    keys = (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, weights=points[:, a], minlength=len(counts)) for a in range(3)], 1)
    return sums / counts[:, None]


def reference_map(world: World, T_world_base: np.ndarray, config: ReferenceConfig) -> np.ndarray:
    """(N, 3) world points: sweeps from the poses T_world_base (K, 4, 4), one every config.spacing_m."""
    c = config
    grid = SphericalGrid.from_fov(360.0, c.azimuth_res_deg, c.elevation_min_deg, c.elevation_max_deg,
                                  (c.elevation_max_deg - c.elevation_min_deg) / max(c.beams - 1, 1))
    dirs = grid.directions()
    pos = T_world_base[:, :3, 3]
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    picks = np.unique(np.searchsorted(travelled, np.arange(0.0, travelled[-1] + 1e-9, c.spacing_m)))
    mount = np.eye(4)
    mount[2, 3] = c.mount_height_m
    chunks = []
    for k in picks:
        hits = cast(T_world_base[min(k, len(pos) - 1)] @ mount, grid, world.static, c.max_range_m, dirs_sensor=dirs)
        keep = (hits.index != SKY) & (hits.t < c.max_range_m)
        chunks.append(voxel_average(hits.point[keep], c.voxel_m))
    return voxel_average(np.concatenate(chunks), c.voxel_m) if chunks else np.zeros((0, 3))
