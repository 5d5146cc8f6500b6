"""The numba voxel-grid nearest neighbour against scipy's cKDTree (the reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from super4dr_core.odometry.nn_grid import build_grid, query_grid, query_reference


@settings(max_examples=40, deadline=None)
@given(m=st.integers(1, 3000), n=st.integers(1, 300), radius=st.floats(0.05, 5.0), spread=st.floats(0.5, 200.0),
       flat=st.booleans(), seed=st.integers(0, 2**31 - 1))
def test_grid_equals_kdtree(m, n, radius, spread, flat, seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-spread, spread, (m, 3))
    if flat:
        pts[:, 2] *= 0.01  # radar maps are thin in z
    queries = np.vstack([pts[rng.integers(0, m, n)] + rng.normal(scale=radius, size=(n, 3)),
                         rng.uniform(-2 * spread, 2 * spread, (n, 3))])  # some far outside the map
    d_ref, i_ref = query_reference(pts, queries, radius)
    d, i = query_grid(build_grid(pts, radius), queries, radius)
    found = np.isfinite(d_ref)
    np.testing.assert_array_equal(np.isfinite(d), found)
    np.testing.assert_allclose(d[found], d_ref[found], rtol=1e-12)
    # same point, or an equally near one (ties)
    np.testing.assert_allclose(np.linalg.norm(pts[i[found]] - queries[found], axis=1), d_ref[found], rtol=1e-12)
    assert np.all(i[~found] == -1)


def test_larger_cells_than_radius_and_errors():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (500, 3))
    grid = build_grid(pts, 2.0)
    d_ref, _ = query_reference(pts, pts + 0.3, 0.5)
    d, _ = query_grid(grid, pts + 0.3, 0.5)  # a smaller radius on a coarser grid stays exact
    np.testing.assert_allclose(d, d_ref)
    with pytest.raises(ValueError, match="exceeds the grid cell"):
        query_grid(grid, pts, grid.cell_m * 2)
    empty = build_grid(np.zeros((0, 3)), 1.0)
    d, i = query_grid(empty, pts[:3], 1.0)
    assert np.all(np.isinf(d)) and np.all(i == -1)


def test_memory_is_bounded_for_sparse_wide_maps():
    for pts in (np.array([[0.0, 0, 0], [5000.0, 5000, 50]]),
                np.random.default_rng(1).uniform(-3000, 3000, (1000, 3))):
        grid = build_grid(pts, 0.1)
        assert len(grid.cell_start) - 1 <= 4 * len(pts) + 8
        d, _ = query_grid(grid, pts + 0.05, 0.1)
        assert np.all(d < 0.1)


def test_numba_icp_equals_the_python_loop():
    from scipy.spatial.transform import Rotation

    from super4dr_core.geometry import make_pose, transform_points
    from super4dr_core.odometry.geometric import LocalMap, register_points
    from super4dr_core.sim import simple_world

    scans, truth = simple_world.scans(12, seed=2)
    local_map = LocalMap(20)
    for scan, T in zip(scans[:10], truth[:10]):
        local_map.add(transform_points(T, scan.xyz.astype(np.float64)))
    source = scans[11].xyz.astype(np.float64)
    rng = np.random.default_rng(0)
    for _ in range(5):
        T0 = truth[11] @ make_pose(Rotation.from_rotvec(rng.normal(scale=0.02, size=3)).as_matrix(),
                                   rng.normal(scale=0.3, size=3))
        for threshold in (0.5, 1.5):
            fast = register_points(source, local_map, T0, threshold, max_iterations=15, backend="numba")
            ref = register_points(source, local_map, T0, threshold, max_iterations=15, backend="python")
            assert fast.ok and ref.ok and fast.iterations == ref.iterations
            np.testing.assert_allclose(fast.T, ref.T, atol=1e-9)
            assert fast.correspondences == ref.correspondences
            assert fast.rmse_m == pytest.approx(ref.rmse_m, rel=1e-9)
            np.testing.assert_allclose(fast.covariance, ref.covariance, rtol=1e-9, atol=1e-15)
    # far from the map: both report failure
    far = register_points(source + 1000.0, local_map, np.eye(4), 0.5, backend="numba")
    assert not far.ok and not register_points(source + 1000.0, local_map, np.eye(4), 0.5, backend="python").ok


def test_local_map_background_grid_equals_the_synchronous_one():
    """add(..., radius_hint_m) builds the next grid on a worker thread; the registration sees the same map and gives
    the same pose as with the grid built on demand, also when a later search needs a larger radius."""
    from super4dr_core.geometry import transform_points
    from super4dr_core.odometry.geometric import LocalMap, register_points
    from super4dr_core.sim import simple_world

    scans, truth = simple_world.scans(30, seed=3)
    eager, lazy = LocalMap(8), LocalMap(8)  # a short window: scans leave it while the grid is rebuilt
    for k in range(1, 30):
        source = scans[k].xyz.astype(np.float64)
        for threshold in (0.5, 2.0):  # 2.0 exceeds the hinted radius: that grid is rebuilt on demand
            a = register_points(source, eager, truth[k], threshold) if len(eager) else None
            b = register_points(source, lazy, truth[k], threshold) if len(lazy) else None
            if a is not None:
                np.testing.assert_array_equal(a.T, b.T)
                assert a.correspondences == b.correspondences
        points = transform_points(truth[k], source)
        eager.add(points, radius_hint_m=0.5)
        lazy.add(points)
    np.testing.assert_array_equal(eager.points, lazy.points)
    assert len(eager.points) == sum(len(s.xyz) for s in scans[22:30])


def test_local_map_window_is_the_last_scans_in_order(vod_bag):
    """The window buffer (scans copied in once, the oldest leaving by the slice's start, compactions into a new
    buffer) holds exactly the last max_scans scans in order, on real VoD scans of varying size; a view taken
    earlier keeps its points through later adds (a background grid build may still read it)."""
    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry.geometric import LocalMap

    with BagReader(vod_bag) as bag:
        scans = [s.xyz.astype(np.float64) for _, s in zip(range(120), bag.radar_scans("/radar/points"))]
    local_map = LocalMap(25)
    buffers = set()
    for k, xyz in enumerate(scans):
        before = local_map.points
        kept = before.copy()
        local_map.add(xyz, radius_hint_m=1.0 if k % 2 else 0.0)
        buffers.add(id(local_map._buffer))
        np.testing.assert_array_equal(before, kept)
        np.testing.assert_array_equal(local_map.points, np.concatenate(scans[max(0, k - 24):k + 1]))
        assert len(local_map) == min(k + 1, 25) and not local_map.points.flags.writeable
    assert len(buffers) > 2  # it compacted several times
    local_map.clear()
    assert len(local_map) == 0 and local_map.points.shape == (0, 3)


def test_local_map_point_bound_drops_the_oldest_scans(vod_bag):
    """With max_points the window is the longest run of the newest scans (at most max_scans) that fits in the
    bound, on real VoD scans of varying size; a scan larger than the bound is kept alone."""
    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry.geometric import LocalMap

    with BagReader(vod_bag) as bag:
        scans = [s.xyz.astype(np.float64) for _, s in zip(range(80), bag.radar_scans("/radar/points"))]
    bound = 3000
    local_map = LocalMap(25, max_points=bound)
    for k, xyz in enumerate(scans):
        local_map.add(xyz)
        first = k  # the oldest scan that still fits with the newer ones
        while first > max(0, k - 24) and sum(len(s) for s in scans[first - 1:k + 1]) <= bound:
            first -= 1
        np.testing.assert_array_equal(local_map.points, np.concatenate(scans[first:k + 1]))
        assert len(local_map.points) <= bound and len(local_map) == k + 1 - first
    assert len(local_map) < 25  # the bound, not the scan count, set the window
    big = np.zeros((bound + 1, 3))
    local_map.add(big)
    assert len(local_map) == 1 and len(local_map.points) == bound + 1
