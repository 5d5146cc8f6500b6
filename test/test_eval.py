"""Trajectory metrics (identities and known errors) and TUM/KITTI files."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from super4dr_core.errors import EvaluationError, TrajectoryFormatError
from super4dr_core.eval.trajectory import ate_rmse, evaluate_odometry, relative_errors, world_in_odom
from super4dr_core.geometry import make_pose
from super4dr_core.io.trajectory_files import read_kitti, read_trajectory, read_tum, write_kitti, write_tum
from super4dr_core.sim import simple_world as synthetic
from super4dr_core.types import Trajectory


def _gt(n=400, yaw_rate=0.1):
    poses = np.asarray(synthetic.trajectory(n, speed=8.0, yaw_rate=yaw_rate, period_s=None))
    return Trajectory(np.arange(n) * 100_000_000, poses)


def test_perfect_estimate_has_zero_errors_even_in_another_frame():
    gt = _gt()
    G = make_pose(Rotation.from_euler("xyz", [0.1, -0.2, 1.0]).as_matrix(), [5, -3, 2])
    est = Trajectory(gt.stamps_ns, G @ gt.poses)  # relative motion unchanged, absolute frame differs
    m = evaluate_odometry(gt, est)
    assert m.t_rel == pytest.approx(0, abs=1e-9) and m.r_rel == pytest.approx(0, abs=1e-9)
    assert m.ate_rmse_m == pytest.approx(0, abs=1e-6)
    assert m.frames == 400 and m.path_length_m == pytest.approx(319.2, abs=0.1)


def test_world_in_odom_is_the_rigid_alignment_of_the_positions():
    gt = _gt()
    G = make_pose(Rotation.from_euler("xyz", [0.02, -0.01, 1.0]).as_matrix(), [5, -3, 2])  # T_odom_world
    noise = np.random.default_rng(0).normal(0, 0.05, (len(gt), 3))
    poses = G @ gt.poses
    poses[:, :3, 3] += noise
    T = world_in_odom(gt, Trajectory(gt.stamps_ns, poses))
    np.testing.assert_allclose(T, G, atol=0.01)
    np.testing.assert_allclose(world_in_odom(gt, Trajectory(gt.stamps_ns[:2], poses[:2])), np.eye(4))


def test_scale_error_gives_its_fraction_as_t_rel():
    gt = _gt(yaw_rate=0.0)  # straight: chord = arc length, so the error is 5 % of the segment length
    est = gt.poses.copy()
    est[:, :3, 3] *= 1.05  # 5 % too long everywhere
    t_rel, r_rel, n = relative_errors(gt.poses, est)
    # segments end at the first frame at or past the length (0.8 m steps): t_rel is 0.05 up to one step
    assert t_rel == pytest.approx(0.05, rel=0.02) and r_rel == pytest.approx(0, abs=1e-9)
    # segments: first frames every 13, lengths 20..160 m that fit in the 319 m sequence
    assert n == sum(1 for f in range(0, 400, 13) for L in range(20, 161, 20) if f * 0.8 + L <= 399 * 0.8 + 1e-9)


def test_constant_yaw_bias_gives_r_rel():
    gt = _gt()
    bias = make_pose(Rotation.from_euler("z", 0.1, degrees=True).as_matrix())
    est = [gt.poses[0]]
    for a, b in zip(gt.poses[:-1], gt.poses[1:]):
        est.append(est[-1] @ np.linalg.inv(a) @ b @ bias)
    _, r_rel, _ = relative_errors(gt.poses, np.asarray(est))
    assert r_rel == pytest.approx(0.1 / 0.8, rel=0.02)  # 0.1 deg per 0.8 m step


def test_short_sequence_has_no_segment_and_mismatch_errors():
    gt = _gt(10)
    t, r, n = relative_errors(gt.poses, gt.poses)
    assert n == 0 and np.isnan(t) and np.isnan(r)
    with pytest.raises(EvaluationError, match="differ in length"):
        relative_errors(gt.poses, gt.poses[:5])
    with pytest.raises(EvaluationError, match="within"):
        evaluate_odometry(gt, Trajectory(gt.stamps_ns + 10**9 * 1000, gt.poses))


def test_ate_after_alignment_of_noisy_estimate():
    gt = _gt()
    rng = np.random.default_rng(0)
    est = gt.poses.copy()
    est[:, :3, 3] += rng.normal(scale=0.1, size=(len(est), 3))
    assert ate_rmse(gt.poses, est) == pytest.approx(0.1 * np.sqrt(3), rel=0.1)


def test_tum_and_kitti_roundtrip(tmp_path):
    gt = _gt(50)
    write_tum(gt, tmp_path / "a.tum")
    write_kitti(gt, tmp_path / "a.txt")
    tum = read_tum(tmp_path / "a.tum")
    np.testing.assert_array_equal(tum.stamps_ns, gt.stamps_ns)
    np.testing.assert_allclose(tum.poses, gt.poses, atol=1e-8)
    np.testing.assert_allclose(read_kitti(tmp_path / "a.txt").poses, gt.poses, atol=1e-8)
    assert len(read_trajectory(tmp_path / "a.txt")) == len(read_trajectory(tmp_path / "a.tum")) == 50


def test_malformed_trajectory_files(tmp_path):
    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 2 3\n")
    with pytest.raises(TrajectoryFormatError, match="neither TUM"):
        read_trajectory(bad)
    bad.write_text("0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n")
    with pytest.raises(TrajectoryFormatError, match=":2: not a number"):
        read_tum(bad)
    with pytest.raises(TrajectoryFormatError, match="not found"):
        read_trajectory(tmp_path / "missing.tum")


def test_real_vod_ground_truth_files_agree_with_the_bag(vod_bag):
    from super4dr_core.io.bags import BagReader

    gt_file = read_tum(vod_bag.parent / "vod_delft_23_gt.tum")
    with BagReader(vod_bag) as bag:
        stamps, poses = bag.odometry("/ground_truth/odom")
    np.testing.assert_array_equal(gt_file.stamps_ns, stamps)
    np.testing.assert_allclose(gt_file.poses, poses, atol=1e-6)
    assert Trajectory(stamps, poses).path_length_m() == pytest.approx(85, abs=1)
