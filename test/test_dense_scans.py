"""Dense 4D radar scans (thousands of points, e.g. an Oculii Eagle or an ARS548): the point budget thins them by
voxel subsampling before registration and the local map, and the threshold floor follows the thinned spacing."""

from __future__ import annotations

import numpy as np

from super4dr_core.config import from_dict
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.geometry import invert
from super4dr_core.odometry import OdometryConfig, RadarOdometry
from super4dr_core.odometry.geometric import VOXEL_LADDER_M, PointBudget, voxel_subsample
from super4dr_core.types import Trajectory


def test_voxel_subsample_keeps_one_point_per_voxel():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, (5000, 3))
    keep = voxel_subsample(xyz, 1.0)
    keys = np.floor(xyz / 1.0).astype(int)
    assert len(keep) == len(np.unique(keys, axis=0))  # every occupied voxel, once
    assert len(np.unique(keys[keep], axis=0)) == len(keep) and np.all(np.diff(keep) > 0)


def test_voxel_kernel_equals_the_numpy_reference():
    """The hashed voxels (the default) keep the points np.unique keeps, index for index: float32 and float64
    clouds of dense-scan sizes, points on voxel borders and duplicates included, every rung of the ladder."""
    rng = np.random.default_rng(2)
    clouds = [rng.uniform(-40, 40, (n, 3)) * [1, 1, 0.1] for n in (1, 10, 5000, 20000)]
    clouds.append(np.round(rng.uniform(-5, 5, (3000, 3)), 1))  # on the borders of the 0.1 m and 0.5 m voxels
    clouds.append(np.repeat(rng.normal(0, 3, (50, 3)), 20, axis=0))  # duplicates
    clouds += [c.astype(np.float32) for c in clouds]
    for xyz in clouds:
        for voxel in VOXEL_LADDER_M:
            assert np.array_equal(voxel_subsample(xyz, voxel), voxel_subsample(xyz, voxel, backend="numpy"))


def test_point_budget_passes_small_scans_and_fits_large_ones():
    rng = np.random.default_rng(1)
    budget = PointBudget(1500)
    small = rng.uniform(-30, 30, (500, 3))
    assert np.array_equal(budget(small), np.arange(500)) and budget.voxel_m == 0.0
    for n in (5000, 20000, 3000):
        keep = budget(rng.uniform(-40, 40, (n, 3)) * [1, 1, 0.1])
        assert 0 < len(keep) <= 1500 and budget.voxel_m in VOXEL_LADDER_M
        assert len(keep) > 300  # the finest voxel that fits, not a needlessly coarse one
    assert np.array_equal(PointBudget(0)(small), np.arange(500))


def test_dense_scans_are_tracked_within_the_budget():
    """12 s of the simulated street with 5,000 points per scan (x y z v_r rcs), geometric estimator: the default
    budget (1000 points) tracks as well as all the points (measured t_rel 0.0051 / r_rel 0.031 against 0.0122 /
    0.063 with all of them; with 1500 points 0.0126 / 0.063) in a fraction of the time per scan
    (`bench/bench_dense.py`)."""
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    sim = Simulator(from_dict(SimConfig, {"scene": "street", "seconds": 12.0, "seed": 1,
                                          "radar": {"points_per_scan": 5000}}))
    scans = [sim.radar_scan(k).scan for k in range(len(sim.radar_times))]
    assert np.mean([len(s.xyz) for s in scans]) > 4000
    T = [sim.T_world_base(t) @ sim.T_base_radar for t in sim.radar_times]
    gt = Trajectory(sim.radar_stamps_ns, np.stack([invert(T[0]) @ p for p in T]))
    metrics = {}
    for max_points in (1000, 0):
        odo = RadarOdometry(from_dict(OdometryConfig, {"preprocess": {"max_points": max_points}}))
        poses, used = [], []
        for s in scans:
            poses.append(odo.register_scan(s))
            used.append(len(odo.last_step.points_radar))
        if max_points:
            assert max(used) <= max_points and min(used[1:]) > 500
        else:
            assert min(used) > 1500
        metrics[max_points] = evaluate_odometry(gt, Trajectory(gt.stamps_ns, np.stack(poses)))
    budget, full = metrics[1000], metrics[0]
    assert budget.t_rel < 1.3 * full.t_rel + 0.003 and budget.r_rel < 1.3 * full.r_rel + 0.01, metrics
    assert budget.t_rel < 0.03, metrics


def test_the_network_gets_dense_scans_thinned_to_the_budget():
    """Learned mode: the network's input is thinned like the registration's (its DBSCAN alone took 37 ms on 5,000
    points); scans within the budget reach it whole."""
    from pathlib import Path

    from super4dr_core.sim import simple_world

    ckpt = Path(__file__).resolve().parents[1] / "super4dr_core" / "odometry" / "models" / "vod_xyz.pt"
    odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(ckpt)}, "preprocess": {"max_points": 400}}))
    seen: list[int] = []
    step = odo.learned.step
    odo.learned.step = lambda scan, guess, **kw: (seen.append(len(scan)), step(scan, guess, **kw))[1]
    scans, _ = simple_world.scans(4, seed=0)
    for s in scans:
        odo.register_scan(s)
    sparse_n = [len(s) for s in scans]
    dense = s.select(np.repeat(np.arange(len(s)), 8))  # 8x the points
    dense.xyz = dense.xyz + np.random.default_rng(0).normal(scale=0.2, size=dense.xyz.shape).astype(np.float32)
    dense.stamp_ns += 100_000_000
    odo.register_scan(dense)
    assert seen[:4] == sparse_n and max(sparse_n) <= 400  # within the budget: whole
    assert len(dense) > 400 and 0 < seen[4] <= 400
