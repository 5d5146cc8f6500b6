"""Rasterizers of projected gaussians: composite per-gaussian features into (H, W, F) images plus alpha.

`numba`: the tile kernels of `_kernels` under a torch autograd Function (hand-written backward, as 3DGS's CUDA one);
`torch`: the same tiles in plain PyTorch, differentiated by autograd (the reference the others are tested against).
Both share the binning, the 0.99 alpha clamp, the 1/255 skip and the 1e-4 transmittance early stop.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

TILE = 8  # pixels; smaller than 3DGS's 16: at 160x120 most gaussians cover a few pixels (8: 1.6x faster on CPU)


def _tiles(width: int, height: int) -> tuple[int, int]:
    return (width + TILE - 1) // TILE, (height + TILE - 1) // TILE


def tile_extents(conics: torch.Tensor, opacities: torch.Tensor, radii: torch.Tensor) -> np.ndarray:
    """(N, 2) half widths in pixels of the box outside which a gaussian's alpha is below 1/255 (the kernels skip
    those pixels), capped by its 3-sigma radius: the ellipse d^T conic d <= 2 ln(255 opacity), per axis
    sqrt(k^2 * Sigma_xx), sqrt(k^2 * Sigma_yy). Binning by it leaves the image unchanged and spares the kernels the
    tiles that faint or elongated gaussians do not reach (gsplat bins by opacity-aware extents the same way)."""
    a, b, c = (conics.detach().cpu().numpy().astype(np.float64)[:, k] for k in range(3))
    op = opacities.detach().cpu().numpy().astype(np.float64)
    r = radii.detach().cpu().numpy().astype(np.float64)
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        k2 = 2.0 * np.log(np.maximum(op, 1e-30) * 255.0) + 1e-3  # a small margin for pixels on the boundary
        ex = np.sqrt(np.clip(k2 * c / det, 0.0, None))
        ey = np.sqrt(np.clip(k2 * a / det, 0.0, None))
    ok = (r > 0) & (det > 0) & (k2 > 0) & np.isfinite(ex) & np.isfinite(ey)
    return np.where(ok[:, None], np.minimum(np.stack([ex, ey], 1), r[:, None]), 0.0)


def bin_tiles(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor, radii: torch.Tensor,
              depths: torch.Tensor, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth-sorted gaussian ids per TILE x TILE tile: (ids, offsets (tiles + 1,))."""
    from super4dr_core.mapping.render import _kernels  # deferred: torch

    tx, ty = _tiles(width, height)
    return _kernels.bin_gaussians(means2d.detach().cpu().numpy().astype(np.float64),
                                  tile_extents(conics, opacities, radii),
                                  depths.detach().cpu().numpy().astype(np.float64), TILE, tx, ty)


class _NumbaRasterize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, features, gid, offsets, width, height):
        from super4dr_core.mapping.render import _kernels  # deferred: torch

        np_dtype = np.float64 if features.dtype == torch.float64 else np.float32
        arrays = [np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np_dtype)
                  for t in (means2d, conics, opacities, features)]
        sorted_g, boxes = _kernels.gather(*arrays, gid)
        tx, _ = _tiles(width, height)
        order = _kernels.tile_order(len(offsets) - 1, numba.get_num_threads())
        out, final_t, last = _kernels.rasterize_forward(sorted_g, boxes, offsets, width, height, TILE, tx, order)
        ctx.saved = (sorted_g, boxes, gid, offsets, width, height, final_t, last, means2d.shape[0], order)
        ctx.device = features.device
        return torch.from_numpy(out).to(features.device), torch.from_numpy(1.0 - final_t).to(features.device)

    @staticmethod
    def backward(ctx, grad_feat, grad_alpha):
        from super4dr_core.mapping.render import _kernels  # deferred: torch

        sorted_g, boxes, gid, offsets, width, height, final_t, last, n, order = ctx.saved
        gf = np.ascontiguousarray(grad_feat.detach().cpu().numpy(), dtype=sorted_g.dtype)
        ga = np.ascontiguousarray(grad_alpha.detach().cpu().numpy(), dtype=sorted_g.dtype)
        tx, _ = _tiles(width, height)
        per_isect = _kernels.rasterize_backward(sorted_g, boxes, offsets, width, height, TILE, tx, final_t, last, gf,
                                                ga, order)
        g = torch.from_numpy(_kernels.reduce_gradients(per_isect, gid, n)).to(ctx.device)
        return g[:, 0:2], g[:, 2:5], g[:, 5], g[:, 6:], None, None, None, None


def rasterize_numba(means2d, conics, opacities, features, radii, depths, width: int, height: int):
    """(H, W, F) composited features and (H, W) alpha, with the numba kernels."""
    gid, offsets = bin_tiles(means2d, conics, opacities, radii, depths, width, height)
    return _NumbaRasterize.apply(means2d, conics, opacities, features, gid, offsets, int(width), int(height))


def rasterize_torch(means2d, conics, opacities, features, radii, depths, width: int, height: int):
    """The reference: each tile's pixels against its sorted gaussians as dense tensors, autograd backward."""
    gid, offsets = bin_tiles(means2d, conics, opacities, radii, depths, width, height)
    tx, ty = _tiles(width, height)
    nf = features.shape[1]
    rows = []
    for j in range(ty):
        row = []
        for i in range(tx):
            t = j * tx + i
            x0, y0 = i * TILE, j * TILE
            w, h = min(TILE, width - x0), min(TILE, height - y0)
            ids = torch.from_numpy(gid[offsets[t]:offsets[t + 1]]).to(features.device)
            if len(ids) == 0:
                row.append((features.new_zeros(h, w, nf), features.new_zeros(h, w)))
                continue
            ys, xs = torch.meshgrid(torch.arange(y0, y0 + h, dtype=features.dtype) + 0.5,
                                    torch.arange(x0, x0 + w, dtype=features.dtype) + 0.5, indexing="ij")
            pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)  # (P, 2)
            d = means2d[ids][None, :, :] - pix[:, None, :]  # (P, G, 2)
            c = conics[ids]
            power = -0.5 * (c[:, 0] * d[..., 0] ** 2 + c[:, 2] * d[..., 1] ** 2) - c[:, 1] * d[..., 0] * d[..., 1]
            alpha = torch.clamp(opacities[ids] * torch.exp(torch.clamp(power, max=0.0)), max=0.99)
            alpha = torch.where((power <= 0) & (alpha >= 1.0 / 255.0), alpha, torch.zeros_like(alpha))
            keep = torch.cumprod(1.0 - alpha, dim=1) >= 1e-4  # the early stop: once below, every later one goes
            keep = torch.cumprod(keep.to(alpha.dtype), dim=1)
            alpha = alpha * keep
            trans = torch.cumprod(torch.cat([alpha.new_ones(len(pix), 1), 1.0 - alpha[:, :-1]], 1), dim=1)
            weight = alpha * trans
            feat = weight @ features[ids]
            row.append((feat.reshape(h, w, nf), weight.sum(1).reshape(h, w)))
        rows.append(row)
    feat = torch.cat([torch.cat([r[0] for r in row], 1) for row in rows], 0)
    alpha = torch.cat([torch.cat([r[1] for r in row], 1) for row in rows], 0)
    return feat, alpha
