"""Trajectory files: TUM (stamp x y z qx qy qz qw) and KITTI (12 values of the 3x4 pose per line)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from super4dr_core.errors import TrajectoryFormatError
from super4dr_core.geometry import pose_from_xyz_quat, pose_to_xyz_quat
from super4dr_core.types import Trajectory


def write_tum(traj: Trajectory, path: str | Path) -> None:
    lines = []
    for s, T in zip(traj.stamps_ns, traj.poses):
        t, q = pose_to_xyz_quat(T)
        lines.append(f"{int(s) // 1_000_000_000}.{int(s) % 1_000_000_000:09d} "
                     + " ".join(f"{v:.9f}" for v in (*t, *q)))
    Path(path).write_text("\n".join(lines) + ("\n" if lines else ""))


def write_kitti(traj: Trajectory, path: str | Path) -> None:
    rows = [" ".join(f"{v:.9e}" for v in T[:3, :].reshape(-1)) for T in traj.poses]
    Path(path).write_text("\n".join(rows) + ("\n" if rows else ""))


def _rows(path: Path, width: int, fmt: str) -> np.ndarray:
    if not path.exists():
        raise TrajectoryFormatError(f"trajectory file not found: {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != width:
            raise TrajectoryFormatError(f"{path}:{lineno}: {fmt} lines have {width} values, found {len(parts)}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError as err:
            raise TrajectoryFormatError(f"{path}:{lineno}: not a number in '{line}'") from err
    if not rows:
        raise TrajectoryFormatError(f"{path}: no poses")
    return np.asarray(rows)


def read_tum(path: str | Path) -> Trajectory:
    rows = _rows(Path(path), 8, "TUM")
    stamps = np.round(rows[:, 0] * 1e9).astype(np.int64)
    poses = np.stack([pose_from_xyz_quat(r[1:4], r[4:8]) for r in rows])
    return Trajectory(stamps, poses)


def read_kitti(path: str | Path, *, period_s: float = 0.1) -> Trajectory:
    """KITTI poses carry no stamps: frame i gets i * period_s."""
    rows = _rows(Path(path), 12, "KITTI")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return Trajectory(np.arange(len(rows), dtype=np.int64) * int(period_s * 1e9), poses)


def read_trajectory(path: str | Path) -> Trajectory:
    """TUM or KITTI, told apart by the number of values per line."""
    path = Path(path)
    if not path.exists():
        raise TrajectoryFormatError(f"trajectory file not found: {path}")
    first = next((ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")), "")
    n = len(first.replace(",", " ").split())
    if n == 8:
        return read_tum(path)
    if n == 12:
        return read_kitti(path)
    raise TrajectoryFormatError(f"{path}: {n} values per line is neither TUM (8) nor KITTI (12)")
