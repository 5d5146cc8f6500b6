"""EWA projection of 3D gaussians (Zwicker et al.; 3DGS; gsplat's `fully_fused_projection`), differentiable in torch.

Every backend rasterizes what this produces, so the projection math is the same in all of them: the perspective
Jacobian with gsplat's frustum clamp of x/z and y/z, a 0.3 px low-pass added to the 2D covariance, a 3-sigma radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["EPS2D", "Projected", "covariances", "project", "quat_to_rotmat"]

EPS2D = 0.3  # low-pass filter added to the 2D covariance (pixels^2), as in 3DGS and gsplat


@dataclass
class Projected:
    """Per-gaussian screen-space quantities (N rows; `valid` marks the ones to rasterize)."""

    means2d: torch.Tensor  # (N, 2) pixels
    conics: torch.Tensor  # (N, 3) inverse 2D covariance (a, b, c): power = -(a dx^2 + c dy^2)/2 - b dx dy
    depths: torch.Tensor  # (N,) camera z
    normals: torch.Tensor  # (N, 3) shortest-axis normal in the camera frame, facing the camera
    radii: torch.Tensor  # (N,) int32 pixels (0: culled)
    valid: torch.Tensor  # (N,) bool


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) quaternions w x y z (any norm) -> (N, 3, 3) rotation matrices."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)


def covariances(quats: torch.Tensor, scales: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World covariances R S S^T R^T (N, 3, 3) and the rotations (N, 3, 3)."""
    R = quat_to_rotmat(quats)
    M = R * scales[:, None, :]
    return M @ M.transpose(1, 2), R


def project(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor,
            width: int, height: int, *, near: float = 0.05, far: float = 1e4) -> Projected:
    """Project gaussians (means (N,3), quats (N,4) wxyz, scales (N,3) > 0) into one camera.

    The covariance math runs only on the gaussians a cheap bound cannot rule out (centre and an upper bound of the
    screen radius, |J|_F^2 max(scale)^2 >= the 2D covariance's largest eigenvalue): what a view cannot show costs
    one matrix product, and the outputs are those of projecting everything.
    """
    Rw, tw = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ Rw.T + tw
    x, y, z = p.unbind(-1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    zs = torch.where(z.abs() < 1e-6, torch.full_like(z, 1e-6), z)
    # gsplat's clamp: the Jacobian is evaluated at most 30% of the image beyond its border
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * width / fx, cx / fx + 0.3 * width / fx
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * height / fy, cy / fy + 0.3 * height / fy
    tx = zs * torch.minimum(torch.maximum(x / zs, -lim_xn), lim_xp)
    ty = zs * torch.minimum(torch.maximum(y / zs, -lim_yn), lim_yp)
    means2d = torch.stack([fx * x / zs + cx, fy * y / zs + cy], -1)
    n = means.shape[0]
    with torch.no_grad():
        jf2 = (fx / zs) ** 2 * (1 + (tx / zs) ** 2) + (fy / zs) ** 2 * (1 + (ty / zs) ** 2)
        # the radius below is ceil(3 sqrt(lam)), lam <= lambda_max + EPS2D + sqrt(0.1)
        r_ub = 3.0 * torch.sqrt(jf2 * scales.max(dim=1).values ** 2 + EPS2D + 0.5) + 2.0
        u, v = means2d[:, 0], means2d[:, 1]
        cand = ((z > near) & (z < far) & (u + r_ub > 0) & (u - r_ub < width) & (v + r_ub > 0)
                & (v - r_ub < height))
        idx = torch.nonzero(cand).squeeze(1)
    conics_c, radii_c, valid_c, normals_c = _project_covariances(
        p[idx], zs[idx], tx[idx], ty[idx], means2d[idx].detach(), quats[idx], scales[idx], Rw, K, width, height,
        near, far)
    conics = means.new_zeros(n, 3).index_copy(0, idx, conics_c)
    normals = means.new_zeros(n, 3).index_copy(0, idx, normals_c)
    radii = torch.zeros(n, dtype=torch.int32, device=means.device).index_copy(0, idx, radii_c)
    valid = torch.zeros(n, dtype=torch.bool, device=means.device).index_copy(0, idx, valid_c)
    return Projected(means2d, conics, z, normals, radii, valid)


def _project_covariances(p, zs, tx, ty, means2d, quats, scales, Rw, K, width: int, height: int, near: float,
                         far: float):
    """EWA 2D covariances (as conics), 3-sigma radii, validity and camera-frame normals of camera-frame points."""
    z = p[:, 2]
    cov_w, R = covariances(quats, scales)
    cov_c = Rw @ cov_w @ Rw.T
    fx, fy = K[0, 0], K[1, 1]
    zero = torch.zeros_like(zs)
    J = torch.stack([fx / zs, zero, -fx * tx / (zs * zs), zero, fy / zs, -fy * ty / (zs * zs)], -1).reshape(-1, 2, 3)
    cov2 = J @ cov_c @ J.transpose(1, 2)
    a = cov2[:, 0, 0] + EPS2D
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + EPS2D
    det = a * c - b * b
    det_safe = torch.where(det > 0, det, torch.ones_like(det))
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], -1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
        radii = torch.ceil(3.0 * torch.sqrt(lam)).to(torch.int32)
        u, v = means2d[:, 0], means2d[:, 1]
        valid = ((z > near) & (z < far) & (det > 0) & (radii > 0)
                 & (u + radii > 0) & (u - radii < width) & (v + radii > 0) & (v - radii < height))
        radii = torch.where(valid, radii, torch.zeros_like(radii))
        axis = scales.argmin(dim=1)
    n_w = torch.gather(R, 2, axis[:, None, None].expand(-1, 3, 1)).squeeze(-1)
    n_c = n_w @ Rw.T
    facing = torch.where((n_c * p).sum(-1, keepdim=True) > 0, -1.0, 1.0).to(n_c.dtype)
    return conics, radii, valid, n_c * facing
