"""Fixed-radius nearest neighbours on a uniform voxel grid (numba kernels); `query_reference` (cKDTree) is the
slow, obvious version the tests compare against.

The grid's cell is at least the search radius, so the 27 cells around a query hold every candidate: the result is
exact, not approximate. Built by counting sort in O(M), queried in O(N * points per 27 cells).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

_MAX_CELLS_PER_POINT = 4


@dataclass(frozen=True)
class VoxelGrid:
    """Map points (M, 3) sorted by cell; cell_start (C+1,) offsets; order (M,) maps sorted -> original index."""

    points: np.ndarray
    order: np.ndarray
    cell_start: np.ndarray
    origin: np.ndarray
    dims: np.ndarray
    cell_m: float


def build_grid(points: np.ndarray, min_cell_m: float) -> VoxelGrid:
    """Grid over points (M, 3) with cells >= min_cell_m, enlarged until there are at most 4 M + 8 cells."""
    return build_grid_async(points, min_cell_m)()


def build_grid_async(points: np.ndarray, min_cell_m: float) -> Callable[[], VoxelGrid]:
    """`build_grid` in two parts: the layout (bounds and cell size) now, and a function that sorts the points into
    it and returns the grid. That function only calls a numba kernel that releases the GIL, so a worker thread can
    run it beside Python code with no wait for the interpreter (GIL switches cost up to 5 ms each)."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        empty = VoxelGrid(pts, np.zeros(0, np.int64), np.zeros(2, np.int64), np.zeros(3), np.ones(3, np.int64),
                          float(min_cell_m))
        return lambda: empty
    # deferred: numba kernels (compiled or loaded from the cache on first use)
    from super4dr_core.odometry import _kernels

    lo, hi = _kernels.bounds(pts)
    extent = np.maximum(hi - lo, 1e-6)
    cell = max(float(min_cell_m), float(np.cbrt(np.prod(extent) / (_MAX_CELLS_PER_POINT * len(pts)))))
    dims = np.floor(extent / cell).astype(np.int64) + 1
    while np.prod(dims) > _MAX_CELLS_PER_POINT * len(pts) + 8:
        cell *= 1.25
        dims = np.floor(extent / cell).astype(np.int64) + 1

    def finish() -> VoxelGrid:
        start, order, sorted_pts = _kernels.grid_build(pts, lo, cell, dims)
        return VoxelGrid(sorted_pts, order, start, lo, dims, cell)

    return finish


def query_grid(grid: VoxelGrid, queries: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest map point within radius_m for each query (N, 3): distance (N,) (inf: none) and index (N,) into the
    points the grid was built from (-1: none). radius_m must not exceed the grid's cell."""
    if radius_m > grid.cell_m + 1e-12:
        raise ValueError(f"radius {radius_m} m exceeds the grid cell {grid.cell_m} m")
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    if len(grid.points) == 0:
        return np.full(len(q), np.inf), np.full(len(q), -1, np.int64)
    # deferred: numba kernels (compiled or loaded from the cache on first use)
    from super4dr_core.odometry import _kernels

    dist, j = _kernels.grid_query(grid.points, grid.cell_start, grid.origin, grid.cell_m, grid.dims, q,
                                  float(radius_m))
    return dist, np.where(j >= 0, grid.order[np.maximum(j, 0)], -1)


def query_reference(points: np.ndarray, queries: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The same result with scipy's cKDTree (slow path, for tests)."""
    d, i = cKDTree(points).query(queries, k=1, distance_upper_bound=radius_m)
    return d, np.where(np.isfinite(d), i, -1)
