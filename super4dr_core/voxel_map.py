"""Accumulated radar map: one point per voxel (running mean), bounded in size."""

from __future__ import annotations

import numpy as np

_OFFSET = 1 << 20  # voxel indices are packed into one int64 key, 21 bits per axis: +-2^20 voxels from the origin


class VoxelMap:
    """Voxel-hash map of points in the odom frame.

    Each voxel keeps the running mean of its points. When more than `max_voxels` are occupied, the voxels farthest
    from the latest sensor position are dropped down to 90 % of `max_voxels` (so that a drive into new ground
    does not pay for that on every scan), and memory stays bounded on long runs. The voxels are kept as arrays
    sorted by a packed int64 key: an insert is a vectorised merge, O(voxels) with no Python loop (a dict of
    200,000 voxels cost 115 ms per 1,500-point scan once full). Scans are merged in batches of at least
    `batch_points` points (a merge costs the same for one scan as for twenty; reading the map merges what is
    pending first): the same running means, and the size bound applies at each merge. Voxel indices must stay
    within +-2^20 of the origin (+-315 km at 0.3 m).
    """

    def __init__(self, voxel_size_m: float = 0.3, max_voxels: int = 200_000, batch_points: int = 16384) -> None:
        if voxel_size_m <= 0 or max_voxels < 1:
            raise ValueError("VoxelMap needs voxel_size_m > 0 and max_voxels >= 1")
        self.voxel_size_m = float(voxel_size_m)
        self.max_voxels = int(max_voxels)
        self.batch_points = int(batch_points)
        self.clear()

    def __len__(self) -> int:
        self._merge()
        return len(self._keys)

    def clear(self) -> None:
        self._keys = np.zeros(0, dtype=np.int64)
        self._sum = np.zeros((0, 3))
        self._count = np.zeros(0, dtype=np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []  # (packed keys, points) of each scan
        self._pending_points = 0
        self._center: np.ndarray | None = None

    def _pack(self, pts: np.ndarray) -> np.ndarray:
        ijk = np.floor(pts / self.voxel_size_m).astype(np.int64)
        if len(ijk) and np.abs(ijk).max() >= _OFFSET:
            raise ValueError(f"points beyond +-{_OFFSET * self.voxel_size_m / 1000:.0f} km of the map origin")
        ijk += _OFFSET
        return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]

    def add(self, points_odom: np.ndarray, sensor_position: np.ndarray | None = None) -> None:
        """Insert (N, 3) points; `sensor_position` (3,) decides which voxels go when the map is full (the latest
        one at the merge)."""
        pts = np.asarray(points_odom, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return
        self._pending.append((self._pack(pts), pts))  # packed now: out of range raises here, not at a later merge
        self._pending_points += len(pts)
        self._center = pts.mean(0) if sensor_position is None else np.asarray(sensor_position, np.float64)
        if self._pending_points >= self.batch_points:
            self._merge()

    def _merge(self) -> None:
        if not self._pending:
            return
        packed = np.concatenate([k for k, _ in self._pending])
        pts = np.concatenate([p for _, p in self._pending])
        self._pending, self._pending_points = [], 0
        keys, inverse = np.unique(packed, return_inverse=True)
        inverse = inverse.reshape(-1)
        sums = np.stack([np.bincount(inverse, weights=pts[:, r], minlength=len(keys)) for r in range(3)], 1)
        counts = np.bincount(inverse, minlength=len(keys))
        pos = np.searchsorted(self._keys, keys)
        found = pos < len(self._keys)
        found[found] = self._keys[pos[found]] == keys[found]
        self._sum[pos[found]] += sums[found]
        self._count[pos[found]] += counts[found]
        new = ~found
        if new.any():  # np.insert at the (sorted) positions keeps the keys sorted
            self._keys = np.insert(self._keys, pos[new], keys[new])
            self._sum = np.insert(self._sum, pos[new], sums[new], axis=0)
            self._count = np.insert(self._count, pos[new], counts[new])
        if len(self._keys) > self.max_voxels:
            self._shrink(self._center)

    def _shrink(self, center: np.ndarray) -> None:
        target = self.max_voxels - self.max_voxels // 10
        d = np.linalg.norm(self.points() - center, axis=1)
        keep = np.sort(np.argpartition(d, target - 1)[:target])  # sorted indices: the keys stay sorted
        self._keys, self._sum, self._count = self._keys[keep], self._sum[keep], self._count[keep]

    def points(self) -> np.ndarray:
        """(M, 3) voxel means."""
        self._merge()
        if len(self._count) == 0:
            return np.zeros((0, 3))
        return self._sum / self._count[:, None]
