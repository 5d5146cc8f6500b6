"""Image metrics: PSNR, SSIM (gaussian window, as 3DGS). LPIPS is not computed: its network weights are not on
this machine and nothing is downloaded."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = ["psnr", "ssim", "ssim_torch"]


def psnr(rendered: np.ndarray, target: np.ndarray) -> float:
    """PSNR in dB of images in [0, 1]."""
    mse = float(np.mean((np.asarray(rendered, np.float64) - np.asarray(target, np.float64)) ** 2))
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


def ssim(rendered: np.ndarray, target: np.ndarray) -> float:
    """Mean SSIM of (H, W, C) images in [0, 1]."""
    import torch  # deferred: torch

    a = torch.as_tensor(np.asarray(rendered, np.float32))
    b = torch.as_tensor(np.asarray(target, np.float32))
    if a.dim() == 2:
        a, b = a[..., None], b[..., None]
    return float(ssim_torch(a, b))


def _gaussian_1d(size: int, sigma: float, like: torch.Tensor) -> torch.Tensor:
    import torch  # deferred: torch

    x = torch.arange(size, dtype=like.dtype, device=like.device) - (size - 1) / 2
    g = torch.exp(-(x ** 2) / (2 * sigma ** 2))
    return g / g.sum()


def ssim_torch(a: torch.Tensor, b: torch.Tensor, *, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM of two (H, W, C) image tensors in [0, 1] (gaussian window 11, sigma 1.5, as 3DGS);
    differentiable: the optimizer's photometric loss uses it.

    The window's local means of x, y, x^2, y^2 and xy are one separable filter (a row pass, then a column pass, over
    the five maps stacked): the 2-D window's result with zero padding, 22 taps a pixel instead of 121."""
    import torch  # deferred: torch (the metrics on numpy images do not need it)
    import torch.nn.functional as F

    x = a.permute(2, 0, 1)[None]
    y = b.permute(2, 0, 1)[None]
    C = x.shape[1]
    maps = torch.cat([x, y, x * x, y * y, x * y], dim=1)
    n, pad = maps.shape[1], window // 2
    g = _gaussian_1d(window, sigma, x)
    means = F.conv2d(maps, g.view(1, 1, 1, window).expand(n, 1, 1, window), padding=(0, pad), groups=n)
    means = F.conv2d(means, g.view(1, 1, window, 1).expand(n, 1, window, 1), padding=(pad, 0), groups=n)
    mu_x, mu_y, e_xx, e_yy, e_xy = means.split(C, dim=1)
    sxx = e_xx - mu_x ** 2
    syy = e_yy - mu_y ** 2
    sxy = e_xy - mu_x * mu_y
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (sxx + syy + c2))
    return s.mean()
