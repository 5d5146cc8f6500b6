"""Voxel map: voxel means, bounded size, PLY export."""

from __future__ import annotations

import numpy as np
import pytest

from super4dr_core.io.ply import read_points_ply, write_points_ply
from super4dr_core.voxel_map import VoxelMap


def test_voxel_means_and_merging():
    m = VoxelMap(voxel_size_m=1.0)
    m.add(np.array([[0.2, 0.2, 0.2], [0.4, 0.4, 0.4], [5.5, 0.5, 0.5]]))
    m.add(np.array([[0.6, 0.6, 0.6]]))
    pts = m.points()
    assert len(m) == 2
    np.testing.assert_allclose(sorted(pts[:, 0]), [0.4, 5.5])


@pytest.mark.parametrize("batch_points", [0, 16384])
def test_bounded_memory_keeps_the_nearest_voxels(batch_points):
    m = VoxelMap(voxel_size_m=1.0, max_voxels=100, batch_points=batch_points)
    for k in range(10):
        m.add(np.stack([np.arange(50) + 50.0 * k, np.zeros(50), np.zeros(50)], 1) + 0.5,
              sensor_position=np.array([50.0 * k + 25, 0, 0]))
    assert 90 <= len(m) <= 100  # past 100 it shrinks to 90
    assert m.points()[:, 0].min() >= 400  # the first scans' voxels, farthest from the sensor, are gone
    m.add(np.array([[1000.5, 0.5, 0.5]]), sensor_position=np.array([1000.0, 0, 0]))
    assert 90 <= len(m) <= 100 and np.isclose(m.points()[:, 0], 1000.5).any()


@pytest.mark.parametrize("batch_points", [0, 500, 16384])
def test_merge_equals_the_obvious_per_voxel_mean(batch_points):
    """Many adds with overlapping voxels, negative coordinates included: the same voxel means as a dict of sums,
    whether every scan is merged at once (0), in batches, or only when the map is read."""
    rng = np.random.default_rng(1)
    m = VoxelMap(voxel_size_m=0.5, batch_points=batch_points)
    sums: dict[tuple, np.ndarray] = {}
    for k in range(20):
        pts = rng.normal(scale=3.0, size=(200, 3)) + [k * 0.5, -k * 0.3, 0.0]
        m.add(pts)
        for p in pts:
            key = tuple(np.floor(p / 0.5).astype(int))
            sums[key] = sums.get(key, np.zeros(4)) + np.r_[p, 1.0]
    ref = np.array(sorted(tuple(v[:3] / v[3]) for v in sums.values()))
    got = np.array(sorted(map(tuple, m.points())))
    assert len(m) == len(sums)
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_ply_roundtrip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(500, 3))
    write_points_ply(tmp_path / "m.ply", pts)
    np.testing.assert_allclose(read_points_ply(tmp_path / "m.ply"), pts.astype(np.float32))


def test_out_of_range_points_fail_when_added():
    m = VoxelMap(voxel_size_m=0.3)
    with pytest.raises(ValueError, match="km of the map origin"):
        m.add(np.array([[4.0e5, 0.0, 0.0]]))
    assert len(m) == 0
