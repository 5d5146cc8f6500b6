"""numba rasterization kernels, written the way 3DGS's CUDA kernels are: one tile of pixels per task, each pixel
walking its tile's depth-sorted gaussians front to back (forward) and back to front (backward).

Compiled on first call and cached on disk; import lazily. Parity with the torch reference is tested.
"""

import numpy as np
from numba import njit, prange

ALPHA_MAX = 0.99  # 3DGS clamps alpha
ALPHA_MIN = 1.0 / 255.0  # and skips fainter contributions
T_MIN = 1e-4  # early stop: a pixel is done when its transmittance would drop below this
POWER_MIN = -5.55  # below log(1/255): alpha < 1/255 for any opacity <= 1, so exp() is skipped


@njit(cache=True, nogil=True)
def bin_gaussians(means2d, extents, depths, tile, tiles_x, tiles_y):
    """Intersections of gaussians with tiles, sorted by (tile, depth): (gaussian ids, tile start offsets).

    `extents` (N, 2) are the half widths in pixels of each gaussian's box (<= 0: not drawn).
    """
    n = means2d.shape[0]
    lo = np.zeros((n, 2), np.int64)
    hi = np.zeros((n, 2), np.int64)
    total = 0
    for g in range(n):
        ex, ey = extents[g, 0], extents[g, 1]
        if ex <= 0 or ey <= 0:
            continue
        x0 = min(max(int(np.floor((means2d[g, 0] - ex) / tile)), 0), tiles_x)
        x1 = min(max(int(np.ceil((means2d[g, 0] + ex) / tile)), 0), tiles_x)
        y0 = min(max(int(np.floor((means2d[g, 1] - ey) / tile)), 0), tiles_y)
        y1 = min(max(int(np.ceil((means2d[g, 1] + ey) / tile)), 0), tiles_y)
        lo[g, 0], lo[g, 1], hi[g, 0], hi[g, 1] = x0, y0, x1, y1
        total += max(x1 - x0, 0) * max(y1 - y0, 0)
    # counting sort by tile of the intersections emitted in depth order (stable: equal depths keep id order)
    n_tiles = tiles_x * tiles_y
    offsets = np.zeros(n_tiles + 1, np.int64)
    for g in range(n):
        for ty in range(lo[g, 1], hi[g, 1]):
            for tx in range(lo[g, 0], hi[g, 0]):
                offsets[ty * tiles_x + tx + 1] += 1
    for t in range(n_tiles):
        offsets[t + 1] += offsets[t]
    fill = offsets[:-1].copy()
    gid = np.empty(total, np.int64)
    for g in np.argsort(depths, kind="mergesort"):
        for ty in range(lo[g, 1], hi[g, 1]):
            for tx in range(lo[g, 0], hi[g, 0]):
                t = ty * tiles_x + tx
                gid[fill[t]] = g
                fill[t] += 1
    return gid, offsets


@njit(cache=True, nogil=True)
def gather(means2d, conics, opacities, features, gid):
    """Per-intersection copies in (tile, depth) order, so each pixel reads its tile's gaussians contiguously."""
    m = gid.shape[0]
    nf = features.shape[1]
    g = np.empty((m, 6 + nf), features.dtype)
    for k in range(m):
        i = gid[k]
        g[k, 0], g[k, 1] = means2d[i, 0], means2d[i, 1]
        g[k, 2], g[k, 3], g[k, 4] = conics[i, 0], conics[i, 1], conics[i, 2]
        g[k, 5] = opacities[i]
        for c in range(nf):
            g[k, 6 + c] = features[i, c]
    return g


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy", nogil=True)
def rasterize_forward(sorted_g, offsets, width, height, tile, tiles_x):
    """Composite features front to back: (H, W, F) features, (H, W) final transmittance, (H, W) last index + 1.

    `sorted_g` is `gather(...)`: per intersection mean (2), conic (3), opacity, features (F).
    """
    nf = sorted_g.shape[1] - 6
    out = np.zeros((height, width, nf), sorted_g.dtype)
    final_t = np.ones((height, width), sorted_g.dtype)
    last = np.zeros((height, width), np.int64)
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        start, end = offsets[t], offsets[t + 1]
        tx0 = (t % tiles_x) * tile
        ty0 = (t // tiles_x) * tile
        for py in range(ty0, min(ty0 + tile, height)):
            for px in range(tx0, min(tx0 + tile, width)):
                fx = px + 0.5
                fy = py + 0.5
                T = 1.0
                stop = start
                for k in range(start, end):
                    dx = sorted_g[k, 0] - fx
                    dy = sorted_g[k, 1] - fy
                    power = -0.5 * (sorted_g[k, 2] * dx * dx + sorted_g[k, 4] * dy * dy) - sorted_g[k, 3] * dx * dy
                    if power > 0.0 or power < POWER_MIN:
                        continue
                    alpha = min(ALPHA_MAX, sorted_g[k, 5] * np.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    next_t = T * (1.0 - alpha)
                    if next_t < T_MIN:
                        break
                    w = alpha * T
                    for c in range(nf):
                        out[py, px, c] += w * sorted_g[k, 6 + c]
                    T = next_t
                    stop = k + 1
                final_t[py, px] = T
                last[py, px] = stop
    return out, final_t, last


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy", nogil=True)
def rasterize_backward(sorted_g, offsets, width, height, tile, tiles_x, final_t, last, grad_out, grad_alpha):
    """Per-intersection gradients (M, 6 + F): d/d mean (2), conic (3), opacity, features (F).

    Every intersection belongs to one tile and a tile to one task, so the accumulation needs no atomics;
    `reduce_gradients` sums them per gaussian.
    """
    m, width_g = sorted_g.shape
    nf = width_g - 6
    grad = np.zeros((m, width_g), sorted_g.dtype)
    n_tiles = offsets.shape[0] - 1
    for t in prange(n_tiles):
        acc = np.zeros(nf, sorted_g.dtype)
        last_f = np.zeros(nf, sorted_g.dtype)
        start = offsets[t]
        tx0 = (t % tiles_x) * tile
        ty0 = (t // tiles_x) * tile
        for py in range(ty0, min(ty0 + tile, height)):
            for px in range(tx0, min(tx0 + tile, width)):
                fx = px + 0.5
                fy = py + 0.5
                T_final = final_t[py, px]
                T = T_final
                dA = grad_alpha[py, px]
                for c in range(nf):
                    acc[c] = 0.0
                    last_f[c] = 0.0
                last_alpha = 0.0
                for k in range(last[py, px] - 1, start - 1, -1):
                    dx = sorted_g[k, 0] - fx
                    dy = sorted_g[k, 1] - fy
                    ca, cb, cc = sorted_g[k, 2], sorted_g[k, 3], sorted_g[k, 4]
                    power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
                    if power > 0.0 or power < POWER_MIN:
                        continue
                    G = np.exp(power)
                    opac = sorted_g[k, 5]
                    raw = opac * G
                    alpha = min(ALPHA_MAX, raw)
                    if alpha < ALPHA_MIN:
                        continue
                    T = T / (1.0 - alpha)
                    w = alpha * T
                    d_alpha = 0.0
                    for c in range(nf):
                        f = sorted_g[k, 6 + c]
                        acc[c] = last_alpha * last_f[c] + (1.0 - last_alpha) * acc[c]
                        last_f[c] = f
                        go = grad_out[py, px, c]
                        d_alpha += (f - acc[c]) * go
                        grad[k, 6 + c] += w * go
                    d_alpha *= T
                    d_alpha += dA * T_final / (1.0 - alpha)
                    last_alpha = alpha
                    if raw >= ALPHA_MAX:
                        continue  # clamped: alpha does not depend on G or the opacity
                    grad[k, 5] += G * d_alpha
                    dG = opac * d_alpha
                    gdx = G * dx
                    gdy = G * dy
                    grad[k, 0] += dG * (-gdx * ca - gdy * cb)
                    grad[k, 1] += dG * (-gdy * cc - gdx * cb)
                    grad[k, 2] += dG * (-0.5 * gdx * dx)
                    grad[k, 3] += dG * (-gdx * dy)
                    grad[k, 4] += dG * (-0.5 * gdy * dy)
    return grad


@njit(cache=True, nogil=True)
def reduce_gradients(grad, gid, n):
    """Sum per-intersection gradients (M, D) into per-gaussian ones (n, D)."""
    out = np.zeros((n, grad.shape[1]), grad.dtype)
    for k in range(gid.shape[0]):
        i = gid[k]
        for d in range(grad.shape[1]):
            out[i, d] += grad[k, d]
    return out
