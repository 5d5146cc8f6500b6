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


def write_points_colors_ply(path: str | Path, points: np.ndarray, colors: np.ndarray) -> None:
    """(N, 3) points with colours in [0, 1] ((N, 3) or (N, 1)) as a binary PLY with uchar red/green/blue."""
    from plyfile import PlyData, PlyElement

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
    from plyfile import PlyData

    v = PlyData.read(str(path))["vertex"]
    pts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    return pts, np.stack([v["red"], v["green"], v["blue"]], axis=1).astype(np.float64) / 255.0


def write_gaussians_ply(path: str | Path, params: dict[str, np.ndarray], mask: np.ndarray | None = None) -> None:
    """Gaussians in the 3DGS PLY layout that splat viewers read: x y z, nx ny nz, f_dc_0..2, f_rest_*
    (channel-major), opacity (logit), scale_0..2 (log), rot_0..3 (w x y z). One-channel (thermal) colours are
    written to all three channels."""
    from plyfile import PlyData, PlyElement

    sel = slice(None) if mask is None else np.asarray(mask, bool)
    means = np.asarray(params["means"])[sel]
    sh0 = np.asarray(params["sh0"])[sel]  # (N, 1, C)
    shN = np.asarray(params["shN"])[sel]  # (N, K-1, C)
    if sh0.shape[-1] == 1:
        sh0, shN = np.repeat(sh0, 3, -1), np.repeat(shN, 3, -1)
    rest = shN.transpose(0, 2, 1).reshape(len(means), -1)
    names = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
             + [f"f_rest_{i}" for i in range(rest.shape[1])]
             + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    cols = [means, np.zeros_like(means), sh0[:, 0, :3], rest, np.asarray(params["opacities"])[sel][:, None],
            np.asarray(params["scales"])[sel], np.asarray(params["quats"])[sel]]
    data = np.concatenate(cols, 1).astype(np.float32)
    v = np.empty(len(means), dtype=[(n, "f4") for n in names])
    for i, n in enumerate(names):
        v[n] = data[:, i]
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))


def read_gaussians_ply(path: str | Path) -> dict[str, np.ndarray]:
    """The inverse of write_gaussians_ply (three colour channels)."""
    from plyfile import PlyData

    v = PlyData.read(str(path))["vertex"]
    names = v.data.dtype.names
    col = lambda *ns: np.stack([np.asarray(v[n], np.float32) for n in ns], 1)
    rest = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n.rsplit("_", 1)[1]))
    k = len(rest) // 3
    shN = col(*rest).reshape(-1, 3, k).transpose(0, 2, 1) if k else np.zeros((len(v.data), 0, 3), np.float32)
    return {"means": col("x", "y", "z"), "sh0": col("f_dc_0", "f_dc_1", "f_dc_2")[:, None, :], "shN": shN,
            "opacities": np.asarray(v["opacity"], np.float32), "scales": col("scale_0", "scale_1", "scale_2"),
            "quats": col("rot_0", "rot_1", "rot_2", "rot_3")}


def write_png(path: str | Path, image: np.ndarray) -> None:
    """An (H, W, C) image in [0, 1] (C = 1 or 3) as PNG."""
    import cv2

    img = np.clip(np.round(np.asarray(image, np.float64) * 255), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(path), img)
