"""Map export: PLY point clouds via plyfile."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_points_ply(path: str | Path, points: np.ndarray, *, binary: bool = True) -> None:
    """Write (N, 3) points as a PLY vertex list (float32 x, y, z)."""
    from plyfile import PlyData, PlyElement

    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    vertex = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    PlyData([PlyElement.describe(vertex, "vertex")], text=not binary).write(str(path))


def read_points_ply(path: str | Path) -> np.ndarray:
    from plyfile import PlyData

    v = PlyData.read(str(path))["vertex"]
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
