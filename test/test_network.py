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
from scipy.spatial.transform import Rotation

from proc_helpers import exe, run
from super4dr_core.config import from_dict
from super4dr_core.odometry import OdometryConfig, RadarOdometry
from super4dr_core.odometry.checkpoint import load_checkpoint
from super4dr_core.odometry.config import NetworkConfig
from super4dr_core.odometry.network import RadarOdometryNet, batch_scans
from super4dr_core.odometry.scans import prepare_scan
from super4dr_core.odometry.train import TrainConfig, load_sequence, save_untrained, train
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
    assert torch.allclose(out.R, eye, atol=0.05)  # a small step
    # samples of a batch are independent
    single = net(tuple(x[:1] for x in src), tuple(x[:1] for x in tgt))
    assert torch.allclose(single.t, out.t[:1], atol=1e-5)
    # the learned terms start at zero (a soft trimmed ICP); once they are not, the GRU state changes the output
    with torch.no_grad():
        torch.nn.init.normal_(net.confidence[-1].weight, std=0.5)
    out = net(src, tgt)
    again = net(src, tgt, out.hidden)
    assert not torch.allclose(again.t, out.t)
    # the source encoding serves as the next step's target encoding
    reused = net(src, tgt, None, None, net.encode(tgt[0] - tgt[0].mean(1, keepdim=True), tgt[1], tgt[2])[:2])
    assert torch.allclose(reused.t, out.t, atol=1e-5) and torch.allclose(reused.R, out.R, atol=1e-5)


def _moved_scan(cfg, yaw_deg, shift, seed=0):
    """A simulated scan and the same points seen from a frame moved by (yaw, shift): (source, target, T)."""
    from super4dr_core.geometry import make_pose
    from super4dr_core.odometry.scans import PreparedScan

    scans, _ = simple_world.scans(1, seed=seed)
    p = prepare_scan(scans[0].xyz, None, None, cfg, np.random.default_rng(seed))
    a = np.radians(yaw_deg)
    T = make_pose(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]), shift)
    src = PreparedScan(((p.xyz - T[:3, 3]) @ T[:3, :3]).astype(np.float32), p.features, p.labels)  # T^-1 x
    return batch_scans([src]), batch_scans([p]), T


def test_untrained_network_registers_a_moved_scan():
    """The correspondence steps start as a soft trimmed ICP: before any training, the step of a scan moved by
    1.5 deg and 0.4 m is recovered to a few cm; started from the exact motion (the prior), it stays there."""
    torch.manual_seed(0)
    cfg = NetworkConfig()
    net = RadarOdometryNet(cfg)
    src, tgt, T = _moved_scan(cfg, 1.5, [0.4, -0.1, 0.0])
    with torch.no_grad():
        out = net(src, tgt)
        err_t = float(np.linalg.norm(out.t[0].numpy() - T[:3, 3]))
        assert err_t < 0.05, err_t
        yaw = float(np.degrees(np.arctan2(float(out.R[0, 1, 0]), float(out.R[0, 0, 0]))))
        assert abs(yaw - 1.5) < 0.2, yaw
        assert abs(float(out.t[0, 2])) < 1e-6 and torch.allclose(out.R[0, 2], torch.tensor([0.0, 0.0, 1.0]))
        prior = (torch.as_tensor(T[None, :3, :3], dtype=torch.float32),
                 torch.as_tensor(T[None, :3, 3], dtype=torch.float32))
        exact = net(src, tgt, None, prior)
        assert float(np.linalg.norm(exact.t[0].numpy() - T[:3, 3])) < 0.01


# the parameter groups the pose depends on (the regression heads are off by default: nothing depends on them)
POSE_GROUPS = ("conv_small", "conv_large", "clusters", "cost.cost", "cost.w_cost", "cost.w_patch", "cost.match",
               "cost.log_sigma", "confidence", "log_sigma_confidence", "gru")


def _consecutive_scans(cfg):
    """Two consecutive simulated scans (other points, noise) as (source = the second, target = the first) and
    the true step T_first_second."""
    scans, poses = simple_world.scans(2, seed=5)
    rng = np.random.default_rng(5)
    tgt, src = (prepare_scan(s.xyz, None, None, cfg, rng) for s in scans)
    return batch_scans([src]), batch_scans([tgt]), np.linalg.inv(poses[0]) @ poses[1]


def _group_gradients(net, loss) -> dict[str, float]:
    net.zero_grad()
    loss.backward()
    norms: dict[str, float] = {}
    for name, p in net.named_parameters():
        group = next((g for g in POSE_GROUPS if name.startswith(g + ".") or name == g), name.split(".")[0])
        norms[group] = norms.get(group, 0.0) + (0.0 if p.grad is None else float(p.grad.norm()))
    return norms


@pytest.mark.parametrize("term", ["cd", "co", "tg", "ga"])
def test_every_pose_parameter_group_gets_a_gradient_from_the_first_step(term):
    """Untrained, each pose loss reaches every parameter group the pose depends on (no all-zero gating); the
    GRU through the second step's confidence. L_fc reaches the encoder (the features it contrasts)."""
    from super4dr_core.odometry.losses import LossConfig, SelfSupervisedObjective

    torch.manual_seed(0)
    cfg = NetworkConfig()
    net = RadarOdometryNet(cfg)
    src, tgt, T = _consecutive_scans(cfg)
    first = net(src, tgt)
    out = net(src, tgt, first.hidden)
    only = {k: k == term for k in ("cd", "co", "tg", "ga", "fc", "cm")}
    teacher = (torch.as_tensor(T[None, :3, :3], dtype=torch.float32),
               torch.as_tensor(T[None, :3, 3], dtype=torch.float32))
    objective = SelfSupervisedObjective(LossConfig(**only, teacher="odometry"))
    if term == "tg":  # the teacher is used where it aligns better than the prediction: move the prediction off
        out.t.data += torch.tensor([[0.3, 0.0, 0.0]])
    loss, _ = objective.pair(out.R, out.t, src[0], tgt[0], out.features_source, out.features_target, src[2], tgt[2],
                             teacher)
    norms = _group_gradients(net, loss)
    missing = [g for g in POSE_GROUPS if norms.get(g, 0.0) == 0.0]
    assert not missing, (term, norms)


def test_feature_contrast_reaches_the_encoder():
    from super4dr_core.odometry.losses import feature_contrast_loss, transform

    torch.manual_seed(0)
    cfg = NetworkConfig()
    net = RadarOdometryNet(cfg)
    src, tgt, _ = _consecutive_scans(cfg)
    out = net(src, tgt)
    norms = _group_gradients(net, feature_contrast_loss(transform(out.R, out.t, src[0]), tgt[0],
                                                        out.features_source, out.features_target))
    assert norms["conv_small"] > 0 and norms["conv_large"] > 0, norms


def test_point_features_flag_movers_by_their_doppler_residual():
    """The Doppler residual against the scan's ego velocity is near zero on static points and large on movers;
    `index` maps each prepared point back to its scan."""
    from super4dr_core.odometry.scans import point_features

    scans, _ = simple_world.scans(1, seed=2, with_rrv=True, movers=10)
    s = scans[0]
    rcs = np.linspace(-10, 20, len(s.xyz))
    feats = point_features(s.xyz, s.rrv, rcs)
    residual = np.abs(feats[:, 0])
    assert np.median(residual[:-10]) < 0.1 and residual[-10:].min() > 1.0  # the last 10 points are the movers
    np.testing.assert_allclose(feats[:, 1], rcs * 0.05)
    assert not point_features(s.xyz, None, None).any()  # xyz only: zeros, not guesses
    cfg = NetworkConfig(use_features=True)
    p = prepare_scan(s.xyz, s.rrv, rcs, cfg, np.random.default_rng(0))
    np.testing.assert_allclose(p.xyz, s.xyz[p.index].astype(np.float32))
    np.testing.assert_allclose(p.features[:, 1], feats[p.index, 1], atol=1e-6)
    # the ego velocity is re-estimated on the height-filtered points: residuals agree to a few cm/s
    assert np.abs(p.features[:, 0] - feats[p.index, 0]).max() < 0.05


def test_doppler_residual_against_a_given_velocity_when_movers_outvote_the_scene():
    """A scan where oncoming traffic outnumbers the static points: the scan's own RANSAC takes the traffic for the
    scene (static residuals large), the given (e.g. the estimator's guarded) ego velocity does not."""
    from super4dr_core.odometry.scans import point_features

    scans, _ = simple_world.scans(1, seed=4, points=100, with_rrv=True, movers=200)
    s = scans[0]
    static, movers = slice(0, len(s.xyz) - 200), slice(len(s.xyz) - 200, None)
    own = np.abs(point_features(s.xyz, s.rrv, None)[:, 0])
    assert np.median(own[static]) > 1.0 and np.median(own[movers]) < 0.1  # locked onto the traffic
    given = np.abs(point_features(s.xyz, s.rrv, None, velocity_mps=np.array([8.0, 0.0, 0.0]))[:, 0])
    assert np.median(given[static]) < 0.1 and given[movers].min() > 1.0


def test_untrained_feature_model_trusts_movers_less_and_its_doppler_prior_learns():
    """With point features the untrained confidence already ranks static points above movers by their Doppler
    residual (a prior like the geometric mover check), and the prior's sigma gets a gradient from L_cd."""
    from sklearn.metrics import roc_auc_score

    from super4dr_core.odometry.losses import LossConfig, SelfSupervisedObjective

    torch.manual_seed(0)
    cfg = NetworkConfig(use_features=True)
    net = RadarOdometryNet(cfg)
    scans, _ = simple_world.scans(2, seed=2, with_rrv=True, movers=30)
    rng = np.random.default_rng(0)
    tgt, src = (prepare_scan(s.xyz, s.rrv, None, cfg, rng) for s in scans)
    mover = src.index >= len(scans[1].xyz) - 30  # the last 30 points of each scan are the movers
    assert 5 < mover.sum() < len(mover)
    out = net(batch_scans([src]), batch_scans([tgt]))
    w = out.confidence[0].detach().numpy()
    assert roc_auc_score(~mover, w) > 0.9
    loss, _ = SelfSupervisedObjective(LossConfig(cd=True, co=False, tg=False, ga=False, fc=False, cm=False)).pair(
        out.R, out.t, *(torch.as_tensor(x)[None] for x in (src.xyz, tgt.xyz)), out.features_source,
        out.features_target, torch.as_tensor(src.labels)[None], torch.as_tensor(tgt.labels)[None], None)
    loss.backward()
    assert net.log_sigma_doppler.grad is not None and float(net.log_sigma_doppler.grad.abs()) > 0
    assert RadarOdometryNet(NetworkConfig()).log_sigma_doppler is None  # xyz-only models: no such parameter


def test_planar_kabsch_and_its_gradient():
    from super4dr_core.odometry.kabsch import planar_kabsch

    torch.manual_seed(0)
    a = torch.randn(2, 40, 3, dtype=torch.float64) * 5
    yaw = 0.3
    R = torch.tensor([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]],
                     dtype=torch.float64)
    b = a @ R.T + torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64)
    w = torch.rand(2, 40, dtype=torch.float64) + 0.1
    Rp, tp = planar_kabsch(a, b, w)
    assert torch.allclose(Rp, R.expand(2, 3, 3), atol=1e-9)
    assert torch.allclose(tp, torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64).expand(2, 3), atol=1e-9)
    b_noisy = (b + 0.05 * torch.randn_like(b)).requires_grad_()
    w = w.requires_grad_()
    assert torch.autograd.gradcheck(lambda x, v: planar_kabsch(a, x, v), (b_noisy, w))


def test_knn_and_fps_kernels_match_their_references():
    from super4dr_core.odometry.network import knn
    from super4dr_core.odometry.scans import farthest_point_sampling

    rng = np.random.default_rng(0)
    q = torch.as_tensor(rng.normal(0, 10, (2, 100, 3)), dtype=torch.float32)
    r = torch.as_tensor(rng.normal(0, 10, (2, 80, 3)), dtype=torch.float32)
    ref = torch.cdist(q, r).topk(8, dim=-1, largest=False).indices
    assert torch.equal(knn(q, r, 8), ref)
    x = rng.normal(0, 10, (300, 3))
    fast = farthest_point_sampling(x, 64, np.random.default_rng(1))
    slow = farthest_point_sampling(x, 64, np.random.default_rng(1), backend="python")
    assert np.array_equal(fast, slow) and len(set(fast.tolist())) == 64


def test_grid_knn_kernel_equals_the_brute_force(vod_bag):
    """The grid search (the network's neighbour search) returns the brute force's indices, index for index, ties
    included (the k smallest (distance, index) pairs): on real VoD scans prepared as the network's input (short
    scans padded with repeated points) against a 10-scan submap's size, and on random clouds with duplicates and
    integer coordinates."""
    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry._kernels import knn_brute, knn_grid

    cfg = NetworkConfig()
    rng = np.random.default_rng(0)
    with BagReader(vod_bag) as bag:
        scans = [prepare_scan(s.xyz, None, None, cfg, rng).xyz.astype(np.float64)
                 for s, _ in zip(bag.radar_scans("/radar/points"), range(40))]
    pairs = [(scans[i][None], np.concatenate(scans[max(0, i - 4):i])[None]) for i in range(1, len(scans))]
    for _ in range(200):
        n, m = rng.integers(1, 200, 2)
        q, r = rng.normal(0, rng.uniform(0.1, 10), (2, n, 3)), rng.normal(0, 5, (2, m, 3))
        if rng.random() < 0.5:  # exact ties
            q, r = np.round(q), np.round(r)
        r[:, : m // 3] = r[:, :1]  # duplicates
        pairs.append((q, r))
    for q, r in pairs:
        for k in {1, 8, 16, r.shape[1]}:
            k = min(k, r.shape[1])
            assert np.array_equal(knn_grid(q, r, k), knn_brute(q, r, k))


def test_dbscan_labels_equal_scikit_learns(vod_bag):
    """The network's clustering (the numba kernel, and its reference from scipy's pairs and connected components)
    gives scikit-learn's DBSCAN labels, label for label, on real VoD scans and on random clouds of every density
    (border points included)."""
    from sklearn.cluster import DBSCAN

    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry.scans import dbscan_labels

    with BagReader(vod_bag) as bag:
        clouds = [s.xyz.astype(np.float64) for s, _ in zip(bag.radar_scans("/radar/points"), range(60))]
    rng = np.random.default_rng(0)
    clouds += [rng.normal(0, rng.uniform(0.3, 6), (rng.integers(1, 400), 3)) for _ in range(200)]
    clusters = 0
    for xyz in clouds:
        for eps, min_samples in ((3.0, 3), (1.0, 5)):
            expected = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(xyz)
            for backend in ("numba", "scipy"):
                ours = dbscan_labels(xyz, eps, min_samples, backend)
                assert np.array_equal(ours, expected), backend
            clusters += ours.max() + 1
    assert clusters > 1000
    for backend in ("numba", "scipy"):
        assert len(dbscan_labels(np.zeros((0, 3)), 3.0, 3, backend)) == 0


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
    from super4dr_core.odometry.train import best_checkpoint_path

    assert load_checkpoint(best_checkpoint_path(tmp / "ckpt.pt"))[1]["epoch"] == 0  # validated: the best epoch kept
    more = from_dict(TrainConfig, {"epochs": 2, "batch_size": 4, "network": TINY})
    resumed = train([load_sequence(tmp / "rec", more.network, gt_topic=None)], more, tmp / "ckpt.pt", resume=True)
    assert [h["epoch"] for h in resumed] == [0, 1]


def test_training_writes_its_curve_beside_the_checkpoint(tiny_checkpoint):
    import cv2

    from super4dr_core.eval.training_curve import curve_path

    tmp, _, history = tiny_checkpoint
    batches = history[0]["batches"]
    assert set(batches) >= {"cd", "tg", "loss"} and len(batches["loss"]) >= 2  # every batch, not only the mean
    assert np.isclose(np.mean(batches["loss"]), history[0]["loss"])
    png = cv2.imread(str(curve_path(tmp / "ckpt.pt")))
    assert png is not None and png.shape[1] > 1000  # two panels: the loss terms and the validation metrics
    assert png.std() > 10  # drawn, not blank


def test_trained_checkpoint_moved_from_its_initialisation_on_held_out_data(tiny_checkpoint, tmp_path):
    """Training changes what the network does on a sequence it never saw (seed 4; trained on seed 3): its steps
    differ from those of its own initialisation (same seed, same config) by more than rounding."""
    from super4dr_core.odometry.train import infer_sequence

    tmp, cfg, _ = tiny_checkpoint
    save_untrained(cfg, tmp_path / "init.pt")
    simple_world.record(tmp_path / "held_out", 30, seed=4, movers=0)
    seq = load_sequence(tmp_path / "held_out", cfg.network, gt_topic=None)
    trained = infer_sequence(load_checkpoint(tmp / "ckpt.pt")[0], seq.scans)
    initial = infer_sequence(load_checkpoint(tmp_path / "init.pt")[0], seq.scans)
    gap = np.abs(trained[:, :3, 3] - initial[:, :3, 3]).max()
    assert gap > 1e-3, gap


def test_learned_estimator_in_radar_odometry(tiny_checkpoint):
    from super4dr_core.geometry import with_yaw_of

    tmp, _, _ = tiny_checkpoint
    scans, _ = simple_world.scans(30, seed=3)
    # (refine, rotation, yaw); the default: refined, the network's roll and pitch under the registration's heading
    for refine, rotation, yaw in ((True, "network", "registration"), (True, "network", "network"),
                                  (True, "registration", "network"), (False, "network", "registration")):
        model = {"path": str(tmp / "ckpt.pt"), "refine": refine, "rotation": rotation, "yaw": yaw}
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": model}))
        poses, statuses, rotation_gaps, tilt_gaps = [], set(), [], []
        for s in scans:
            poses.append(odo.register_scan(s))
            statuses.add(odo.last_step.status)
            if len(poses) > 1:  # the step's rotation against the network's, whole and its tilt
                step, net = (np.linalg.inv(poses[-2]) @ poses[-1])[:3, :3], odo.learned._last[:3, :3]
                rotation_gaps.append(np.abs(step - net).max())
                tilt_gaps.append(np.abs(with_yaw_of(step, net) - net).max())
        statuses.discard("initialized")
        assert np.isfinite(np.asarray(poses)).all()
        assert statuses == ({"registered"} if refine else {"learned"})
        if rotation == "network" and (yaw == "network" or not refine):  # the whole rotation is the network's
            assert max(rotation_gaps) < 1e-6
        elif rotation == "network":  # the registration moved the heading only (model.tilt: network)
            assert max(rotation_gaps) > 1e-4 and max(tilt_gaps) < 1e-6
        else:  # the registration moved it
            assert max(rotation_gaps) > 1e-4
    odo.reset()
    assert not odo.learned._history and odo.learned._hidden is None
    with pytest.raises(Exception, match="model.path"):
        from_dict(OdometryConfig, {"estimator": "learned"})


def test_refined_learned_mode_takes_its_tilt_from_the_registration(tmp_path):
    """`model.tilt: registration`: the planar network gives the heading, roll and pitch come from the
    registration. With a network that gets the heading right (a stand-in returning the true yaw step on the
    prior's tilt), a pitching platform is tracked as well as by the geometric estimator, instead of keeping its
    first tilt (with `tilt: network` the planar steps never change it)."""
    from super4dr_core.geometry import with_yaw_of

    save_untrained(from_dict(TrainConfig, {"network": TINY}), tmp_path / "untrained.pt")
    scans, truth = simple_world.scans(100, seed=4, pitch_rate=0.01)
    steps = [np.eye(4)] + [np.linalg.inv(a) @ b for a, b in zip(truth[:-1], truth[1:])]

    class TrueHeading:
        k = 0

        def step(self, scan, prior, velocity_mps=None):
            step = prior.copy() if prior is not None else np.eye(4)
            step[:3, :3] = with_yaw_of(step[:3, :3], steps[self.k][:3, :3])
            self.k += 1
            return step

    def pitch_deg(T):
        return np.degrees(Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")[1])

    true_pitch = np.array([pitch_deg(T) for T in truth])
    errors = {}
    learned = {"model": {"path": str(tmp_path / "untrained.pt"), "tilt": "registration", "yaw": "network"}}
    # the geometric estimator from the same constant-velocity tilt the stand-in keeps (its default level guess:
    # 0.64 deg here, the stand-in 1.19, the geometric one without the level guess 0.98)
    for name, config in (("learned", learned), ("geometric", {"registration": {"level_guess": False}})):
        odo = RadarOdometry(from_dict(OdometryConfig, config))
        if name == "learned":
            odo.learned = TrueHeading()
        est = np.array([pitch_deg(odo.register_scan(s)) for s in scans])
        errors[name] = float(np.abs(est - true_pitch).max())
    assert np.ptp(true_pitch) > 3.0  # the platform pitches by several degrees (a frozen tilt errs by that much)
    assert errors["learned"] < max(1.25 * errors["geometric"], errors["geometric"] + 0.3), errors


def test_refined_learned_mode_takes_its_yaw_from_the_registration(tmp_path):
    """`model.yaw: registration`: the step's heading is the registration's (solved from the network's guess), its
    roll and pitch the network's. A stand-in network whose heading is 0.3 deg off each step drifts with the
    network's yaw; with the registration's the heading stays near the truth, and the tilt stays the stand-in's."""
    save_untrained(from_dict(TrainConfig, {"network": TINY}), tmp_path / "untrained.pt")
    scans, truth = simple_world.scans(60, seed=4)
    bias = Rotation.from_euler("z", 0.3, degrees=True).as_matrix()
    tilt = Rotation.from_euler("y", 0.05, degrees=True).as_matrix()  # the stand-in's own pitch, per step

    class BiasedHeading:
        def step(self, scan, prior, velocity_mps=None):
            step = prior.copy() if prior is not None else np.eye(4)
            if prior is not None:  # its heading: the guess's planar rotation, 0.3 deg too far; its own tilt
                yaw = Rotation.from_matrix(prior[:3, :3]).as_euler("ZYX")[0]
                step[:3, :3] = bias @ Rotation.from_euler("z", yaw).as_matrix() @ tilt
            return step

    def euler_deg(T):
        return np.degrees(Rotation.from_matrix(T[:3, :3]).as_euler("ZYX"))

    true = np.array([euler_deg(T) for T in truth])
    est = {}
    for yaw in ("network", "registration"):
        config = {"model": {"path": str(tmp_path / "untrained.pt"), "yaw": yaw}}
        odo = RadarOdometry(from_dict(OdometryConfig, config))
        odo.learned = BiasedHeading()
        est[yaw] = np.array([euler_deg(odo.register_scan(s)) for s in scans])
    heading_error = {k: float(np.abs(v[:, 0] - true[:, 0]).max()) for k, v in est.items()}
    assert heading_error["network"] > 5.0 and heading_error["registration"] < 1.0, heading_error
    # the network's pitch kept in both (0.05 deg per step after the first)
    assert abs(est["registration"][-1, 1] - 0.05 * (len(scans) - 1)) < 0.2, est["registration"][-1]


def test_refined_learned_mode_keeps_the_networks_height_with_its_tilt(tmp_path):
    """`model.tilt: network` (the default): a step's height (its z) is the network's, as its roll and pitch are
    (a planar network: level ground; held out on the VoD bags t_rel 0.0292 -> 0.0255); `tilt: registration` takes
    all three from the registration. A stand-in network with the true steps plus a climb of 5 cm a step, on a level
    street: with its tilt the poses climb with it, with the registration's they stay on the street."""
    save_untrained(from_dict(TrainConfig, {"network": TINY}), tmp_path / "untrained.pt")
    scans, truth = simple_world.scans(40, seed=4)
    steps = [np.eye(4)] + [np.linalg.inv(a) @ b for a, b in zip(truth[:-1], truth[1:])]

    class Climbing:
        k = 0

        def step(self, scan, prior, velocity_mps=None):
            step = steps[self.k].copy()
            step[2, 3] += 0.05 if self.k else 0.0
            self.k += 1
            return step

    true_height = (np.linalg.inv(truth[0]) @ truth[-1])[2, 3]
    height = {}
    for tilt in ("network", "registration"):
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(tmp_path / "untrained.pt"),
                                                                 "tilt": tilt}}))
        odo.learned = Climbing()
        height[tilt] = [odo.register_scan(s) for s in scans][-1][2, 3] - true_height
    assert abs(true_height) < 0.1 and height["network"] == pytest.approx(0.05 * (len(scans) - 1), abs=0.1), height
    assert abs(height["registration"]) < 0.5, height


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
    from super4dr_core.odometry.scans import PreparedScan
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


def test_build_target_poses_the_last_scans_into_the_previous_frame():
    from super4dr_core.geometry import invert, make_pose
    from super4dr_core.odometry.scans import PreparedScan, build_target

    rng = np.random.default_rng(0)
    world = rng.normal(0, 10, (60, 3))
    poses = [make_pose(None, [0.0, 0.0, 0.0]), make_pose(None, [1.0, 0.5, 0.0]), make_pose(None, [2.0, 1.0, 0.0])]
    scans = []
    for i, P in enumerate(poses):  # the same static points seen from each pose, two clusters per scan
        local = (world - P[:3, 3]) @ P[:3, :3]
        scans.append(PreparedScan(local.astype(np.float32), np.zeros((60, 0), np.float32),
                                  (np.arange(60) >= 30).astype(np.int64), i))
    cfg = NetworkConfig(target_points=90)
    target, idx = build_target(scans, poses, cfg, rng)
    assert target.xyz.shape == (90, 3) and target.stamp_ns == 2 and idx.shape == (90,) and idx.max() < 180
    in_last = (world - poses[-1][:3, 3]) @ poses[-1][:3, :3]
    d = np.linalg.norm(target.xyz[:, None] - in_last[None], axis=-1).min(1)
    assert d.max() < 1e-4  # every sampled point is a point of the scene in the last scan's frame
    assert target.labels.max() + 1 == len(np.unique(target.labels)) and len(np.unique(target.labels)) > 2
    assert build_target(scans[-1:], poses[-1:], cfg, rng)[0] is scans[-1]  # scan-to-scan: the scan itself
    assert np.allclose(invert(poses[0]) @ poses[0], np.eye(4))


def test_training_and_inference_with_a_submap_target(tmp_path):
    """target_scans > 1: training windows carry the history, targets are posed by the geometric odometry (no
    labels); without those poses training refuses; the learned estimator builds its targets from its own steps."""
    from super4dr_core.errors import ConfigError

    simple_world.record(tmp_path / "rec", 30, seed=2, movers=0)
    cfg = from_dict(TrainConfig, {"epochs": 1, "batch_size": 4, "segment_length": 4,
                                  "network": {**TINY, "target_scans": 3, "target_points": 96},
                                  "losses": {"teacher": "odometry"}})
    with pytest.raises(ConfigError, match="teacher"):
        train([load_sequence(tmp_path / "rec", cfg.network, gt_topic=None)], cfg, tmp_path / "x.pt")
    seq = load_sequence(tmp_path / "rec", cfg.network, gt_topic=None, teacher=True)
    history = train([seq], cfg, tmp_path / "ckpt.pt", val_seqs=[load_sequence(tmp_path / "rec", cfg.network)])
    assert np.isfinite(history[0]["loss"]) and history[0]["val_t_rel"] < 0.2
    scans, _ = simple_world.scans(20, seed=2)
    odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(tmp_path / "ckpt.pt"), "refine": False}}))
    poses = [odo.register_scan(s) for s in scans]
    assert len(odo.learned._history) == 3 and np.isfinite(np.asarray(poses)).all()


def test_shipped_checkpoint_tracks_a_real_vod_sequence(vod_bag):
    """The shipped checkpoint (trained self-supervised on the five shared VoD bags) loads weights_only with the
    network of its training config, and tracks a real VoD sequence with the accuracy of the model card, alone and
    refined (delft_23: t_rel 0.027 / 0.028 m/m, r_rel 0.037 / 0.028 deg/m; KISS-ICP there: 0.028 / 0.040)."""
    from pathlib import Path

    import super4dr_core.odometry as odometry_pkg
    from super4dr_core.config import load_yaml, to_dict
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.io.bags import BagReader
    from super4dr_core.types import Trajectory

    models = Path(odometry_pkg.__file__).parent / "models"
    ckpt = torch.load(models / "vod_xyz.pt", weights_only=True)
    assert ckpt["network"] == to_dict(load_yaml(TrainConfig, models / "train_vod_xyz.yaml").network)
    with BagReader(vod_bag) as bag:
        scans = list(bag.radar_scans("/radar/points"))
        gt = Trajectory(*bag.odometry("/ground_truth/odom"))
    # network alone (measured 0.0265 / 0.0373) and refined by the registration (default, its heading: 0.0283 /
    # 0.0278; with the network's, `model.yaw: network`, 0.0291 / 0.0378)
    for refine, limits in ((False, (0.04, 0.06)), (True, (0.035, 0.05))):
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(models / "vod_xyz.pt"),
                                                                 "refine": refine}}))
        poses = [odo.register_scan(s) for s in scans]
        m = evaluate_odometry(gt, Trajectory([s.stamp_ns for s in scans], np.asarray(poses)))
        assert m.t_rel < limits[0] and m.r_rel < limits[1], (refine, m.t_rel, m.r_rel)


def test_on_hills_the_registration_tilt_tracks_pitch_and_the_default_keeps_its_first(tmp_path):
    """Simulated rolling hills of 8 % grade (`simple_world`, max_grade 0.08: +-4.6 deg of pitch, 4 m of height):
    with the shipped checkpoint, `model.tilt: registration` follows the pitch (measured 2026-12-25: max error 0.6
    deg, t_rel 0.002) like the geometric estimator (earlier: 2.1 deg, 0.005 with its level guess; 1.4 deg, 0.003
    without); the default `tilt: network` keeps the first tilt (4.5 deg, t_rel 0.031 under the registration's
    heading, 0.040 under the network's): the cost of its better rotation on the flat VoD bags, measured and kept
    as an option."""
    from pathlib import Path

    import super4dr_core.odometry as odometry_pkg
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.types import Trajectory

    model = str(Path(odometry_pkg.__file__).parent / "models" / "vod_xyz.pt")
    scans, truth = simple_world.scans(250, seed=0, max_grade=0.08)
    gt = Trajectory([s.stamp_ns for s in scans], np.stack(truth))

    def pitch_deg(poses):
        return np.degrees(Rotation.from_matrix(np.stack(poses)[:, :3, :3]).as_euler("ZYX")[:, 1])

    true_pitch = pitch_deg(truth)
    assert np.ptp(true_pitch) > 8.0
    result = {}
    for name, cfg in (("geometric", {}), ("default", {"model": {"path": model}}),
                      ("registration", {"model": {"path": model, "tilt": "registration", "yaw": "network"}})):
        odo = RadarOdometry(from_dict(OdometryConfig, cfg))
        poses = [odo.register_scan(s) for s in scans]
        m = evaluate_odometry(gt, Trajectory(gt.stamps_ns, np.stack(poses)))
        result[name] = (float(np.abs(pitch_deg(poses) - true_pitch).max()), m.t_rel)
    assert result["registration"][0] < 2.0 and result["geometric"][0] < 2.5, result
    assert result["registration"][1] < 0.01 and result["geometric"][1] < 0.01, result
    assert result["default"][0] > 3.5, result  # frozen: it errs by the hill's pitch


def test_learned_estimator_gives_the_network_its_guarded_doppler_velocity(tmp_path, monkeypatch):
    """With Doppler the estimator hands the network the ego velocity it accepted (or, when its guard rejected a
    scan's, the last accepted one) for the Doppler residual feature, not a second per-scan estimate."""
    from super4dr_core.odometry.learned import LearnedMotion

    save_untrained(from_dict(TrainConfig, {"network": {"n_points": 64, "width": 8, "use_features": True}}),
                   tmp_path / "features.pt")
    given = []
    step = LearnedMotion.step

    def spy(self, scan, prior=None, velocity_mps=None):
        given.append(None if velocity_mps is None else np.array(velocity_mps))
        return step(self, scan, prior, velocity_mps)

    monkeypatch.setattr(LearnedMotion, "step", spy)
    odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(tmp_path / "features.pt")}}))
    scans, _ = simple_world.scans(8, seed=1, with_rrv=True, movers=10)
    for s in scans:
        odo.register_scan(s)
        assert given[-1] is not None
        np.testing.assert_allclose(given[-1], odo.last_step.ego_velocity.velocity_mps)
        assert np.abs(given[-1] - [8.0, 0.0, 0.0]).max() < 0.2  # the platform's 8 m/s forward
