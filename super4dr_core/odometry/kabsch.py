"""Differentiable rigid solves in torch: the batched weighted Kabsch (Umeyama without scale), its planar version
about z, and the point transform. Used by the network's correspondence steps and by the teacher loss."""

from __future__ import annotations

import torch

__all__ = ["planar_kabsch", "transform", "weighted_kabsch"]


def transform(R: torch.Tensor, t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return x @ R.transpose(-1, -2) + t.unsqueeze(-2)


def weighted_kabsch(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched R (B, 3, 3), t (B, 3) minimising sum_i w_i ||R src_i + t - dst_i||^2."""
    w = w / w.sum(-1, keepdim=True).clamp(min=1e-12)
    mu_s = (w.unsqueeze(-1) * src).sum(1)
    mu_d = (w.unsqueeze(-1) * dst).sum(1)
    H = torch.einsum("bn,bni,bnj->bij", w, src - mu_s.unsqueeze(1), dst - mu_d.unsqueeze(1))
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    R = V @ D @ U.transpose(-1, -2)
    return R, mu_d - (R @ mu_s.unsqueeze(-1)).squeeze(-1)


def planar_kabsch(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted Kabsch about z: R (B, 3, 3) a yaw, t (B, 3) with t_z = 0, minimising the weighted squared xy
    distances of R src + t to dst (closed form: yaw = atan2 of the cross-covariance's skew over its trace)."""
    w = w / w.sum(-1, keepdim=True).clamp(min=1e-12)
    a, b = src[..., :2], dst[..., :2]
    mu_a, mu_b = (w.unsqueeze(-1) * a).sum(1), (w.unsqueeze(-1) * b).sum(1)
    H = torch.einsum("bn,bni,bnj->bij", w, a - mu_a.unsqueeze(1), b - mu_b.unsqueeze(1))
    yaw = torch.atan2(H[:, 0, 1] - H[:, 1, 0], H[:, 0, 0] + H[:, 1, 1])
    c, s = torch.cos(yaw), torch.sin(yaw)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    R = torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    t2 = mu_b - (R[:, :2, :2] @ mu_a.unsqueeze(-1)).squeeze(-1)
    return R, torch.cat([t2, zero.unsqueeze(-1)], -1)
