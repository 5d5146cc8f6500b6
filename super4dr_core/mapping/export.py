"""Map export: gaussians as PLY (plyfile) and images as PNG; point clouds: super4dr_core.io.ply."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement


def write_gaussians_ply(path: str | Path, params: dict[str, np.ndarray], mask: np.ndarray | None = None) -> None:
    """Gaussians in the 3DGS PLY layout that splat viewers read: x y z, nx ny nz, f_dc_0..2, f_rest_*
    (channel-major), opacity (logit), scale_0..2 (log), rot_0..3 (w x y z). One-channel (thermal) colours are
    written to all three channels."""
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
    import cv2  # deferred: OpenCV

    img = np.clip(np.round(np.asarray(image, np.float64) * 255), 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(path), img)
