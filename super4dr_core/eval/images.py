"""Image metrics: PSNR, SSIM (gaussian window, as 3DGS). LPIPS is not computed: its network weights are not on
this machine and nothing is downloaded."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["psnr", "ssim"]


def psnr(rendered: np.ndarray, target: np.ndarray) -> float:
    """PSNR in dB of images in [0, 1]."""
    mse = float(np.mean((np.asarray(rendered, np.float64) - np.asarray(target, np.float64)) ** 2))
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


def ssim(rendered: np.ndarray, target: np.ndarray) -> float:
    """Mean SSIM of (H, W, C) images in [0, 1]."""
    import torch

    from super4dr_core.mapping.losses import ssim as ssim_t

    a = torch.as_tensor(np.asarray(rendered, np.float32))
    b = torch.as_tensor(np.asarray(target, np.float32))
    if a.dim() == 2:
        a, b = a[..., None], b[..., None]
    return float(ssim_t(a, b))

