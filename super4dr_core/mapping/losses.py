"""Losses of the map optimization (Sec. IV-D): photometric L_c (Eq. 32), multi-view (Eq. 33), depth, normals
(Eq. 35)."""

from __future__ import annotations

import torch

from super4dr_core.eval.images import ssim_torch as ssim

__all__ = ["depth_loss", "normal_loss", "photometric_loss"]


def photometric_loss(rendered: torch.Tensor, target: torch.Tensor, *, ssim_lambda: float = 0.1,
                     gamma: float = 1.0) -> torch.Tensor:
    """L_c = (1 - lambda) mean |I^ - I|^gamma + lambda (1 - SSIM) (Eq. 32)."""
    l1 = (rendered - target).abs()
    if gamma != 1.0:
        l1 = (l1 + 1e-8) ** gamma
    return (1.0 - ssim_lambda) * l1.mean() + ssim_lambda * (1.0 - ssim(rendered, target))


def depth_loss(rendered_depth: torch.Tensor, alpha: torch.Tensor, prior: torch.Tensor,
               valid: torch.Tensor | None = None, *, min_alpha: float = 0.5, relative: bool = True) -> torch.Tensor:
    """L_d: mean |D - D^| over pixels with a valid prior and a covered render (D^ = composited depth / alpha);
    `relative` divides each error by the prior depth (a metric prior then weighs near and far pixels alike)."""
    mask = (alpha.detach() > min_alpha) & torch.isfinite(prior) & (prior > 0)
    if valid is not None:
        mask &= valid
    if not mask.any():
        return rendered_depth.sum() * 0.0
    d = rendered_depth / alpha.clamp_min(1e-6)
    err = (d[mask] - prior[mask]).abs()
    return (err / prior[mask] if relative else err).mean()


def normal_loss(rendered_normal: torch.Tensor, alpha: torch.Tensor, prior: torch.Tensor,
                valid: torch.Tensor | None = None, *, min_alpha: float = 0.5) -> torch.Tensor:
    """L_n = mean (1 - N . N^) over covered pixels with a prior normal (both unit, camera frame)."""
    mask = (alpha.detach() > min_alpha) & (prior.norm(dim=-1) > 0.5)
    if valid is not None:
        mask &= valid
    if not mask.any():
        return rendered_normal.sum() * 0.0
    n = rendered_normal / rendered_normal.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return (1.0 - (n[mask] * prior[mask]).sum(-1)).mean()
