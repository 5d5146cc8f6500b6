"""Doppler ego-velocity on real radar: VoD frames (reference from v_r_compensated) and RaFlow sequences."""

from __future__ import annotations

import json

import numpy as np

from conftest import RAFLOW, require
from super4dr_core.odometry.config import DopplerConfig
from super4dr_core.odometry.doppler import dynamic_mask, estimate_ego_velocity, minimal_sets


def _vod_frames(vod_example):
    for path in sorted((vod_example / "radar" / "training" / "velodyne").glob("*.bin")):
        yield path.stem, np.fromfile(path, dtype=np.float32).reshape(-1, 7)


def test_vod_ego_velocity_matches_compensated_reference(vod_example):
    for name, raw in _vod_frames(vod_example):
        xyz, v_r, v_comp = raw[:, :3].astype(np.float64), raw[:, 4], raw[:, 5]
        u = xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
        v_ref, *_ = np.linalg.lstsq(u, v_comp - v_r, rcond=None)  # v_comp - v_r = u . v_sensor exactly
        est = estimate_ego_velocity(xyz, v_r)
        assert est.valid, (name, est.reason)
        assert np.linalg.norm(est.velocity_mps[:2] - v_ref[:2]) < 0.05, (name, est.velocity_mps, v_ref)
        assert abs(est.velocity_mps[2] - v_ref[2]) < 0.25
        # the points the estimator calls static are those the sensor's compensation calls (nearly) static
        static = ~dynamic_mask(xyz, v_r, est.velocity_mps, 0.5)
        assert np.mean(np.abs(v_comp[static]) < 0.5) > 0.95


def test_invalid_when_points_are_too_few_or_inconsistent():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(5, 30, (5, 3))
    assert not estimate_ego_velocity(xyz, rng.normal(size=5)).valid
    xyz = rng.uniform(5, 30, (100, 3))
    noise = rng.uniform(-10, 10, 100)  # no ego-motion explains these
    est = estimate_ego_velocity(xyz, noise, DopplerConfig(min_inlier_ratio=0.5))
    assert not est.valid and est.reason


def _raflow_velocity(pc):
    xyz = np.stack([pc["car_loc_x"], pc["car_loc_y"], pc["car_loc_z"]], axis=1)
    est = estimate_ego_velocity(xyz, np.asarray(pc["car_vel_r"]))
    assert est.valid, est.reason
    return est.velocity_mps


def test_raflow_velocity_is_consistent_between_consecutive_frames():
    """RaFlow pairs that chain (pc2 of one file is pc1 of another) are 0.1 s apart: ego-velocity barely changes.

    Measured over the 62 chained pairs of the demo data: median change 0.13 m/s, 90th percentile 0.8 m/s.
    """
    frames = [json.loads(p.read_text()) for p in sorted(require(RAFLOW).glob("*/*.json"))]
    key = lambda pc: (len(pc["car_loc_x"]), round(pc["car_loc_x"][0], 5))  # noqa: E731
    by_first = {key(f["pc1"]): f for f in frames}
    changes = []
    for f in frames:
        nxt = by_first.get(key(f["pc2"]))
        if nxt is not None:
            changes.append(np.linalg.norm(_raflow_velocity(f["pc1"]) - _raflow_velocity(nxt["pc1"])))
    assert len(changes) >= 50
    assert np.median(changes) < 0.2
    assert np.percentile(changes, 90) < 1.0


def test_planar_scans_give_the_in_plane_velocity():
    """A 2-D radar (every z = 0): v_z is unobservable, so the velocity is solved in the plane, not rejected."""
    rng = np.random.default_rng(1)
    az = rng.uniform(-1.2, 1.2, 200)
    xyz = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1) * rng.uniform(3, 80, (200, 1))
    v = np.array([12.0, -3.0, 0.0])
    rrv = -(xyz / np.linalg.norm(xyz, axis=1, keepdims=True)) @ v + rng.normal(0, 0.05, 200)
    rrv[:20] += rng.uniform(3, 10, 20)  # movers
    est = estimate_ego_velocity(xyz, rrv)
    assert est.valid, est.reason
    assert np.linalg.norm(est.velocity_mps - v) < 0.05 and est.velocity_mps[2] == 0.0
    assert not est.inliers[:20].any() and est.covariance[2, 2] >= 1e5 and est.covariance[0, 0] < 1e-2


def _same_estimates(xyz, rrv, config=None):
    a = estimate_ego_velocity(xyz, rrv, config)  # the numba kernel, the default
    b = estimate_ego_velocity(xyz, rrv, config, backend="numpy")
    np.testing.assert_allclose(a.velocity_mps, b.velocity_mps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-9, atol=1e-12)
    assert np.array_equal(a.inliers, b.inliers) and (a.valid, a.reason) == (b.valid, b.reason)
    return a


def test_doppler_kernel_equals_the_numpy_reference(vod_example):
    """`_kernels.doppler_fit` (RANSAC scoring and Huber refinement) against its numpy reference: real VoD frames,
    simulated dense scans with movers (thinned to the scored 2,000 points), a planar radar, and scans where no
    minimal set is solvable or the refinement's normal equations are singular (its least-squares fallback)."""
    from super4dr_core.config import from_dict
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    for _, raw in _vod_frames(vod_example):
        assert _same_estimates(raw[:, :3].astype(np.float64), raw[:, 4]).valid
    sim = Simulator(from_dict(SimConfig, {"scene": "street", "seconds": 1.0, "radar": {"points_per_scan": 5000}}))
    valid = []
    for k in range(0, len(sim.radar_times), 4):
        s = sim.radar_scan(k).scan
        assert len(s.xyz) > 2000
        valid.append(_same_estimates(s.xyz, s.rrv).valid)  # equal either way, rejected or not
    # most are accepted; on an AVX2 machine one of the four (scan 8) was rejected by both alike (inlier ratio 0.29:
    # the 60 hypotheses' best was a mover's 21 m/s, not the car's 11 m/s; seeds 1-4 find 11.1)
    assert sum(valid) >= len(valid) - 1 and len(valid) >= 4, valid
    rng = np.random.default_rng(3)
    az = rng.uniform(-1.2, 1.2, 300)
    xyz = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1) * rng.uniform(3, 80, (300, 1))
    rrv = -(xyz / np.linalg.norm(xyz, axis=1, keepdims=True)) @ np.array([8.0, 1.0, 0.0]) + rng.normal(0, 0.05, 300)
    assert _same_estimates(xyz, rrv).velocity_mps[2] == 0.0  # planar: 2 x 2 minimal sets
    line = np.outer(rng.uniform(5, 50, 40), [1.0, 0.5, 0.2])  # every point in one direction: nothing solvable
    assert not _same_estimates(line, rng.normal(-3.0, 0.05, 40)).valid
    xyz = rng.uniform(5, 30, (60, 3))
    xyz[:, 2] = xyz[:, 1]  # directions in one plane through the sensor: a singular 3 x 3 refinement
    assert not _same_estimates(xyz, rng.normal(0.0, 0.05, 60), DopplerConfig(min_inlier_ratio=0.1)).valid


def test_minimal_sets_are_distinct_uniform_and_repeatable():
    """RANSAC's minimal sets, drawn at once: no index twice in a set (also where most draws repeat one: 3 of 3),
    every ordered set about equally often, the same sets for the same seed."""
    for n, size in ((3, 3), (4, 2), (5000, 3)):
        sets = minimal_sets(np.random.default_rng(1), n, size, 4000)
        assert sets.shape == (4000, size) and sets.min() >= 0 and sets.max() < n
        assert all(len(set(row)) == size for row in sets.tolist())
    counts = np.unique(minimal_sets(np.random.default_rng(2), 4, 2, 12000), axis=0, return_counts=True)[1]
    assert len(counts) == 12 and counts.min() > 0.85 * 1000 and counts.max() < 1.15 * 1000  # 12 ordered pairs
    assert np.array_equal(minimal_sets(np.random.default_rng(3), 300, 3, 60),
                          minimal_sets(np.random.default_rng(3), 300, 3, 60))
