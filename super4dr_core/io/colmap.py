"""COLMAP binary model readers (cameras.bin, points3D.bin), per the COLMAP format documentation."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from super4dr_core.errors import Super4DRError

__all__ = ["read_cameras_binary", "read_points3d_binary"]

# model id -> (name, number of parameters)
CAMERA_MODELS = {0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
                 4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
                 8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12)}


def _read(f, fmt: str):
    size = struct.calcsize("<" + fmt)
    data = f.read(size)
    if len(data) != size:
        raise Super4DRError("COLMAP file is truncated")
    return struct.unpack("<" + fmt, data)


def read_cameras_binary(path: str | Path) -> dict[int, dict]:
    """{camera id: {model, width, height, params}}."""
    out = {}
    with open(path, "rb") as f:
        (n,) = _read(f, "Q")
        for _ in range(n):
            cam_id, model, width, height = _read(f, "iiQQ")
            if model not in CAMERA_MODELS:
                raise Super4DRError(f"unknown COLMAP camera model {model} in {path}")
            name, k = CAMERA_MODELS[model]
            out[cam_id] = {"model": name, "width": width, "height": height, "params": np.array(_read(f, "d" * k))}
    return out


def read_points3d_binary(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3) float64, rgb (N, 3) uint8) of a points3D.bin."""
    xyz, rgb = [], []
    with open(path, "rb") as f:
        (n,) = _read(f, "Q")
        for _ in range(n):
            vals = _read(f, "QdddBBBd")
            xyz.append(vals[1:4])
            rgb.append(vals[4:7])
            (track,) = _read(f, "Q")
            f.seek(8 * track, 1)  # (image id, point2D idx) int32 pairs
    return np.asarray(xyz, np.float64).reshape(-1, 3), np.asarray(rgb, np.uint8).reshape(-1, 3)
