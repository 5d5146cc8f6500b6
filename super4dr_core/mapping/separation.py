"""Selective separation (Sec. IV-C): the 3D sky mask maintained from 2D sky masks, neighbourhood-based pruning."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from super4dr_core.camera import in_image

__all__ = ["neighbourhood_prune_mask", "sky_votes"]


def sky_votes(uv: np.ndarray, depths: np.ndarray, sky_2d: np.ndarray, near: float = 0.05
              ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 30 for one view: (seen, in_sky) per gaussian, from its centre's pixel `uv` (N, 2) and camera depth (N,)
    in the view (the render's projection) against the 2D sky mask (H, W)."""
    h, w = sky_2d.shape
    seen = in_image(uv, depths, w, h, near)
    sky = np.zeros(len(uv), bool)
    sky[seen] = sky_2d[np.floor(uv[seen, 1]).astype(np.int64), np.floor(uv[seen, 0]).astype(np.int64)]
    return seen, sky


def neighbourhood_prune_mask(means: torch.Tensor, max_scales: torch.Tensor, radii: torch.Tensor, *, k: int = 4,
                             tau_d: float, tau_s: float, tau_r: float) -> torch.Tensor:
    """Eq. 31: prune when the mean distance to the k nearest gaussians exceeds tau_d AND (the largest scale exceeds
    tau_s OR the screen radius exceeds tau_r). Large gaussians with dense neighbours survive to be split."""
    pts = means.detach().cpu().numpy()
    if len(pts) < 2:
        return torch.zeros(len(pts), dtype=torch.bool)
    large = ((max_scales > tau_s) | (radii > tau_r)).numpy()
    out = torch.zeros(len(pts), dtype=torch.bool)
    if large.any():  # the neighbours of the large ones only: the others are kept whatever their neighbourhood
        d, _ = cKDTree(pts).query(pts[large], k=min(k + 1, len(pts)))
        out[torch.from_numpy(large)] = torch.from_numpy(d[:, 1:].mean(1) > tau_d)
    return out
