"""Keyframe pose refinement: gradients of the camera pose through both CPU rasterizers (equal, and equal to finite
differences), and the optimizer pulling perturbed keyframe poses of a simulated recording back toward the truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from test_render import scene

from super4dr_core.camera import Camera
from super4dr_core.config import from_dict
from super4dr_core.mapping.config import MapOptimizerConfig, PoseRefineConfig
from super4dr_core.mapping.inputs import load_recording
from super4dr_core.mapping.optimizer import MapOptimizer
from super4dr_core.mapping.poses import PoseCorrections, pose_errors
from super4dr_core.mapping.render import render
from super4dr_core.mapping.run import optimize_and_export


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_render_is_differentiable_in_the_camera_pose(backend):
    m, q, s, o, c, _ = scene(6, seed=0)
    cam = Camera(np.array([[12.0, 0, 8], [0, 12.0, 6], [0, 0, 1]]), np.eye(4), 16, 12)

    def f(vm):
        r = render(m, q, s, o, c, cam, backend=backend, viewmat=vm)
        return r.rgb, r.depth, r.normal, r.alpha

    V = torch.eye(4, dtype=torch.float64)
    V[:3, 3] = torch.tensor([0.02, -0.01, 0.03], dtype=torch.float64)
    assert torch.autograd.gradcheck(f, (V.requires_grad_(True),), eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("seed", [0, 1])
def test_pose_corrections_get_the_same_gradients_from_both_cpu_backends(seed):
    m, q, s, o, c, cam = scene(80, seed)
    grads = {}
    for backend in ("numba", "torch"):
        poses = PoseCorrections(1, [0], 5.0, PoseRefineConfig())
        with torch.no_grad():  # away from zero, where matrix_exp's derivative is the generic one
            poses.rot[0].copy_(torch.tensor([0.01, -0.02, 0.005]))
            poses.trans[0].copy_(torch.tensor([0.004, 0.002, -0.003]))
        r = render(m, q, s, o, c, cam, backend=backend, viewmat=poses.viewmat(0, cam))
        ((r.rgb ** 2).sum() + 0.1 * r.depth.sum() + r.normal.sum() + r.alpha.sum()).backward()
        grads[backend] = torch.cat([poses.rot[0].grad, poses.trans[0].grad])
    assert float(grads["numba"].abs().min()) > 0  # every pose parameter receives a gradient
    assert torch.allclose(grads["numba"], grads["torch"], rtol=1e-4, atol=1e-5), grads


def test_held_out_keyframes_take_their_neighbours_corrections():
    poses = PoseCorrections(5, [0, 2, 4], 2.0, PoseRefineConfig())
    with torch.no_grad():
        poses.trans[0].copy_(torch.tensor([0.0, 0.0, 0.1]))
        poses.trans[2].copy_(torch.tensor([0.0, 0.0, 0.3]))
        poses.trans[4].copy_(torch.tensor([0.0, 0.0, 0.3]))
    d = poses.deltas()
    assert d[1, 5] == pytest.approx(0.2) and d[3, 5] == pytest.approx(0.3)
    cams = [Camera(np.eye(3), np.eye(4), 4, 4) for _ in range(5)]
    T_world_camera = np.linalg.inv(poses.refined_viewmats(cams))
    assert T_world_camera[1, 2, 3] == pytest.approx(0.2 * 2.0)  # rho in units of the scene scale


def test_pose_errors_absolute_and_relative():
    ref = np.stack([np.eye(4)] * 3)
    for k in range(3):
        ref[k, 0, 3] = float(k)
    est = ref.copy()
    est[:, 1, 3] += 0.5  # a constant offset: absolute error, no relative one
    e = pose_errors(est, ref)
    assert e["translation_rmse_m"] == pytest.approx(0.5) and e["relative_translation_rmse_m"] == pytest.approx(0.0)
    est[2, :3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    assert pose_errors(est, ref)["rotation_mean_deg"] == pytest.approx(2.0 / 3.0)


@pytest.fixture(scope="module")
def noisy_input(street_recording):
    """Ground-truth keyframes of a simulated street with every camera pose perturbed (15 cm, 0.6 deg rms), the
    radar map left true: the refinement has something to find."""
    inp = load_recording(street_recording(6.0, 3), poses="ground_truth")
    assert inp.reference_poses is not None and len(inp.reference_poses) == len(inp.keyframes)
    rng = np.random.default_rng(0)
    for kf in inp.keyframes:
        C = np.eye(4)
        C[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, np.radians(0.6) / np.sqrt(3), 3)).as_matrix()
        C[:3, 3] = rng.normal(0.0, 0.15 / np.sqrt(3), 3)
        kf.camera = Camera(kf.camera.K, np.linalg.inv(kf.camera.T_world_camera @ C), kf.camera.width,
                           kf.camera.height)
    return inp


def test_refinement_pulls_perturbed_keyframe_poses_toward_the_truth(noisy_input, tmp_path):
    cfg = from_dict(MapOptimizerConfig, {"iterations": 300, "holdout_every": 0, "seed": 0,
                                         "poses": {"enabled": True}})
    metrics, result = optimize_and_export(noisy_input, cfg, tmp_path / "out")
    err = metrics["keyframe_pose_error"]
    before, after = err["input"], err["refined"]
    # the rotation and the keyframe-to-keyframe motion come back; the absolute position is weakly seen by the
    # images. Refined / input over perturbation seeds 0-2 (2026-12-24; seed 0 is this test's): 0.40 / 0.56 / 0.46
    # (rotation), 0.57 / 0.52 / 0.78 (relative translation), 0.28 / 0.34 / 0.32 (relative rotation), 0.87 / 0.66 /
    # 0.87 (absolute position); the bounds leave that spread room. 200 iterations (100 with the poses free) left
    # 0.99 of the relative translation error on seed 0: the 300 stay
    assert after["rotation_mean_deg"] < 0.7 * before["rotation_mean_deg"], err
    assert after["relative_translation_rmse_m"] < 0.85 * before["relative_translation_rmse_m"], err
    assert after["relative_rotation_mean_deg"] < 0.5 * before["relative_rotation_mean_deg"], err
    assert after["translation_rmse_m"] < 1.1 * before["translation_rmse_m"], err
    # exported beside the map, one TUM line per keyframe, the input poses too
    lines = (tmp_path / "out" / "keyframe_poses_refined.tum").read_text().splitlines()
    assert len(lines) == len(noisy_input.keyframes)
    assert (tmp_path / "out" / "keyframe_poses_input.tum").exists()
    # switched off: the poses stay where they were given, nothing is exported
    off = from_dict(MapOptimizerConfig, {"iterations": 5, "holdout_every": 0})  # the default: off
    m_off, r_off = optimize_and_export(noisy_input, off, tmp_path / "off")
    assert r_off.viewmats is None and "refined" not in m_off["keyframe_pose_error"]
    assert not (tmp_path / "off" / "keyframe_poses_refined.tum").exists()


def test_optimize_cli_refines_poses_on_request(street_recording, tmp_path, capsys):
    from super4dr_core.cli import main

    out = tmp_path / "opt"
    assert main(["optimize", "--bag", str(street_recording(6.0, 3)), "--out", str(out), "--iterations", "3",
                 "--poses", "ground_truth", "--refine-poses", "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["keyframe_pose_error"]) == {"input", "refined"}
    assert (out / "keyframe_poses_refined.tum").exists() and (out / "keyframe_poses_input.tum").exists()


def test_heldout_alignment_finds_the_pose_error_of_held_out_views(street_recording, tmp_path):
    """Held-out views with perturbed poses (0.8 deg, 10 cm) in a map trained on true ones: their test-time pose
    alignment (the map frozen) brings their rotation back toward the truth and their PSNR up; the metrics at the
    given poses are still reported, and nothing is aligned with the alignment off. Measured (the default 30 steps: 20
    at 80 px, 10 at the render width, 160): 0.8 -> 0.15 deg, 0.10 -> 0.071 m, 16.8 -> 18.4 dB (50 steps, 40 at 80 px:
    0.19 deg, 0.064 m, 18.4 dB); on 2026-12-25's machine (AVX-512) 0.8 -> 0.19 deg and 16.8 -> 18.3 dB, but 0.10 ->
    0.118 m (50 steps: 0.111 m). At these image sizes 10 cm moves what lies 10 m away by a pixel or less and trades
    against a rotation, so only a bound on the translation is asserted: the alignment does not run off with it."""
    inp = load_recording(street_recording(6.0, 3), poses="ground_truth")
    # aligned at half the render width (as the node's default: 320 px renders, 160 px alignment)
    cfg = from_dict(MapOptimizerConfig, {"iterations": 150, "holdout_every": 4, "seed": 0, "width": 160,
                                         "heldout_align": {"width": 80}})
    test = MapOptimizer(cfg).split(len(inp.keyframes))[1]
    rng = np.random.default_rng(1)
    for i in test:
        kf = inp.keyframes[i]
        C = np.eye(4)
        C[:3, :3] = Rotation.from_rotvec(np.radians(0.8) * _unit(rng)).as_matrix()
        C[:3, 3] = 0.10 * _unit(rng)
        kf.camera = Camera(kf.camera.K, np.linalg.inv(kf.camera.T_world_camera @ C), kf.camera.width,
                           kf.camera.height)
    metrics, result = optimize_and_export(inp, cfg, tmp_path / "out")
    err = metrics["heldout_alignment"]["pose_error"]
    assert err["given"]["rotation_mean_deg"] == pytest.approx(0.8, abs=1e-6)
    assert err["aligned"]["rotation_mean_deg"] < 0.5 * err["given"]["rotation_mean_deg"], err
    assert err["aligned"]["translation_rmse_m"] < 1.5 * err["given"]["translation_rmse_m"], err
    assert metrics["test_psnr_aligned_db"] > metrics["test_psnr_db"] + 0.8, metrics
    # a view keeps its given pose where the aligned one renders its image worse: an alignment that diverges (steps of
    # 0.5 rad) moves none
    wild = from_dict(MapOptimizerConfig, {"iterations": 150, "holdout_every": 4, "width": 160, "heldout_align": {
        "width": 80, "lr_rotation": 0.5, "lr_translation": 0.5}})
    given = np.stack([MapOptimizer.viewmat(result, inp.keyframes, i) for i in test])
    assert np.array_equal(MapOptimizer(wild).align_views(result, inp.keyframes, test), given)
    off = from_dict(MapOptimizerConfig, {"iterations": 5, "holdout_every": 4, "heldout_align": {"iterations": 0}})
    m_off, _ = optimize_and_export(inp, off, tmp_path / "off")
    assert "test_psnr_db" in m_off and "test_psnr_aligned_db" not in m_off and "heldout_alignment" not in m_off


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
