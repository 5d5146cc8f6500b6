"""Geometric radar odometry: scan-to-local-map registration by distance-weighted Kabsch iterations.

The paper's teacher (Eq. 12-13): nearest neighbours, weights w_i = (d_max - d_i) / d_max, weighted Kabsch, from a
motion-model guess. Here d_max is an adaptive correspondence threshold (as in KISS-ICP), which turns the weight into
a robust triangular kernel for the outliers of sparse radar.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import numpy as np

from super4dr_core.geometry import rotation_angle_rad, transform_points, weighted_kabsch
from super4dr_core.odometry.config import PreprocessConfig, RegistrationConfig
from super4dr_core.odometry.nn_grid import VoxelGrid, build_grid, build_grid_async, query_grid


def preprocess_mask(xyz: np.ndarray, config: PreprocessConfig) -> np.ndarray:
    """Range and height filters; True for kept points."""
    rng = np.linalg.norm(xyz, axis=1)
    return (
        (rng >= config.min_range_m)
        & (rng <= config.max_range_m)
        & (xyz[:, 2] >= config.min_height_m)
        & (xyz[:, 2] <= config.max_height_m)
    )


VOXEL_LADDER_M = (0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)


def voxel_subsample(xyz: np.ndarray, voxel_m: float, backend: Literal["numba", "numpy"] = "numba") -> np.ndarray:
    """Indices (sorted) of one point per occupied voxel of edge voxel_m: the first in input order (KISS-ICP).
    backend "numba" (a hash of the voxel keys, 0.04 ms for 5,000 points) or "numpy" (`np.unique` over packed keys,
    the reference: the same indices)."""
    if backend == "numba":
        from super4dr_core.odometry._kernels import voxel_first  # deferred: numba kernels

        return voxel_first(np.ascontiguousarray(xyz), xyz.dtype.type(voxel_m))
    keys = np.floor(xyz / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]  # one int64 per voxel: a 1-D unique
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


class PointBudget:
    """Thin dense scans to at most `max_points` by voxel subsampling, the voxel the smallest of VOXEL_LADDER_M that
    fits (searched from the last scan's, which a steady sensor keeps); scans within the budget pass unchanged.
    max_points 0: no budget."""

    def __init__(self, max_points: int) -> None:
        self.max_points = max_points
        self._rung = 0
        self.voxel_m = 0.0  # the voxel of the last scan (0: it passed unchanged)

    def __call__(self, xyz: np.ndarray) -> np.ndarray:
        """Indices of the kept points."""
        if not self.max_points or len(xyz) <= self.max_points:
            self.voxel_m = 0.0
            return np.arange(len(xyz))
        rung = self._rung
        keep = voxel_subsample(xyz, VOXEL_LADDER_M[rung])
        if len(keep) <= self.max_points:  # fits: try finer voxels while they still fit
            while rung > 0:
                finer = voxel_subsample(xyz, VOXEL_LADDER_M[rung - 1])
                if len(finer) > self.max_points:
                    break
                rung, keep = rung - 1, finer
        else:  # too many: coarser until it fits (the coarsest rung, then every k-th point)
            while len(keep) > self.max_points and rung < len(VOXEL_LADDER_M) - 1:
                rung += 1
                keep = voxel_subsample(xyz, VOXEL_LADDER_M[rung])
            if len(keep) > self.max_points:
                keep = keep[np.linspace(0, len(keep) - 1, self.max_points).astype(np.int64)]
        self._rung = rung
        self.voxel_m = VOXEL_LADDER_M[rung]
        return keep


@dataclass
class RegistrationResult:
    """T_map_scan after registration, with the correspondence statistics and a 6x6 covariance (x y z rx ry rz)."""

    T: np.ndarray
    correspondences: int
    iterations: int
    rmse_m: float
    covariance: np.ndarray
    ok: bool


def register_points(
    source: np.ndarray,
    local_map: LocalMap,
    T_init: np.ndarray,
    threshold_m: float,
    *,
    max_iterations: int = 10,
    convergence_m: float = 0.01,
    min_correspondences: int = 8,
    backend: Literal["numba", "python"] = "numba",
) -> RegistrationResult:
    """Align source (N, 3) to the local map starting at T_init (4, 4).

    Iterations: nearest neighbours within threshold_m, weights (threshold - d) / threshold, weighted Kabsch; until
    the step is below convergence_m (rotation counted at threshold_m). `backend="python"` is the reference loop,
    `"numba"` the same loop compiled (the tests hold them equal).
    """
    source = np.ascontiguousarray(source, dtype=np.float64)
    if backend == "numba":
        # deferred: numba kernels (compiled or loaded from the cache on first use)
        from super4dr_core.odometry import _kernels

        grid = local_map.grid(threshold_m)
        T, n_corr, it, rmse, ok = _kernels.icp(source, grid.points, grid.cell_start, grid.origin, grid.cell_m,
                                              grid.dims, T_init, float(threshold_m), int(max_iterations),
                                              float(convergence_m), int(min_correspondences))
        if not ok:
            return RegistrationResult(T, int(n_corr), int(it), np.inf, np.eye(6), False)
    else:
        T, n_corr, it, rmse, ok = _register_python(source, local_map, T_init, threshold_m, max_iterations,
                                                   convergence_m, min_correspondences)
        if not ok:
            return RegistrationResult(T, n_corr, it, np.inf, np.eye(6), False)
    moved = transform_points(T, source)
    d, nearest = local_map.query(moved, threshold_m)
    valid = np.isfinite(d)
    cov = _covariance(moved[valid], nearest[valid], (threshold_m - d[valid]) / threshold_m)
    return RegistrationResult(T, int(np.count_nonzero(valid)), int(it), float(rmse), cov,
                              bool(np.count_nonzero(valid) >= min_correspondences))


def _register_python(source, local_map, T_init, threshold_m, max_iterations, convergence_m, min_correspondences):
    T = T_init.copy()
    it, n_corr, rmse = 0, 0, np.inf
    for it in range(1, max_iterations + 1):
        moved = transform_points(T, source)
        d, nearest = local_map.query(moved, threshold_m)
        valid = np.isfinite(d)
        n_corr = int(np.count_nonzero(valid))
        if n_corr < min_correspondences:
            return T, n_corr, it, np.inf, False
        w = (threshold_m - d[valid]) / threshold_m  # Eq. 12 with d_max = threshold
        dT = weighted_kabsch(moved[valid], nearest[valid], w)
        T = dT @ T
        rmse = float(np.sqrt(np.average(d[valid] ** 2, weights=w)))
        step = np.linalg.norm(dT[:3, 3]) + rotation_angle_rad(dT[:3, :3]) * threshold_m
        if step < convergence_m:
            break
    return T, n_corr, it, rmse, True


def _covariance(moved: np.ndarray, target: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Gauss-Newton covariance sigma^2 (J^T W J)^-1 of a left perturbation (t, rotation vector)."""
    if len(moved) < 6:
        return np.eye(6)
    r = moved - target
    J = np.zeros((len(moved), 3, 6))
    J[:, :, :3] = np.eye(3)
    J[:, 0, 4], J[:, 0, 5] = moved[:, 2], -moved[:, 1]  # -skew(p)
    J[:, 1, 3], J[:, 1, 5] = -moved[:, 2], moved[:, 0]
    J[:, 2, 3], J[:, 2, 4] = moved[:, 1], -moved[:, 0]
    H = np.einsum("n,nki,nkj->ij", w, J, J)
    dof = max(w.sum() - 6.0, 1.0)
    sigma2 = float((w * (r**2).sum(1)).sum() / dof)
    try:
        return max(sigma2, 1e-6) * np.linalg.inv(H + 1e-9 * np.eye(6))
    except np.linalg.LinAlgError:
        return np.eye(6)


class AdaptiveThreshold:
    """Correspondence threshold: threshold_sigmas x the RMS deviation of the motion model from the registered
    poses (KISS-ICP's idea), the rotation part counted at the scan's median range."""

    def __init__(self, config: RegistrationConfig) -> None:
        self.cfg = config
        self.sse = 0.0
        self.samples = 0

    def value(self, planar: bool = False, spacing_m: float = 0.0) -> float:
        """The threshold; `planar` scans (no elevation) use the floor `min_threshold_planar_m`; a scan thinned to
        a point spacing `spacing_m` (PointBudget's voxel) raises the floor to twice it, so that the thinned
        points still find their neighbours."""
        if self.samples == 0:
            return self.cfg.initial_threshold_m
        sigma = np.sqrt(self.sse / self.samples)
        floor = self.cfg.min_threshold_planar_m if planar else self.cfg.min_threshold_m
        floor = min(max(floor, 2.0 * spacing_m), self.cfg.max_threshold_m)
        return float(np.clip(self.cfg.threshold_sigmas * sigma, floor, self.cfg.max_threshold_m))

    def update(self, T_deviation: np.ndarray, max_range_m: float) -> None:
        theta = rotation_angle_rad(T_deviation[:3, :3])
        dev = 2.0 * max_range_m * np.sin(theta / 2.0) + np.linalg.norm(T_deviation[:3, 3])
        if dev > self.cfg.min_motion_m or self.samples == 0:
            self.sse += dev * dev
            self.samples += 1


class LocalMap:
    """The last `max_scans` registered scans in the odom frame, searchable by fixed-radius nearest neighbour; with
    `max_points` > 0 the oldest scans also leave while the window holds more points than that (the newest scan
    always stays): dense radars get a shorter window of the same density, and the search and grid costs a bound.

    The points are kept in one buffer, the window a contiguous slice of it in scan order: a scan is copied in once
    (no concatenation of the window per scan: 0.8 ms at 120k points), the oldest leave by moving the slice's start,
    and a full buffer is compacted into a new one (earlier slices stay valid for whoever still reads them).
    The voxel grid over them is rebuilt after each added scan (O(points): about 7 ms at 200k points, the window
    of 5,000-point scans). With `add(..., radius_hint_m=r)` the points are sorted into it on a worker thread (a
    numba kernel that releases the GIL), off the critical path: while the node publishes and waits for the next
    scan; `grid()` only waits for it if it has not finished. The result is the same grid either way.
    """

    def __init__(self, max_scans: int, max_points: int = 0) -> None:
        self.max_scans = int(max_scans)
        self.max_points = int(max_points)
        self._sizes: deque[int] = deque()  # points of each scan in the window, oldest first
        self._buffer = np.zeros((0, 3))
        self._start = self._end = 0  # the window: _buffer[_start:_end]
        self._grid: VoxelGrid | None = None
        self._pending: Future | None = None

    def __len__(self) -> int:
        return len(self._sizes)

    def clear(self) -> None:
        self._sizes.clear()
        self._buffer = np.zeros((0, 3))
        self._start = self._end = 0
        self._grid, self._pending = None, None

    def add(self, points_odom: np.ndarray, radius_hint_m: float = 0.0) -> None:
        """Append a scan (the oldest leaves past max_scans); radius_hint_m > 0: build the grid for searches up to
        that radius in the background now."""
        pts = np.asarray(points_odom, dtype=np.float64).reshape(-1, 3)
        # a background build may still read the window: nothing below writes into it (the new scan goes after
        # its end, a compaction into a new buffer)
        # the oldest leave until the new scan fits in both bounds (or the window is empty)
        while self._sizes and (len(self._sizes) >= self.max_scans
                               or (self.max_points and self._end - self._start + len(pts) > self.max_points)):
            self._start += self._sizes.popleft()
        if self._end + len(pts) > len(self._buffer):  # compact into a new buffer with room for twice the window
            live = self._buffer[self._start:self._end]
            buffer = np.empty((max(2 * (len(live) + len(pts)), 1024), 3))
            buffer[:len(live)] = live
            self._buffer, self._start, self._end = buffer, 0, len(live)
        self._buffer[self._end:self._end + len(pts)] = pts
        self._end += len(pts)
        self._sizes.append(len(pts))
        self._grid, self._pending = None, None
        if radius_hint_m > 0:
            self._pending = _builder().submit(build_grid_async(self.points, radius_hint_m))

    def _collect(self) -> None:
        if self._pending is not None:
            self._grid = self._pending.result()
            self._pending = None

    @property
    def points(self) -> np.ndarray:
        """The window's points (M, 3), oldest scan first (a read-only view)."""
        view = self._buffer[self._start:self._end]
        view.flags.writeable = False
        return view

    def grid(self, radius_m: float) -> VoxelGrid:
        """The voxel grid over the window, usable for searches up to radius_m."""
        self._collect()
        if self._grid is None or self._grid.cell_m < radius_m:
            self._grid = build_grid(self.points, radius_m)
        return self._grid

    def query(self, points: np.ndarray, max_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Distance (N,) to the nearest map point (inf beyond max_distance_m) and that point (N, 3)."""
        d, idx = query_grid(self.grid(max_distance_m), points, max_distance_m)
        return d, self.points[np.maximum(idx, 0)]


_BUILDER: ThreadPoolExecutor | None = None


def _builder() -> ThreadPoolExecutor:
    """One worker thread per process for the local maps' background grid builds."""
    global _BUILDER
    if _BUILDER is None:
        _BUILDER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="super4dr-local-map")
    return _BUILDER
