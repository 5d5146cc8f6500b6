"""The six self-supervised losses: behaviour on constructed cases, gradients (torch.autograd.gradcheck in float64),
and the objective's switches."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from super4dr_core.odometry import losses as L
from super4dr_core.odometry.kabsch import transform, weighted_kabsch


def _rot_z(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    z, o = torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def _cloud(n=64, seed=0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    # a few blocky clusters 5..30 m away, like radar
    centres = torch.tensor([[10.0, 5.0, 0.5], [20.0, -8.0, 1.0], [15.0, 12.0, 0.0], [28.0, 0.0, 1.5]],
                           dtype=torch.float64)
    pts = centres[torch.arange(n) % 4] + 1.5 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    return pts.unsqueeze(0)


def test_cluster_distance_is_zero_aligned_and_grows_with_misalignment():
    x = _cloud()
    assert L.cluster_distance_loss(x, x, epsilon=0.0).item() == pytest.approx(0.0, abs=1e-9)
    shifted = [L.cluster_distance_loss(x + torch.tensor([d, 0.0, 0.0], dtype=torch.float64), x, epsilon=0.0).item()
               for d in (0.2, 0.5, 1.0)]
    assert shifted[0] < shifted[1] < shifted[2]
    # the epsilon hinge forgives small residuals
    assert L.cluster_distance_loss(x + 0.01, x, epsilon=0.05).item() == 0.0


def test_cluster_weighting_favours_large_clusters():
    big = torch.zeros(1, 30, 3, dtype=torch.float64)
    big[0, :, 0] = torch.linspace(0, 3, 30)
    small = torch.tensor([[[20.0, 0.0, 0.0], [20.5, 0.0, 0.0]]], dtype=torch.float64)
    tgt = torch.cat([big, small], 1)
    labels = torch.tensor([[0] * 30 + [1, 1]])
    err_small = tgt.clone()
    err_small[0, 30:, 1] += 1.0  # the small cluster misaligned
    err_big = tgt.clone()
    err_big[0, :2, 1] += 1.0  # as many points of the big cluster misaligned
    w_small = L.cluster_distance_loss(err_small, tgt, labels, labels, epsilon=0.0, min_density=0).item()
    w_big = L.cluster_distance_loss(err_big, tgt, labels, labels, epsilon=0.0, min_density=0).item()
    assert w_big > 5 * w_small
    plain = L.cluster_distance_loss(err_small, tgt, None, None, epsilon=0.0, min_density=0).item()
    assert plain > w_small


def test_density_gate_drops_isolated_points():
    x = _cloud()
    lonely = torch.cat([x, torch.tensor([[[100.0, 100.0, 0.0]]], dtype=torch.float64)], 1)
    gated = L.cluster_distance_loss(lonely, x, epsilon=0.0, min_density=1)
    ungated = L.cluster_distance_loss(lonely, x, epsilon=0.0, min_density=0)
    assert gated.item() < 0.1 * ungated.item()


def test_column_occupancy_gradient_moves_a_rotated_scan_back():
    x = _cloud(120)
    yaw = torch.tensor(0.08, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.SGD([yaw], lr=0.02)
    start = L.column_occupancy_loss(x @ _rot_z(yaw).T.unsqueeze(0), x).item()
    for _ in range(60):
        loss = L.column_occupancy_loss(x @ _rot_z(yaw).transpose(-1, -2), x)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert abs(yaw.item()) < 0.5 * 0.08
    assert loss.item() < start
    assert L.column_occupancy_loss(x, x).item() == pytest.approx(0.0, abs=1e-9)


def test_cs_divergence_is_zero_for_equal_sets_symmetric_and_positive():
    a, b = _cloud(40, 1), _cloud(40, 2)
    assert L.cauchy_schwarz_divergence(a, a).item() == pytest.approx(0.0, abs=1e-9)
    d_ab, d_ba = L.cauchy_schwarz_divergence(a, b).item(), L.cauchy_schwarz_divergence(b, a).item()
    assert d_ab > 0 and d_ab == pytest.approx(d_ba)


def test_weighted_kabsch_recovers_a_transform():
    x = _cloud(50)
    R = _rot_z(torch.tensor([0.3], dtype=torch.float64))
    t = torch.tensor([[1.0, -2.0, 0.5]], dtype=torch.float64)
    y = transform(R, t, x)
    R_est, t_est = weighted_kabsch(x, y, torch.rand(1, 50, dtype=torch.float64) + 0.1)
    assert torch.allclose(R_est, R, atol=1e-9) and torch.allclose(t_est, t, atol=1e-9)


def test_teacher_guidance_selects_improving_teachers_and_pulls_toward_them():
    tgt = _cloud(80)
    src = tgt.clone()  # truth: identity
    R = _rot_z(torch.tensor([0.02], dtype=torch.float64)).requires_grad_(True)
    t = torch.tensor([[0.3, 0.1, 0.0]], dtype=torch.float64, requires_grad=True)
    loss, M = L.teacher_guidance_loss(R, t, src, tgt, iterations=5)
    assert M.item() == 1.0 and loss.item() > 0
    loss.backward()
    assert t.grad[0, 0] > 0  # pulls t toward the teacher (near 0)
    # the teacher's gradient is a stop-gradient L1 pull: sign(T - T_tg) where selected
    _, t_tg = L.teacher_pose(R, t, src, tgt, 5)
    assert torch.allclose(t.grad, torch.sign(t - t_tg).detach())
    # at the truth the teacher has nothing to add
    loss0, _ = L.teacher_guidance_loss(torch.eye(3, dtype=torch.float64).unsqueeze(0),
                                       torch.zeros(1, 3, dtype=torch.float64), src, tgt)
    assert loss0.item() < 1e-9


def test_feature_contrast_prefers_matching_features():
    x = _cloud(30)
    f = torch.randn(1, 30, 16, dtype=torch.float64)
    matched = L.feature_contrast_loss(x, x, f, f).item()
    shuffled = L.feature_contrast_loss(x, x, f, f[:, torch.randperm(30)]).item()
    assert matched < shuffled and matched < math.log(2)


def test_continuous_motion_is_zero_for_constant_acceleration_and_hinged():
    def steps(ts):
        return ([torch.eye(3, dtype=torch.float64).unsqueeze(0)] * len(ts),
                [torch.tensor([[v, 0.0, 0.0]], dtype=torch.float64) for v in ts])

    Rs, ts = steps([1.0, 1.1, 1.2, 1.3])  # constant acceleration
    assert L.continuous_motion_loss(Rs, ts, eps_trans=0.0).item() == pytest.approx(0.0, abs=1e-12)
    Rs, ts = steps([1.0, 1.1, 1.5, 1.2])  # jerk
    assert L.continuous_motion_loss(Rs, ts, eps_trans=0.0).item() > 0.3
    assert L.continuous_motion_loss(Rs, ts, eps_trans=10.0).item() == 0.0
    assert L.continuous_motion_loss(Rs[:2], ts[:2]).item() == 0.0  # needs three steps
    euler = L.rotmat_to_euler(_rot_z(torch.tensor([0.4], dtype=torch.float64)))
    assert torch.allclose(euler, torch.tensor([[0.4, 0.0, 0.0]], dtype=torch.float64), atol=1e-7)


def _dbl(*shape, seed=0):
    return torch.randn(*shape, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))


def test_gradchecks():
    src = (_cloud(12) + 0.3 * _dbl(1, 12, 3, seed=1)).requires_grad_(True)
    tgt = _cloud(12)
    labels = torch.tensor([[0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]])
    assert torch.autograd.gradcheck(lambda s: L.cluster_distance_loss(s, tgt, labels, labels, epsilon=0.01), (src,))
    assert torch.autograd.gradcheck(lambda s: L.column_occupancy_loss(s, tgt, n_rings=6, n_sectors=12), (src,))
    assert torch.autograd.gradcheck(lambda s: L.gmm_alignment_loss(s, tgt), (src,))
    f1, f2 = _dbl(1, 12, 5, seed=2).requires_grad_(True), _dbl(1, 12, 5, seed=3)
    assert torch.autograd.gradcheck(lambda f: L.feature_contrast_loss(src.detach(), tgt, f, f2), (f1,))
    ts = [_dbl(1, 3, seed=k).requires_grad_(True) for k in range(4)]
    Rs = [_rot_z(torch.tensor([0.1 * k], dtype=torch.float64)) for k in range(4)]
    assert torch.autograd.gradcheck(lambda *x: L.continuous_motion_loss(Rs, list(x), eps_trans=0.0), tuple(ts))


def test_objective_switches_terms():
    src, tgt = _cloud(20, 1), _cloud(20, 2)
    f = _dbl(1, 20, 8)
    R, t = torch.eye(3, dtype=torch.float64).unsqueeze(0), torch.zeros(1, 3, dtype=torch.float64)
    full = L.SelfSupervisedObjective()
    _, terms = full.pair(R, t, src, tgt, f, f)
    assert set(terms) == {"cd", "co", "tg", "ga", "fc"}
    only = L.SelfSupervisedObjective(L.LossConfig(co=False, tg=False, fc=False, cm=False))
    total, terms = only.pair(R, t, src, tgt, f, f)
    assert set(terms) == {"cd", "ga"} and total.item() == pytest.approx(terms["cd"] + terms["ga"])
    assert only.segment([R] * 3, [t] * 3)[1] == {}
    assert np.isfinite(full.segment([R] * 3, [t] * 3, epoch=3)[0].item())
