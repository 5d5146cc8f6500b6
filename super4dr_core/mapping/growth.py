"""Radar-specific gaussian growth (Sec. IV-B): depth-assisted ground completion, geometry-aware re-split and
interpolation. Pure functions: they take positions/scales/colours and return the raw parameters of new gaussians."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from super4dr_core.mapping.render import Camera
from super4dr_core.mapping.render.projection import quat_to_rotmat
from super4dr_core.mapping.render.sh import num_coeffs, rgb_to_sh0

__all__ = ["Plane", "fit_ground_plane", "ground_completion", "interpolate", "new_gaussians", "plane_alignment",
           "resplit"]


_RANSAC_BLOCK_ELEMENTS = 1 << 14  # RANSAC's inlier count: (points x hypotheses) blocks of about this size


@dataclass
class Plane:
    """n . x + d = 0 with unit n."""

    normal: np.ndarray
    d: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        return points @ self.normal + self.d


def _ransac_plane(points: np.ndarray, threshold: float, iterations: int, rng: np.random.Generator
                  ) -> tuple[Plane, np.ndarray] | None:
    if len(points) < 3:
        return None
    # every hypothesis at once (the draws those of one `choice` per hypothesis, as a loop would make them); the
    # inliers counted block by block, a (points x hypotheses) distance matrix of a cache's size at a time
    a, b, c = points[np.stack([rng.choice(len(points), 3, replace=False) for _ in range(iterations)])
                     ].transpose(1, 0, 2)
    u, v = b - a, c - a
    n = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1], u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                  u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)  # u x v
    norm = np.linalg.norm(n, axis=1)
    valid = norm >= 1e-9
    n = n[valid] / norm[valid, None]
    offset = np.einsum("hi,hi->h", n, a[valid])
    counts = np.zeros(len(n), np.int64)
    block = int(np.clip(_RANSAC_BLOCK_ELEMENTS // len(points), 1, len(n) or 1))
    for k in range(0, len(n), block):
        d = points @ n[k:k + block].T
        d -= offset[k:k + block]
        counts[k:k + block] = (np.abs(d, out=d) < threshold).sum(0)
    if not len(counts) or counts.max() == 0:
        return None
    k = int(np.argmax(counts))  # the first of the best, as the loop kept it
    inl = np.abs(points @ n[k] - offset[k]) < threshold
    # least-squares refit on the inliers
    q = points[inl]
    centre = q.mean(0)
    _, _, vt = np.linalg.svd(q - centre, full_matrices=False)
    n = vt[-1] / np.linalg.norm(vt[-1])
    plane = Plane(n, -float(n @ centre))
    return plane, np.abs(plane.distance(points)) < threshold


def fit_ground_plane(points: np.ndarray, up: np.ndarray, *, threshold: float = 0.15, max_tilt_deg: float = 10.0,
                     iterations: int = 200, rounds: int = 5, min_inliers: int = 10,
                     rng: np.random.Generator | None = None) -> tuple[Plane, np.ndarray] | None:
    """Iterative RANSAC with normal filtering: a plane whose normal departs from `up` by more than max_tilt has
    its inliers removed and the fit repeats, until a near-horizontal plane is found. Returns (plane with normal
    along up, inlier mask over `points`) or None."""
    rng = rng or np.random.default_rng(0)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    pts = np.asarray(points, np.float64)
    active = np.ones(len(pts), bool)
    for _ in range(rounds):
        idx = np.nonzero(active)[0]
        fit = _ransac_plane(pts[idx], threshold, iterations, rng)
        if fit is None:
            return None
        plane, inl = fit
        if inl.sum() < min_inliers:
            return None
        if plane.normal @ up < 0:
            plane = Plane(-plane.normal, -plane.d)
        if np.degrees(np.arccos(np.clip(plane.normal @ up, -1, 1))) <= max_tilt_deg:
            return plane, np.abs(plane.distance(pts)) < threshold
        active[idx[inl]] = False
    return None


def plane_alignment(src: Plane, dst: Plane) -> tuple[np.ndarray, np.ndarray]:
    """R, t taking plane `src` onto plane `dst` by Rodrigues' formula (Eq. 24-25): v = n_a x n_b,
    R = I + [v]x + [v]x^2 (1 - n_a.n_b)/|v|^2, t = (d_a - d_b) n_b."""
    na, nb = src.normal, dst.normal
    v = np.cross(na, nb)
    s2 = float(v @ v)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) if s2 < 1e-12 else np.eye(3) + vx + vx @ vx * (1.0 - float(na @ nb)) / s2
    return R, (src.d - dst.d) * nb


def _rotation_to(normal: np.ndarray) -> np.ndarray:
    """Quaternions (w x y z) of the rotations taking the z axis onto each normal (N, 3)."""
    n = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, n.shape), n)
    w = 1.0 + n @ z
    q = np.concatenate([w[:, None], axis], 1)
    flip = w < 1e-6
    q[flip] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def new_gaussians(means: np.ndarray, colors: np.ndarray, scales: np.ndarray, *, sh_degree: int,
                  opacity: float = 0.1, quats: np.ndarray | None = None) -> dict[str, torch.Tensor]:
    """Raw parameters of new gaussians (log-scales, opacity logits, SH with the colour in the DC term)."""
    n = len(means)
    C = colors.shape[1]
    scales = np.broadcast_to(np.asarray(scales, np.float64).reshape(n, -1), (n, 3))
    if quats is None:
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    t = lambda a: torch.as_tensor(np.asarray(a, np.float64), dtype=torch.float32)
    return {"means": t(means), "scales": torch.log(t(np.maximum(scales, 1e-4))), "quats": t(quats),
            "opacities": torch.logit(torch.full((n,), float(opacity))),
            "sh0": rgb_to_sh0(t(colors))[:, None, :], "shN": torch.zeros(n, num_coeffs(sh_degree) - 1, C)}


def ground_completion(centres: np.ndarray, depth: np.ndarray, image: np.ndarray, camera: Camera, up: np.ndarray, *,
                      stride: int = 1, voxel_m: float = 0.3, max_depth_m: float = 40.0, threshold_m: float = 0.15,
                      plane_range_m: float = 25.0,
                      max_new: int = 4000, rng: np.random.Generator | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Depth-assisted ground completion for one view: virtual points from the depth prior (P_a), ground planes
    of them and of the gaussian centres in view (P_b), Rodrigues alignment, new ground points where no gaussian is.

    Returns (points (M,3), colours (M,C), plane normal (3,)) or None when either ground plane is not found.
    """
    rng = rng or np.random.default_rng(0)
    up = np.asarray(up, np.float64)
    cam_h = camera.position @ up
    pb = centres[camera.in_view(centres, far=min(max_depth_m, plane_range_m))[2]]
    pb = pb[pb @ up < cam_h - 0.3]  # ground lies below the camera
    fit_b = fit_ground_plane(pb, up, threshold=threshold_m, rng=rng)
    if fit_b is None:
        return None
    rays, origin = camera.rays()
    d = depth[::stride, ::stride]
    r = rays[::stride, ::stride]
    col = image[::stride, ::stride]
    ok = np.isfinite(d) & (d > 0) & (d < max_depth_m)
    pa = origin + r[ok] * d[ok][:, None]
    cola = col[ok]
    low = pa @ up < cam_h - 0.3
    pa, cola = pa[low], cola[low]
    fit_a = fit_ground_plane(pa, up, threshold=threshold_m, rng=rng)
    if fit_a is None:
        return None
    plane_a, inl_a = fit_a
    R, t = plane_alignment(plane_a, fit_b[0])
    pg = pa[inl_a] @ R.T + t
    cg = cola[inl_a]
    if not len(pg):
        return None
    keys = np.floor(pg / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    pg, cg = pg[first], cg[first]
    if len(centres):
        dist, _ = cKDTree(centres).query(pg, k=1)
        free = dist > voxel_m
        pg, cg = pg[free], cg[free]
    if len(pg) > max_new:
        pick = rng.choice(len(pg), max_new, replace=False)
        pg, cg = pg[pick], cg[pick]
    return pg, cg, fit_b[0].normal


def resplit(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, idx: torch.Tensor, *, copies: int = 4,
            decay: float = 0.5, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Geometry-aware re-split (Eq. 26-27): M offsets ~ N(0, S^) with S^ the distance to the nearest gaussian,
    rotated by R_i; scales decayed by alpha. Returns (new means (M*I, 3), new scales (M*I, 3)).

    Along each principal axis the offset's spread is also capped by the gaussian's own scale, so a flat gaussian
    re-splits within its surface and none is thrown further than the extent it already covered."""
    pts = means.detach().cpu().numpy()
    dist, _ = cKDTree(pts).query(pts[idx.numpy()], k=2)
    s_hat = torch.as_tensor(dist[:, 1], dtype=means.dtype)
    rep = idx.repeat(copies)
    R = quat_to_rotmat(quats.detach()[rep])
    spread = torch.minimum(s_hat.repeat(copies)[:, None], scales.detach()[rep])
    offsets = torch.randn(len(rep), 3, generator=generator, dtype=means.dtype) * spread
    new_means = means.detach()[rep] + (R @ offsets[..., None]).squeeze(-1)
    return new_means, scales.detach()[rep] * decay


def interpolate(means: np.ndarray, colors: np.ndarray, *, k: int = 4, d_max: float = 0.5, min_gap: float = 0.05,
                max_new: int = 5000, rng: np.random.Generator | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolation (Eq. 28-29): for each gaussian, neighbours within d_max among its k nearest; a new centre at
    their mean, an inverse-distance-weighted colour, the mean neighbour distance as scale.

    Returns (centres (M,3), colours (M,C), scales (M,)); centres closer than `min_gap` to an existing gaussian
    (nothing to fill) are dropped.
    """
    rng = rng or np.random.default_rng(0)
    if len(means) < 2:
        return np.zeros((0, 3)), np.zeros((0, colors.shape[1])), np.zeros(0)
    tree = cKDTree(means)
    dist, nbr = tree.query(means, k=min(k + 1, len(means)))
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    near = dist <= d_max
    cnt = near.sum(1)
    ok = cnt >= 2
    if not ok.any():
        return np.zeros((0, 3)), np.zeros((0, colors.shape[1])), np.zeros(0)
    dist, nbr, near, cnt = dist[ok], nbr[ok], near[ok], cnt[ok]
    w_near = near.astype(np.float64)
    centres = (means[nbr] * w_near[..., None]).sum(1) / cnt[:, None]
    inv = np.where(near, 1.0 / np.maximum(dist, 1e-6), 0.0)
    wts = inv / inv.sum(1, keepdims=True)  # (sum_j d_j)/d_j, normalised
    cols = (colors[nbr] * wts[..., None]).sum(1)
    scales = (dist * w_near).sum(1) / cnt
    gap, _ = tree.query(centres, k=1)
    keep = gap > min_gap
    centres, cols, scales = centres[keep], cols[keep], scales[keep]
    # neighbouring gaussians propose nearly the same centre: one per cell of the mean spacing
    if len(centres):
        cell = max(float(np.median(scales)) * 0.5, 1e-3)
        _, first = np.unique(np.floor(centres / cell).astype(np.int64), axis=0, return_index=True)
        centres, cols, scales = centres[first], cols[first], scales[first]
    if len(centres) > max_new:
        pick = rng.choice(len(centres), max_new, replace=False)
        centres, cols, scales = centres[pick], cols[pick], scales[pick]
    return centres, cols, scales
