"""The odometry network: scan preparation (DBSCAN, FPS), shapes and invariants of the forward pass, training
from a bag with checkpoints that load with weights_only and resume, and the learned estimator in RadarOdometry
and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from proc_helpers import exe, run
from super4dr_core.config import from_dict
from super4dr_core.odometry import OdometryConfig, RadarOdometry
from super4dr_core.odometry.network import NetworkConfig, RadarOdometryNet, batch_scans, prepare_scan
from super4dr_core.odometry.train import TrainConfig, load_checkpoint, load_sequence, train
from super4dr_core.sim import simple_world

TINY = {"n_points": 48, "width": 8, "k_small": 4, "k_large": 8, "k_cost": 6, "k_patch": 4}


def test_prepare_scan_filters_clusters_and_samples():
    rng = np.random.default_rng(0)
    blobs = np.concatenate([rng.normal([10, 0, 0], 0.5, (100, 3)), rng.normal([30, 10, 1], 0.5, (100, 3)),
                            [[50.0, -20.0, 0.0]], [[12.0, 0.0, 5.0]]])  # a lone point and one too high
    p = prepare_scan(blobs, None, None, NetworkConfig(n_points=64), rng)
    assert p.xyz.shape == (64, 3) and p.features.shape == (64, 0) and p.xyz[:, 2].max() <= 3.0
    assert p.labels.min() == 0 and set(np.unique(p.labels)) == set(range(p.labels.max() + 1))
    near_a = np.linalg.norm(p.xyz - [10, 0, 0], axis=1) < 3
    assert len(np.unique(p.labels[near_a])) == 1 and not np.isin(p.labels[~near_a], p.labels[near_a]).any()
    # FPS spreads the samples: the lone far point is kept
    assert np.any(np.linalg.norm(p.xyz - [50, -20, 0], axis=1) < 1e-5)
    few = prepare_scan(blobs[:20], np.ones(20), np.zeros(20), NetworkConfig(n_points=64, use_features=True), rng)
    assert few.xyz.shape == (64, 3) and few.features.shape == (64, 2)  # repeats when short


def _pair(cfg, seed=0):
    scans, _ = simple_world.scans(3, seed=seed, with_rrv=True)
    rng = np.random.default_rng(seed)
    prep = [prepare_scan(s.xyz, s.rrv, s.rcs, cfg, rng) for s in scans]
    return batch_scans(prep[1:3]), batch_scans(prep[0:2])


@pytest.mark.parametrize("variant", [{}, {"use_clusters": False}, {"use_features": True}])
def test_forward_shapes_and_rotation(variant):
    torch.manual_seed(0)
    cfg = from_dict(NetworkConfig, {**TINY, **variant})
    net = RadarOdometryNet(cfg)
    src, tgt = _pair(cfg)
    out = net(src, tgt)
    assert out.R.shape == (2, 3, 3) and out.t.shape == (2, 3) and out.hidden.shape == (2, net.hidden_size)
    eye = torch.eye(3).expand(2, 3, 3)
    assert torch.allclose(out.R @ out.R.transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(out.confidence.sum(1), torch.ones(2), atol=1e-5)
    assert torch.allclose(out.R, eye, atol=0.05)  # starts near the identity
    # samples of a batch are independent; the GRU state changes the output
    single = net(tuple(x[:1] for x in src), tuple(x[:1] for x in tgt))
    assert torch.allclose(single.t, out.t[:1], atol=1e-5)
    again = net(src, tgt, out.hidden)
    assert not torch.allclose(again.t, out.t)


def test_importing_the_core_does_not_import_torch():
    code = "import sys, super4dr_core.odometry, super4dr_core.pipeline; print('torch' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "False"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """Train a tiny network for two epochs on a simulated bag (no ground truth used), validate on it."""
    tmp = tmp_path_factory.mktemp("train")
    simple_world.record(tmp / "rec", 40, seed=3, movers=0)
    cfg = from_dict(TrainConfig, {"epochs": 1, "batch_size": 4, "network": TINY})
    train_seq = load_sequence(tmp / "rec", cfg.network, gt_topic=None)
    val_seq = load_sequence(tmp / "rec", cfg.network)
    assert train_seq.gt is None and val_seq.gt is not None
    history = train([train_seq], cfg, tmp / "ckpt.pt", val_seqs=[val_seq])
    return tmp, cfg, history


def test_training_writes_a_weights_only_checkpoint_and_resumes(tiny_checkpoint):
    tmp, _, history = tiny_checkpoint
    assert len(history) == 1 and {"cd", "co", "tg", "ga", "fc", "cm", "loss", "val_t_rel"} <= set(history[0])
    ckpt = torch.load(tmp / "ckpt.pt", weights_only=True)
    assert ckpt["version"] == 1 and ckpt["network"]["n_points"] == 48 and ckpt["epoch"] == 0
    net, _ = load_checkpoint(tmp / "ckpt.pt")
    assert not net.training
    more = from_dict(TrainConfig, {"epochs": 2, "batch_size": 4, "network": TINY})
    resumed = train([load_sequence(tmp / "rec", more.network, gt_topic=None)], more, tmp / "ckpt.pt", resume=True)
    assert [h["epoch"] for h in resumed] == [0, 1]


def test_learned_estimator_in_radar_odometry(tiny_checkpoint):
    tmp, _, _ = tiny_checkpoint
    scans, _ = simple_world.scans(30, seed=3)
    for refine in (True, False):
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(tmp / "ckpt.pt"), "refine": refine}}))
        poses, statuses = [], set()
        for s in scans:
            poses.append(odo.register_scan(s))
            statuses.add(odo.last_step.status)
        statuses.discard("initialized")
        assert np.isfinite(np.asarray(poses)).all()
        assert statuses == ({"registered"} if refine else {"learned"})
    odo.reset()
    assert odo.learned._prev is None and odo.learned._hidden is None
    with pytest.raises(Exception, match="model.path"):
        from_dict(OdometryConfig, {"estimator": "learned"})


def test_odometry_cli_with_a_model(tiny_checkpoint, tmp_path):
    tmp, _, _ = tiny_checkpoint
    r = run([exe("super4dr"), "odometry", str(tmp / "rec"), "--model", str(tmp / "ckpt.pt"), "--gt-topic",
             "/ground_truth/odom", "--out", str(tmp_path / "out"), "--quiet"])
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["scans"] == 40 and summary["metrics"]["t_rel"] < 0.1  # refined by the registration
    assert "model" in (tmp_path / "out" / "config.yaml").read_text()
    r = run([exe("super4dr"), "odometry", str(tmp / "rec"), "--model", str(tmp / "missing.pt"), "--out",
             str(tmp_path / "x")])
    assert r.returncode == 2 and "cannot load model" in r.stderr


def test_odometry_teacher_poses_follow_the_augmentation(tmp_path):
    """With the geometric odometry as teacher, a reversed and shifted segment keeps teacher steps that map its
    (shifted) points exactly as the original step maps the original points."""
    from super4dr_core.geometry import make_pose
    from super4dr_core.odometry.network import PreparedScan
    from super4dr_core.odometry.train import _augment, _teacher_steps

    rng = np.random.default_rng(0)
    P0, P1 = np.eye(4), make_pose(np.array([[0.99500417, -0.09983342, 0], [0.09983342, 0.99500417, 0], [0, 0, 1]]),
                                   [0.8, 0.1, 0.0])
    x1 = rng.normal(0, 10, (16, 3)).astype(np.float32)
    x0 = (x1 @ P1[:3, :3].T + P1[:3, 3]).astype(np.float32)  # the same points seen from frame 0
    frames = [PreparedScan(x0, np.zeros((16, 0), np.float32), np.zeros(16, np.int64), 0, P0),
              PreparedScan(x1, np.zeros((16, 0), np.float32), np.zeros(16, np.int64), 1, P1)]
    cfg = TrainConfig(reverse_prob=1.0)
    aug = _augment(frames, rng, cfg)  # reversed: frame 1 first
    R, t = _teacher_steps([aug[0]], [aug[1]])
    mapped = aug[1].xyz @ R[0].numpy().T + t[0].numpy()
    assert np.allclose(mapped, aug[0].xyz, atol=1e-4)

    simple_world.record(tmp_path / "rec", 20, seed=1, movers=0)
    seq = load_sequence(tmp_path / "rec", from_dict(NetworkConfig, TINY), teacher=True)
    assert np.allclose(seq.scans[0].teacher_pose, np.eye(4)) and seq.scans[-1].teacher_pose[0, 3] > 5.0
