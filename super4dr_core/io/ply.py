"""Point clouds as PLY via plyfile (the odometry's map, the optimizer's dense map, the simulator's reference)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement


def write_points_ply(path: str | Path, points: np.ndarray, *, binary: bool = True) -> None:
    """Write (N, 3) points as a PLY vertex list (float32 x, y, z)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    vertex = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    PlyData([PlyElement.describe(vertex, "vertex")], text=not binary).write(str(path))


def read_points_ply(path: str | Path) -> np.ndarray:
    v = PlyData.read(str(path))["vertex"]
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)


def write_points_colors_ply(path: str | Path, points: np.ndarray, colors: np.ndarray) -> None:
    """(N, 3) points with colours in [0, 1] ((N, 3) or (N, 1)) as a binary PLY with uchar red/green/blue."""
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    c = np.asarray(colors, np.float64).reshape(len(pts), -1)
    if c.shape[1] == 1:
        c = np.repeat(c, 3, 1)
    rgb = np.clip(np.round(c[:, :3] * 255), 0, 255).astype(np.uint8)
    v = np.empty(len(pts), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"),
                                  ("blue", "u1")])
    v["x"], v["y"], v["z"] = pts.T
    v["red"], v["green"], v["blue"] = rgb.T
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))


def read_points_colors_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and (N, 3) colours in [0, 1] of a PLY written by `write_points_colors_ply`."""
    v = PlyData.read(str(path))["vertex"]
    pts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    return pts, np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.float64) / 255.0


def read_reference_map(folder: str | Path) -> np.ndarray | None:
    """The reference map (`reference_map.ply`: a survey LiDAR's, the simulator's) of a recording or spool folder;
    None when it has none."""
    path = Path(folder) / "reference_map.ply"
    return read_points_ply(path) if path.exists() else None
