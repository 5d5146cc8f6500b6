"""The network's scan preparation in numpy (no torch): height filter, DBSCAN cluster labels, farthest point
sampling to a fixed size, and the submap target built from the last scans (`build_target`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from super4dr_core.geometry import invert
from super4dr_core.odometry.config import NetworkConfig
from super4dr_core.odometry.doppler import estimate_ego_velocity

__all__ = ["PreparedScan", "build_target", "dbscan_labels", "farthest_point_sampling", "point_features", "prepare_scan"]


@dataclass
class PreparedScan:
    """N points (after the height filter, FPS), their features (N, 2: Doppler residual, RCS, or (N, 0)) and
    cluster labels (N,) in 0..L-1 (DBSCAN noise points are clusters of their own)."""

    xyz: np.ndarray
    features: np.ndarray
    labels: np.ndarray
    stamp_ns: int = 0
    teacher_pose: np.ndarray | None = None  # T_odom_radar of a geometric odometry (training only)
    index: np.ndarray | None = None  # (N,) each point's index in the scan it was prepared from


def farthest_point_sampling(xyz: np.ndarray, n: int, rng: np.random.Generator, backend: str = "numba"
                            ) -> np.ndarray:
    """Indices of n points by FPS from a random start, in FPS order (so that every prefix is an FPS sample of
    its own size); fewer points than n: all (in FPS order), then random repeats. backend "numba" (the compiled
    kernel) or "python" (this numpy loop, the reference)."""
    m = len(xyz)
    if m == 0:
        return np.zeros(n, dtype=np.int64) if n else np.zeros(0, np.int64)
    if m < n:  # all points, in FPS order (every prefix is an even sample), then random repeats
        return np.concatenate([farthest_point_sampling(xyz, m, rng, backend),
                               rng.choice(m, n - m, replace=True)]).astype(np.int64)
    first = int(rng.integers(m))
    if backend == "numba":
        from super4dr_core.odometry._kernels import farthest_points  # deferred: numba kernels

        return farthest_points(np.ascontiguousarray(xyz, dtype=np.float64), n, first)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = first
    d = np.linalg.norm(xyz - xyz[chosen[0]], axis=1)
    for k in range(1, n):
        chosen[k] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(xyz - xyz[chosen[k]], axis=1))
    return chosen


def dbscan_labels(xyz: np.ndarray, eps: float, min_samples: int, backend: str = "numba") -> np.ndarray:
    """DBSCAN cluster labels (N,), -1 for noise: the same labels as scikit-learn's `DBSCAN(eps,
    min_samples).fit_predict` (a test holds them equal), in a fraction of its time on a few hundred points (its
    per-call validation cost about 1.5 ms per scan). A core point has at least min_samples points within eps,
    itself included; clusters are numbered by their lowest core point (sklearn's seed order), and a border point
    joins the first of them that reaches it. backend "numba" (the compiled kernel: a sweep along x and a
    depth-first growth) or "scipy" (cKDTree pairs within eps and the connected components of the core points,
    the reference)."""
    if backend == "numba":
        from super4dr_core.odometry._kernels import dbscan  # deferred: numba kernels

        return dbscan(np.ascontiguousarray(xyz, dtype=np.float64), float(eps), int(min_samples))
    n = len(xyz)
    labels = np.full(n, -1, np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(xyz).query_pairs(eps, output_type="ndarray")
    core = np.bincount(pairs.ravel(), minlength=n) + 1 >= min_samples
    cores = np.flatnonzero(core)
    if len(cores) == 0:
        return labels
    linked = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    rank_of = np.full(n, -1, np.int64)
    rank_of[cores] = np.arange(len(cores))
    m = len(cores)
    graph = coo_matrix((np.ones(len(linked)), (rank_of[linked[:, 0]], rank_of[linked[:, 1]])), shape=(m, m))
    _, component = connected_components(graph, directed=False)
    first = np.full(component.max() + 1, n)
    np.minimum.at(first, component, cores)  # each component's lowest core point (cores ascend: its first)
    order = np.empty(len(first), np.int64)
    order[np.argsort(first)] = np.arange(len(first))
    labels[cores] = order[component]
    both = np.concatenate([pairs, pairs[:, ::-1]])
    border = both[~core[both[:, 0]] & core[both[:, 1]]]  # (border point, core neighbour)
    if len(border):
        best = np.full(n, n, np.int64)
        np.minimum.at(best, border[:, 0], labels[border[:, 1]])
        reached = best < n
        labels[reached] = best[reached]
    return labels


def point_features(xyz: np.ndarray, rrv: np.ndarray | None, rcs: np.ndarray | None,
                   velocity_mps: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) features of the points no registration uses: each point's Doppler residual against the scan's ego
    velocity (`velocity_mps`, the sensor's, when known, e.g. the estimator's guarded one; otherwise RANSAC over the
    scan: a static point's radial velocity is -u . v; movers, ghosts and clutter deviate), in units of 2 m/s and
    clipped to +-5, and RCS in units of 20 dBsm. Missing fields, or a scan whose ego velocity cannot be estimated,
    give zeros."""
    n = len(xyz)
    residual = np.zeros(n)
    if rrv is not None and n >= 3:
        rrv = np.asarray(rrv, np.float64)
        if velocity_mps is None:
            ego = estimate_ego_velocity(xyz, rrv)
            velocity_mps = ego.velocity_mps if ego.valid else None
        if velocity_mps is not None:
            u = xyz / np.maximum(np.linalg.norm(xyz, axis=1, keepdims=True), 1e-6)
            residual = rrv + u @ np.asarray(velocity_mps, np.float64)
    power = np.zeros(n) if rcs is None else np.asarray(rcs, np.float64)
    return np.stack([np.clip(residual * 0.5, -5.0, 5.0), power * 0.05], 1)


def prepare_scan(xyz: np.ndarray, rrv: np.ndarray | None, rcs: np.ndarray | None, config: NetworkConfig,
                 rng: np.random.Generator, stamp_ns: int = 0, velocity_mps: np.ndarray | None = None
                 ) -> PreparedScan:
    """Height filter, DBSCAN cluster labels on the raw points, FPS to config.n_points; with
    `config.use_features`, `point_features` (Doppler residual against `velocity_mps` when given, RCS)."""
    keep = (xyz[:, 2] >= config.min_height_m) & (xyz[:, 2] <= config.max_height_m)
    pts = np.asarray(xyz[keep], dtype=np.float64)
    kept = np.flatnonzero(keep)
    if len(pts) == 0:
        pts, kept = np.zeros((1, 3)), np.zeros(1, np.int64)
    if config.use_features:
        feats = point_features(pts, None if rrv is None else np.asarray(rrv)[kept],
                               None if rcs is None else np.asarray(rcs)[kept], velocity_mps) \
            if keep.any() else np.zeros((1, 2))
    else:
        feats = np.zeros((len(pts), 0))
    labels = dbscan_labels(pts, config.dbscan_eps_m, config.dbscan_min_samples)
    noise = labels < 0
    labels[noise] = labels.max(initial=-1) + 1 + np.arange(np.count_nonzero(noise))
    idx = farthest_point_sampling(pts, config.n_points, rng)
    _, dense = np.unique(labels[idx], return_inverse=True)
    return PreparedScan(pts[idx].astype(np.float32), feats[idx].astype(np.float32), dense.astype(np.int64),
                        stamp_ns, index=kept[idx])


def build_target(scans: list[PreparedScan], poses: list[np.ndarray], config: NetworkConfig,
                 rng: np.random.Generator) -> tuple[PreparedScan, np.ndarray]:
    """The network's target from the last scans (oldest first) and their poses T_odom_scan: every scan moved
    into the last one's frame, cluster labels kept apart per scan, config.target_points points (an equal FPS
    prefix of every scan). Returns it and
    the indices of its points in the scans' concatenated points (to gather their encodings). One scan: that scan
    unchanged (the paper's scan-to-scan target)."""
    if len(scans) == 1:
        return scans[0], np.arange(len(scans[0].xyz))

    to_last = invert(poses[-1])
    parts, feats, labels = [], [], []
    offset = 0
    for scan, pose in zip(scans, poses):
        T = to_last @ pose
        parts.append(scan.xyz @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32))
        feats.append(scan.features)
        labels.append(scan.labels + offset)
        offset += int(scan.labels.max(initial=-1)) + 1
    # the first target_points / M points of every scan: scans are stored in FPS order, so each prefix is an
    # even sample of its scan (no second FPS over the union)
    xyz = np.concatenate(parts)
    per = -(-config.target_points // len(scans))
    starts = np.cumsum([0] + [len(p) for p in parts[:-1]])
    idx = np.concatenate([start + np.arange(min(per, len(p))) for start, p in zip(starts, parts)])
    if len(idx) < config.target_points:  # short scans: fill from the rest of the points
        rest = np.setdiff1d(np.arange(len(xyz)), idx)
        idx = np.concatenate([idx, rng.choice(rest if len(rest) else idx, config.target_points - len(idx))])
    idx = idx[:config.target_points]
    _, dense = np.unique(np.concatenate(labels)[idx], return_inverse=True)
    target = PreparedScan(xyz[idx].astype(np.float32), np.concatenate(feats)[idx], dense.astype(np.int64),
                          scans[-1].stamp_ns, scans[-1].teacher_pose)
    return target, idx
