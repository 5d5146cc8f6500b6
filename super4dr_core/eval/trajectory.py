"""Odometry metrics: KITTI-style relative errors over path segments (the VoD protocol) and ATE via evo."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from super4dr_core.errors import EvaluationError
from super4dr_core.geometry import interpolate_pose, invert, rotation_angle_rad, weighted_kabsch
from super4dr_core.types import Trajectory

SEGMENTS_M = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0)
STEP_FRAMES = 13


@dataclass
class OdometryMetrics:
    t_rel: float  # m/m, mean over all segments
    r_rel: float  # deg/m
    ate_rmse_m: float  # after SE(3) alignment
    segments: int
    frames: int
    path_length_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def _cumulative_distance(poses: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def relative_errors(
    gt: np.ndarray, est: np.ndarray, *, lengths_m=SEGMENTS_M, step_frames: int = STEP_FRAMES
) -> tuple[float, float, int]:
    """KITTI devkit errors of equally long, frame-aligned pose lists (K, 4, 4): (t_rel m/m, r_rel deg/m, count).

    For each first frame (every `step_frames`) and each length, the last frame is the first whose ground-truth path
    distance reaches the length; the error is that of the relative motion, divided by the length.
    Segments longer than the sequence are skipped; with none at all, t_rel and r_rel are NaN.
    """
    if gt.shape != est.shape:
        raise EvaluationError(f"trajectories differ in length: {gt.shape[0]} vs {est.shape[0]} poses")
    dist = _cumulative_distance(gt)
    t_errs, r_errs = [], []
    for first in range(0, len(gt), step_frames):
        for length in lengths_m:
            last = int(np.searchsorted(dist, dist[first] + length))
            if last >= len(gt):
                continue
            d_gt = invert(gt[first]) @ gt[last]
            d_est = invert(est[first]) @ est[last]
            err = invert(d_est) @ d_gt
            t_errs.append(np.linalg.norm(err[:3, 3]) / length)
            r_errs.append(np.degrees(rotation_angle_rad(err[:3, :3])) / length)
    if not t_errs:
        return float("nan"), float("nan"), 0
    return float(np.mean(t_errs)), float(np.mean(r_errs)), len(t_errs)


def associate(gt: Trajectory, est: Trajectory, *, max_diff_s: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Pose pairs with matching stamps (nearest within max_diff_s): (gt (K,4,4), est (K,4,4))."""
    if len(gt) == 0 or len(est) == 0:
        raise EvaluationError("cannot evaluate an empty trajectory")
    order = np.argsort(gt.stamps_ns)
    g_stamps = gt.stamps_ns[order]
    idx = np.clip(np.searchsorted(g_stamps, est.stamps_ns), 1, len(g_stamps) - 1)
    left, right = g_stamps[idx - 1], g_stamps[idx]
    nearest = np.where(np.abs(est.stamps_ns - left) <= np.abs(right - est.stamps_ns), idx - 1, idx)
    if len(g_stamps) == 1:
        nearest = np.zeros_like(nearest)
    ok = np.abs(g_stamps[nearest] - est.stamps_ns) <= max_diff_s * 1e9
    if np.count_nonzero(ok) < 2:
        raise EvaluationError(
            f"only {np.count_nonzero(ok)} estimated poses have a ground-truth pose within {max_diff_s} s"
        )
    return gt.poses[order][nearest[ok]], est.poses[ok]


def poses_at(traj: Trajectory, stamps_ns) -> np.ndarray | None:
    """The trajectory's poses (K, 4, 4) at `stamps_ns`, interpolated between the two around each; None when it has
    fewer than two poses or a stamp lies outside it."""
    if len(traj) < 2:
        return None
    order = np.argsort(traj.stamps_ns)
    s, P = traj.stamps_ns[order], traj.poses[order]
    out = []
    for t in np.asarray(stamps_ns, np.int64).reshape(-1):
        if not s[0] <= t <= s[-1]:
            return None
        j = int(np.clip(np.searchsorted(s, t, side="right"), 1, len(s) - 1))
        out.append(interpolate_pose(P[j - 1], P[j], (t - s[j - 1]) / max(s[j] - s[j - 1], 1)))
    return np.stack(out) if out else None


def ate_rmse(gt: np.ndarray, est: np.ndarray) -> float:
    """Absolute trajectory error (translation RMSE, m) after SE(3) Umeyama alignment, computed with evo."""
    from evo.core import metrics  # deferred: evo
    from evo.core.trajectory import PosePath3D  # deferred: evo

    ref = PosePath3D(poses_se3=list(gt))
    traj = PosePath3D(poses_se3=list(est))
    traj.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def world_in_odom(gt: Trajectory, est: Trajectory) -> np.ndarray:
    """T_odom_world (4, 4): the ground truth's frame in the odometry frame, by the rigid alignment of the
    associated positions (the one the ATE uses), so that a map built from the odometry is compared with a
    reference where the odometry put it, up to that one transform; the identity for fewer than 3 poses."""
    if len(est) < 3:
        return np.eye(4)
    g, e = associate(gt, est)
    return invert(weighted_kabsch(e[:, :3, 3], g[:, :3, 3]))


def evaluate_odometry(gt: Trajectory, est: Trajectory, *, max_diff_s: float = 0.02) -> OdometryMetrics:
    """t_rel, r_rel (VoD protocol) and ATE of `est` against `gt`, matched by stamp."""
    g, e = associate(gt, est, max_diff_s=max_diff_s)
    t_rel, r_rel, n = relative_errors(g, e)
    return OdometryMetrics(
        t_rel=t_rel, r_rel=r_rel, ate_rmse_m=ate_rmse(g, e), segments=n, frames=len(g),
        path_length_m=float(_cumulative_distance(g)[-1]),
    )
