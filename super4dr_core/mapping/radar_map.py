"""Accumulated radar map: one point per voxel (running mean), bounded in size."""

from __future__ import annotations

import numpy as np


class VoxelMap:
    """Voxel-hash map of points in the odom frame.

    Each voxel keeps the running mean of its points. When more than `max_voxels` are occupied, the voxels farthest
    from the latest sensor position are dropped, so memory stays bounded on long runs.
    """

    def __init__(self, voxel_size_m: float = 0.3, max_voxels: int = 200_000) -> None:
        if voxel_size_m <= 0 or max_voxels < 1:
            raise ValueError("VoxelMap needs voxel_size_m > 0 and max_voxels >= 1")
        self.voxel_size_m = float(voxel_size_m)
        self.max_voxels = int(max_voxels)
        self._index: dict[tuple[int, int, int], int] = {}
        self._sum = np.zeros((0, 3))
        self._count = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._index)

    def clear(self) -> None:
        self._index.clear()
        self._sum = np.zeros((0, 3))
        self._count = np.zeros(0, dtype=np.int64)

    def add(self, points_odom: np.ndarray, sensor_position: np.ndarray | None = None) -> None:
        """Insert (N, 3) points; `sensor_position` (3,) decides which voxels go when the map is full."""
        pts = np.asarray(points_odom, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return
        keys = np.floor(pts / self.voxel_size_m).astype(np.int64)
        uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
        sums = np.zeros((len(uniq), 3))
        np.add.at(sums, inverse.reshape(-1), pts)
        counts = np.bincount(inverse.reshape(-1), minlength=len(uniq))
        slots = np.empty(len(uniq), dtype=np.int64)
        new_rows = []
        for i, key in enumerate(map(tuple, uniq.tolist())):
            slot = self._index.get(key)
            if slot is None:
                slot = len(self._count) + len(new_rows)
                self._index[key] = slot
                new_rows.append(i)
            slots[i] = slot
        if new_rows:
            self._sum = np.concatenate([self._sum, np.zeros((len(new_rows), 3))])
            self._count = np.concatenate([self._count, np.zeros(len(new_rows), dtype=np.int64)])
        np.add.at(self._sum, slots, sums)
        np.add.at(self._count, slots, counts)
        if len(self._index) > self.max_voxels:
            self._shrink(pts.mean(0) if sensor_position is None else np.asarray(sensor_position, np.float64))

    def _shrink(self, center: np.ndarray) -> None:
        pts = self.points()
        keep = np.argsort(np.linalg.norm(pts - center, axis=1))[: self.max_voxels]
        keep.sort()
        keys = list(self._index.keys())
        slots = np.fromiter(self._index.values(), dtype=np.int64, count=len(keys))
        remap = -np.ones(len(self._count), dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        self._index = {k: int(remap[s]) for k, s in zip(keys, slots) if remap[s] >= 0}
        self._sum = self._sum[keep]
        self._count = self._count[keep]

    def points(self) -> np.ndarray:
        """(M, 3) voxel means."""
        if len(self._count) == 0:
            return np.zeros((0, 3))
        return self._sum / self._count[:, None]
