"""Teacher poses for training (odometry/teacher.py): the geometric odometry over the whole sequence, causal or
forward-backward, full or planar; on a real VoD bag the non-causal planar teacher is the more accurate one."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from super4dr_core.errors import ConfigError
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.io.bags import BagReader
from super4dr_core.odometry.estimator import RadarOdometry
from super4dr_core.odometry.teacher import TeacherConfig, teacher_poses
from super4dr_core.sim import simple_world
from super4dr_core.types import Trajectory


def _steps(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[:-1]) @ poses[1:]


def test_causal_teacher_is_the_odometry_and_planar_steps_have_no_tilt():
    scans, _ = simple_world.scans(25, seed=3)
    causal = teacher_poses(scans)
    odometry = RadarOdometry()
    assert np.allclose(causal, [odometry.register_scan(s) for s in scans])

    planar = teacher_poses(scans, TeacherConfig(planar=True))
    steps, full = _steps(planar), _steps(causal)
    yaw_pitch_roll = Rotation.from_matrix(steps[:, :3, :3]).as_euler("ZYX")
    assert np.abs(yaw_pitch_roll[:, 1:]).max() < 1e-9 and np.abs(steps[:, 2, 3]).max() < 1e-12
    assert np.allclose(yaw_pitch_roll[:, 0], Rotation.from_matrix(full[:, :3, :3]).as_euler("ZYX")[:, 0])
    assert np.allclose(steps[:, :2, 3], full[:, :2, 3]) and np.allclose(planar[0], causal[0])


def test_forward_backward_teacher_averages_both_directions():
    scans, _ = simple_world.scans(25, seed=4)
    fb = teacher_poses(scans, TeacherConfig(smoothing="forward_backward"))
    forward = teacher_poses(scans)
    assert fb.shape == forward.shape and np.allclose(fb[0], forward[0])
    d_fb, d_fw = _steps(fb), _steps(forward)
    # each step lies between the forward run's and another's: near the forward one, not equal to it
    assert np.abs(d_fb[:, :3, 3] - d_fw[:, :3, 3]).max() < 0.2 and not np.allclose(d_fb, d_fw)
    with pytest.raises(ConfigError, match="smoothing"):
        teacher_poses(scans, TeacherConfig(smoothing="both"))
    assert teacher_poses([]).shape == (0, 4, 4)


def test_non_causal_planar_teacher_beats_the_causal_one_on_real_vod(vod_bag):
    """delft_23 (no labels used; the ground truth only scores): the forward-backward planar teacher has a lower
    rotation drift than the causal odometry (0.027 against 0.041 deg/m when measured) at about its translation."""
    with BagReader(vod_bag) as reader:
        scans = list(reader.radar_scans("/radar/points"))
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))
    stamps = [s.stamp_ns for s in scans]
    causal = evaluate_odometry(gt, Trajectory(stamps, teacher_poses(scans)))
    smoothed = evaluate_odometry(gt, Trajectory(stamps, teacher_poses(
        scans, TeacherConfig(smoothing="forward_backward", planar=True))))
    assert smoothed.r_rel < 0.8 * causal.r_rel and smoothed.t_rel < 1.1 * causal.t_rel


def test_teacher_and_selection_settings_are_checked_and_always_selects_every_step():
    import torch

    from super4dr_core.config import from_dict
    from super4dr_core.odometry.losses import LossConfig, teacher_guidance_loss
    from super4dr_core.odometry.train import TrainConfig, teacher_of

    with pytest.raises(ConfigError, match="smoothing"):
        from_dict(TrainConfig, {"teacher": {"smoothing": "centred"}})
    with pytest.raises(ConfigError, match="tg_selection"):
        from_dict(LossConfig, {"tg_selection": "sometimes"})
    cfg = from_dict(TrainConfig, {"teacher": {"smoothing": "forward_backward", "planar": True},
                                  "losses": {"teacher": "odometry"}})
    assert teacher_of(cfg) == TeacherConfig("forward_backward", True)
    assert teacher_of(from_dict(TrainConfig, {"network": {"target_scans": 1}})) is False

    # a prediction that aligns the two clouds exactly, and a teacher 0.5 m off: the paper's mask keeps the
    # prediction (M = 0), "always" pulls toward the teacher anyway
    g = torch.Generator().manual_seed(0)
    src = torch.randn(2, 64, 3, generator=g) * 5
    R, t = torch.eye(3).expand(2, 3, 3).clone(), torch.zeros(2, 3)
    teacher = (R.clone(), t + torch.tensor([0.5, 0.0, 0.0]))
    loss_cs, M_cs = teacher_guidance_loss(R, t, src, src.clone(), teacher=teacher, selection="cs")
    loss_all, M_all = teacher_guidance_loss(R, t, src, src.clone(), teacher=teacher, selection="always")
    assert M_cs.sum() == 0 and float(loss_cs) == 0.0
    assert M_all.tolist() == [1.0, 1.0] and float(loss_all) == pytest.approx(0.5)


def test_distillation_recipe_loads():
    from pathlib import Path

    import super4dr_core.odometry as odometry_pkg
    from super4dr_core.config import load_yaml
    from super4dr_core.odometry.train import TrainConfig, teacher_of

    cfg = load_yaml(TrainConfig, Path(odometry_pkg.__file__).parent / "models" / "train_vod_xyz_distill.yaml")
    assert teacher_of(cfg) == TeacherConfig("forward_backward", True)
    assert cfg.losses.tg_selection == "always" and not (cfg.losses.cd or cfg.losses.ga or cfg.losses.cm)
