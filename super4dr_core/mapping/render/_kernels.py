"""numba rasterization kernels, written the way 3DGS's CUDA kernels are: one tile of pixels per task, each pixel
compositing its tile's depth-sorted gaussians front to back (forward) and back to front (backward). On the CPU a
tile walks its list once, each gaussian visiting only the tile's pixels its alpha box covers, with the tile's pixel
state in local buffers: every pixel sees the same gaussians in the same order as in 3DGS's per-pixel loop.

Compiled on first call and cached on disk; import lazily. Parity with the torch reference is tested.
"""

import numpy as np
from numba import njit, prange

ALPHA_MAX = 0.99  # 3DGS clamps alpha
ALPHA_MIN = 1.0 / 255.0  # and skips fainter contributions
T_MIN = 1e-4  # early stop: a pixel is done when its transmittance would drop below this
POWER_MIN = -5.55  # below log(1/255): alpha < 1/255 for any opacity <= 1, so exp() is skipped


@njit(cache=True, nogil=True)
def depth_order(depths):
    """The stable argsort of float64 `depths` (np.argsort's mergesort order: equal depths keep their id order; -0.0
    before 0.0, which mergesort ties), by an LSD radix sort of their IEEE bits in 16-bit digits, as 3DGS's CUDA
    binning sorts its keys: 1.7 ms instead of 4.1 on a 100k-gaussian view. A digit that all keys share is skipped."""
    n = depths.shape[0]
    bits = np.ascontiguousarray(depths).view(np.uint64)
    sign = np.uint64(1) << np.uint64(63)
    key = np.empty(n, np.uint64)
    for i in range(n):  # the bits as an unsigned key in the floats' order: negatives flipped, positives signed
        b = bits[i]
        key[i] = ~b if b & sign else b | sign
    order = np.arange(n)
    order_next = np.empty(n, np.int64)
    key_next = np.empty(n, np.uint64)
    count = np.empty(65537, np.int64)
    mask = np.uint64(0xFFFF)
    for p in range(4):
        shift = np.uint64(16 * p)
        count[:] = 0
        for i in range(n):
            count[((key[i] >> shift) & mask) + 1] += 1
        if count.max() == n:
            continue
        for d in range(65536):
            count[d + 1] += count[d]
        for i in range(n):
            d = (key[i] >> shift) & mask
            order_next[count[d]] = order[i]
            key_next[count[d]] = key[i]
            count[d] += 1
        order, order_next = order_next, order
        key, key_next = key_next, key
    return order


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
    for g in depth_order(depths):
        for ty in range(lo[g, 1], hi[g, 1]):
            for tx in range(lo[g, 0], hi[g, 0]):
                t = ty * tiles_x + tx
                gid[fill[t]] = g
                fill[t] += 1
    return gid, offsets


@njit(cache=True, nogil=True)
def gather(means2d, conics, opacities, features, gid):
    """Per-intersection copies in (tile, depth) order, so each pixel reads its tile's gaussians contiguously: (M,
    6 + F) mean (2), conic (3), opacity, features; and (M, 2) the half widths in pixels of each one's alpha box,
    the box of the ellipse where alpha >= 1/255 (opacity * G >= 1/255: d^T conic d <= 2 ln(255 opacity)) with a
    margin, -1 where it reaches no pixel, +inf where the conic is no ellipse (the whole tile, as the per-pixel
    test). Every pixel outside the box fails the kernels' alpha test, so visiting only the box's pixels changes
    nothing but the work."""
    n = means2d.shape[0]
    half = np.empty((n, 2), features.dtype)
    for i in range(n):
        a, b, c = conics[i, 0], conics[i, 1], conics[i, 2]
        det = a * c - b * b
        k2 = 2.0 * np.log(max(opacities[i], 1e-30) * 255.0) + 1e-3
        if k2 <= 0.0:
            half[i, 0], half[i, 1] = -1.0, -1.0
        elif det <= 0.0:
            half[i, 0], half[i, 1] = np.inf, np.inf
        else:
            half[i, 0], half[i, 1] = np.sqrt(k2 * c / det) + 1e-3, np.sqrt(k2 * a / det) + 1e-3
    m = gid.shape[0]
    nf = features.shape[1]
    g = np.empty((m, 6 + nf), features.dtype)
    box = np.empty((m, 2), features.dtype)
    for k in range(m):
        i = gid[k]
        g[k, 0], g[k, 1] = means2d[i, 0], means2d[i, 1]
        g[k, 2], g[k, 3], g[k, 4] = conics[i, 0], conics[i, 1], conics[i, 2]
        g[k, 5] = opacities[i]
        for c in range(nf):
            g[k, 6 + c] = features[i, c]
        box[k, 0], box[k, 1] = half[i, 0], half[i, 1]
    return g, box


@njit(cache=True, nogil=True, inline="always")
def _pixel_box(g, half, tx0, ty0, x_end, y_end):
    """The tile's pixels (x0, x1, y0, y1; half-open) whose centres lie in an intersection's alpha box (`gather`)."""
    ex, ey = half[0], half[1]
    if ex < 0.0:
        return 0, 0, 0, 0
    if ex == np.inf or ey == np.inf:
        return tx0, x_end, ty0, y_end
    x0 = max(tx0, int(np.ceil(g[0] - ex - 0.5)))
    x1 = min(x_end, int(np.floor(g[0] + ex - 0.5)) + 1)
    y0 = max(ty0, int(np.ceil(g[1] - ey - 0.5)))
    y1 = min(y_end, int(np.floor(g[1] + ey - 0.5)) + 1)
    return x0, x1, y0, y1


def tile_order(n_tiles: int, threads: int) -> np.ndarray:
    """The order the kernels' parallel loop visits the tiles in: thread r of `threads` takes the tiles t = r mod
    `threads` (numba splits a prange into one contiguous block per thread), so each thread gets tiles from every
    row of the image. In row order one thread got the sky's cheap rows and the other the ground's."""
    threads = max(int(threads), 1)
    return np.concatenate([np.arange(r, n_tiles, threads, dtype=np.int64) for r in range(threads)])


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy", nogil=True)
def rasterize_forward(sorted_g, boxes, offsets, width, height, tile, tiles_x, order):
    """Composite features front to back: (H, W, F) features, (H, W) final transmittance, (H, W) last index + 1.

    `sorted_g` is `gather(...)`: per intersection mean (2), conic (3), opacity, features (F). Each tile walks its
    depth-sorted gaussians once, each gaussian visiting only the tile's pixels in its alpha box (`_pixel_box`);
    every pixel sees its gaussians in the same order, with the same arithmetic and early stop, as a pixel walking
    the whole list (3DGS's per-pixel loop), and the tile stops when all its pixels have. `order`: the tiles in the
    order the threads take them (`tile_order`); the tiles are independent, so it changes the speed alone.
    """
    nf = sorted_g.shape[1] - 6
    out = np.empty((height, width, nf), sorted_g.dtype)  # every pixel is in one tile, which writes it
    final_t = np.empty((height, width), sorted_g.dtype)
    last = np.empty((height, width), np.int64)
    n_tiles = offsets.shape[0] - 1
    for j in prange(n_tiles):
        t = order[j]
        start, end = offsets[t], offsets[t + 1]
        tx0 = (t % tiles_x) * tile
        ty0 = (t // tiles_x) * tile
        x_end, y_end = min(tx0 + tile, width), min(ty0 + tile, height)
        n_pixels = (x_end - tx0) * (y_end - ty0)
        # the tile's pixels in local buffers (cache-resident), written to the images at the end
        acc = np.zeros((tile, tile, nf), sorted_g.dtype)
        trans = np.ones((tile, tile), sorted_g.dtype)
        stop = np.full((tile, tile), start, np.int64)
        done = np.zeros((tile, tile), np.bool_)
        n_done = 0
        for k in range(start, end):
            g = sorted_g[k]
            x0, x1, y0, y1 = _pixel_box(g, boxes[k], tx0, ty0, x_end, y_end)
            for py in range(y0, y1):
                dy = g[1] - (py + 0.5)
                ly = py - ty0
                for px in range(x0, x1):
                    lx = px - tx0
                    if done[ly, lx]:
                        continue
                    dx = g[0] - (px + 0.5)
                    power = -0.5 * (g[2] * dx * dx + g[4] * dy * dy) - g[3] * dx * dy
                    if power > 0.0 or power < POWER_MIN:
                        continue
                    alpha = min(ALPHA_MAX, g[5] * np.exp(power))
                    if alpha < ALPHA_MIN:
                        continue
                    T = trans[ly, lx]
                    next_t = T * (1.0 - alpha)
                    if next_t < T_MIN:
                        done[ly, lx] = True
                        n_done += 1
                        continue
                    w = alpha * T
                    for c in range(nf):
                        acc[ly, lx, c] += w * g[6 + c]
                    trans[ly, lx] = next_t
                    stop[ly, lx] = k + 1
            if n_done == n_pixels:
                break
        for py in range(ty0, y_end):
            for px in range(tx0, x_end):
                final_t[py, px] = trans[py - ty0, px - tx0]
                last[py, px] = stop[py - ty0, px - tx0]
                for c in range(nf):
                    out[py, px, c] = acc[py - ty0, px - tx0, c]
    return out, final_t, last


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy", nogil=True)
def rasterize_backward(sorted_g, boxes, offsets, width, height, tile, tiles_x, final_t, last, grad_out,
                       grad_alpha, order):
    """Per-intersection gradients (M, 6 + F): d/d mean (2), conic (3), opacity, features (F).

    Each tile walks its gaussians back to front, each visiting its alpha box's pixels (as the forward pass);
    every pixel sees the gaussians it composited in reverse order, and each intersection's gradient sums its
    pixels in row order, as a per-pixel loop would. Every intersection belongs to one tile and a tile to one
    task, so the accumulation needs no atomics; `reduce_gradients` sums them per gaussian. `order`: as the forward's.
    The tile's per-pixel inputs are copied to local buffers and an intersection's sums kept in locals, written once.
    """
    m, width_g = sorted_g.shape
    nf = width_g - 6
    grad = np.zeros((m, width_g), sorted_g.dtype)
    n_tiles = offsets.shape[0] - 1
    for j in prange(n_tiles):
        t = order[j]
        start = offsets[t]
        tx0 = (t % tiles_x) * tile
        ty0 = (t // tiles_x) * tile
        x_end, y_end = min(tx0 + tile, width), min(ty0 + tile, height)
        # per pixel of the tile: transmittance, the running sum behind and the last composited gaussian; its last
        # index + 1, the alpha gradient's term (grad_alpha * final T) and the output's gradient
        T = np.ones((tile, tile), sorted_g.dtype)
        acc = np.zeros((tile, tile, nf), sorted_g.dtype)
        last_f = np.zeros((tile, tile, nf), sorted_g.dtype)
        last_alpha = np.zeros((tile, tile), sorted_g.dtype)
        stop = np.zeros((tile, tile), np.int64)
        g_alpha = np.zeros((tile, tile), sorted_g.dtype)
        g_out = np.zeros((tile, tile, nf), sorted_g.dtype)
        g_feat = np.zeros(nf, sorted_g.dtype)
        k_end = start
        for py in range(ty0, y_end):
            for px in range(tx0, x_end):
                ly, lx = py - ty0, px - tx0
                T[ly, lx] = final_t[py, px]
                stop[ly, lx] = last[py, px]
                g_alpha[ly, lx] = grad_alpha[py, px] * final_t[py, px]
                for c in range(nf):
                    g_out[ly, lx, c] = grad_out[py, px, c]
                k_end = max(k_end, last[py, px])
        for k in range(k_end - 1, start - 1, -1):
            g = sorted_g[k]
            x0, x1, y0, y1 = _pixel_box(g, boxes[k], tx0, ty0, x_end, y_end)
            if x0 >= x1 or y0 >= y1:
                continue
            mx, my = g[0], g[1]
            ca, cb, cc = g[2], g[3], g[4]
            opac = g[5]
            d_mx = d_my = d_ca = d_cb = d_cc = d_op = 0.0
            for c in range(nf):
                g_feat[c] = 0.0
            for py in range(y0, y1):
                dy = my - (py + 0.5)
                ly = py - ty0
                for px in range(x0, x1):
                    lx = px - tx0
                    if k >= stop[ly, lx]:
                        continue
                    dx = mx - (px + 0.5)
                    power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy
                    if power > 0.0 or power < POWER_MIN:
                        continue
                    G = np.exp(power)
                    raw = opac * G
                    alpha = min(ALPHA_MAX, raw)
                    if alpha < ALPHA_MIN:
                        continue
                    inv = 1.0 / (1.0 - alpha)
                    Tp = T[ly, lx] * inv
                    T[ly, lx] = Tp
                    w = alpha * Tp
                    la = last_alpha[ly, lx]
                    d_alpha = 0.0
                    for c in range(nf):
                        f = g[6 + c]
                        a_c = la * last_f[ly, lx, c] + (1.0 - la) * acc[ly, lx, c]
                        acc[ly, lx, c] = a_c
                        last_f[ly, lx, c] = f
                        go = g_out[ly, lx, c]
                        d_alpha += (f - a_c) * go
                        g_feat[c] += w * go
                    d_alpha = d_alpha * Tp + g_alpha[ly, lx] * inv
                    last_alpha[ly, lx] = alpha
                    if raw >= ALPHA_MAX:
                        continue  # clamped: alpha does not depend on G or the opacity
                    d_op += G * d_alpha
                    dG = opac * d_alpha
                    gdx = G * dx
                    gdy = G * dy
                    d_mx += dG * (-gdx * ca - gdy * cb)
                    d_my += dG * (-gdy * cc - gdx * cb)
                    d_ca += dG * (-0.5 * gdx * dx)
                    d_cb += dG * (-gdx * dy)
                    d_cc += dG * (-0.5 * gdy * dy)
            grad[k, 0], grad[k, 1], grad[k, 2], grad[k, 3], grad[k, 4], grad[k, 5] = d_mx, d_my, d_ca, d_cb, d_cc, d_op
            for c in range(nf):
                grad[k, 6 + c] = g_feat[c]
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
