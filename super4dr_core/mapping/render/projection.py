"""EWA projection of 3D gaussians (Zwicker et al.; 3DGS; gsplat's `fully_fused_projection`), differentiable in torch.

Every backend rasterizes what this produces, so the projection math is the same in all of them: the perspective
Jacobian with gsplat's frustum clamp of x/z and y/z, a 0.3 px low-pass added to the 2D covariance, a 3-sigma radius.
`project` is that math in torch (autograd: the reference); `project_numba` the same fused per gaussian in numba
kernels with a hand-written backward (the numba backend's), held equal to it by the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["EPS2D", "Projected", "covariances", "project", "project_numba", "quat_to_rotmat"]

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


class _NumbaProject(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, viewmat, K, width, height, near, far):
        from super4dr_core.mapping.render import _projection_kernels as pk  # deferred: numba kernels

        dt = means.dtype
        np_ = [t.detach().contiguous().numpy() for t in (means, quats.to(dt), scales.to(dt))]
        Rw = viewmat[:3, :3].detach().to(torch.float64).contiguous().numpy()
        tw = viewmat[:3, 3].detach().to(torch.float64).contiguous().numpy()
        k = K.detach().to(torch.float64).numpy()
        cam = (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(width), int(height))
        means2d, conics, depths, normals, radii, valid, cand = pk.project_forward(
            *np_, Rw, tw, *cam, float(near), float(far), EPS2D)
        ctx.saved = (np_, Rw, tw, cam, cand)
        ctx.view_dtype = viewmat.dtype
        out = [torch.from_numpy(a) for a in (means2d, conics, depths, normals, radii, valid)]
        ctx.mark_non_differentiable(out[4], out[5])
        return tuple(out)

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_depths, g_normals, _g_radii, _g_valid):
        from super4dr_core.mapping.render import _projection_kernels as pk  # deferred: numba kernels

        np_, Rw, tw, cam, cand = ctx.saved
        dt = np_[0].dtype
        grads = [np.ascontiguousarray(g.numpy(), dtype=dt) for g in (g_means2d, g_conics, g_depths, g_normals)]
        with_view = bool(ctx.needs_input_grad[3])
        g_m, g_q, g_s, g_view = pk.project_backward(*np_, Rw, tw, *cam, EPS2D, cand, *grads, with_view)
        g_viewmat = None
        if with_view:
            total = g_view.astype(np.float64).sum(0)
            g_viewmat = torch.zeros(4, 4, dtype=torch.float64)
            g_viewmat[:3, :3] = torch.from_numpy(total[:9].reshape(3, 3))
            g_viewmat[:3, 3] = torch.from_numpy(total[9:])
            g_viewmat = g_viewmat.to(ctx.view_dtype)
        return (torch.from_numpy(g_m), torch.from_numpy(g_q), torch.from_numpy(g_s), g_viewmat,
                None, None, None, None, None)


def project_numba(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, viewmat: torch.Tensor,
                  K: torch.Tensor, width: int, height: int, *, near: float = 0.05, far: float = 1e4) -> Projected:
    """`project` fused per gaussian in numba kernels (forward and hand-written backward; CPU tensors): the same
    outputs and gradients, without the graph of a few dozen elementwise ops over every gaussian."""
    means2d, conics, depths, normals, radii, valid = _NumbaProject.apply(means, quats, scales, viewmat, K, width,
                                                                         height, near, far)
    return Projected(means2d, conics, depths, normals, radii, valid)
