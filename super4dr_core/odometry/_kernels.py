"""numba kernels of the odometry, compiled on first call and cached on disk (import this module lazily).

Each has a plain numpy/scipy reference elsewhere that the tests compare it with: `grid_query` with
nn_grid.query_reference (cKDTree), `icp` with geometric.register_points(..., backend="python"), `dbscan` with
scans.dbscan_labels(..., backend="scipy") (and scikit-learn's DBSCAN), `knn_grid` with `knn_brute` (and
torch's cdist + topk), `voxel_first` with geometric.voxel_subsample(..., backend="numpy"), `doppler_fit` with
doppler.estimate_ego_velocity(..., backend="numpy").
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def bounds(points):
    """Per-axis min and max of (M, 3) points in one pass."""
    lo = points[0].copy()
    hi = points[0].copy()
    for i in range(1, points.shape[0]):
        for r in range(3):
            v = points[i, r]
            if v < lo[r]:
                lo[r] = v
            elif v > hi[r]:
                hi[r] = v
    return lo, hi


@njit(cache=True, nogil=True)
def grid_build(points, origin, cell, dims):
    n = points.shape[0]
    ncell = dims[0] * dims[1] * dims[2]
    keys = np.empty(n, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        ix = min(int((points[i, 0] - origin[0]) / cell), dims[0] - 1)
        iy = min(int((points[i, 1] - origin[1]) / cell), dims[1] - 1)
        iz = min(int((points[i, 2] - origin[2]) / cell), dims[2] - 1)
        k = (ix * dims[1] + iy) * dims[2] + iz
        keys[i] = k
        start[k + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    sorted_pts = np.empty((n, 3))
    for i in range(n):
        slot = fill[keys[i]]
        order[slot] = i
        sorted_pts[slot] = points[i]
        fill[keys[i]] += 1
    return start, order, sorted_pts

@njit(cache=True)
def grid_query(sorted_pts, start, origin, cell, dims, q, radius):
    n = q.shape[0]
    dist = np.full(n, np.inf)
    idx = np.full(n, -1, np.int64)
    r2 = radius * radius
    for i in range(n):
        cx = int(np.floor((q[i, 0] - origin[0]) / cell))
        cy = int(np.floor((q[i, 1] - origin[1]) / cell))
        cz = int(np.floor((q[i, 2] - origin[2]) / cell))
        best = r2
        best_j = -1
        # the query's own cell first: its neighbour usually bounds `best` so that most other cells are skipped
        for pass_ in range(2):
            for x in range(max(cx - 1, 0), min(cx + 2, dims[0])):
                gx = max(origin[0] + x * cell - q[i, 0], 0.0, q[i, 0] - origin[0] - (x + 1) * cell)
                for y in range(max(cy - 1, 0), min(cy + 2, dims[1])):
                    gy = max(origin[1] + y * cell - q[i, 1], 0.0, q[i, 1] - origin[1] - (y + 1) * cell)
                    for z in range(max(cz - 1, 0), min(cz + 2, dims[2])):
                        own = x == cx and y == cy and z == cz
                        if own != (pass_ == 0):
                            continue
                        gz = max(origin[2] + z * cell - q[i, 2], 0.0, q[i, 2] - origin[2] - (z + 1) * cell)
                        if gx * gx + gy * gy + gz * gz >= best:
                            continue  # no point of this cell can be nearer than the best so far
                        k = (x * dims[1] + y) * dims[2] + z
                        for j in range(start[k], start[k + 1]):
                            dx = sorted_pts[j, 0] - q[i, 0]
                            dy = sorted_pts[j, 1] - q[i, 1]
                            dz = sorted_pts[j, 2] - q[i, 2]
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < best:
                                best = d2
                                best_j = j
        if best_j >= 0:
            dist[i] = np.sqrt(best)
            idx[i] = best_j
    return dist, idx



@njit(cache=True)
def _kabsch(src, dst, w, n):
    """Weighted Kabsch on the first n rows: R (3, 3), t (3,)."""
    wsum = 0.0
    mu_s = np.zeros(3)
    mu_d = np.zeros(3)
    for i in range(n):  # scalar loops: no temporary arrays per point
        wsum += w[i]
        for r in range(3):
            mu_s[r] += w[i] * src[i, r]
            mu_d[r] += w[i] * dst[i, r]
    mu_s /= wsum
    mu_d /= wsum
    H = np.zeros((3, 3))
    for i in range(n):
        a0, a1, a2 = src[i, 0] - mu_s[0], src[i, 1] - mu_s[1], src[i, 2] - mu_s[2]
        b0, b1, b2 = dst[i, 0] - mu_d[0], dst[i, 1] - mu_d[1], dst[i, 2] - mu_d[2]
        wa0, wa1, wa2 = w[i] * a0, w[i] * a1, w[i] * a2
        H[0, 0] += wa0 * b0
        H[0, 1] += wa0 * b1
        H[0, 2] += wa0 * b2
        H[1, 0] += wa1 * b0
        H[1, 1] += wa1 * b1
        H[1, 2] += wa1 * b2
        H[2, 0] += wa2 * b0
        H[2, 1] += wa2 * b1
        H[2, 2] += wa2 * b2
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    if np.linalg.det(Vt.T @ U.T) < 0:
        D[2, 2] = -1.0
    R = Vt.T @ D @ U.T
    return R, mu_d - R @ mu_s


@njit(cache=True)
def icp(source, sorted_pts, start, origin, cell, dims, T_init, threshold, max_iterations, convergence,
        min_correspondences):
    """Distance-weighted point-to-point ICP on the grid (the loop of geometric.register_points).

    Returns (T (4, 4), correspondences, iterations, weighted rmse, ok).
    """
    T = T_init.copy()
    n = source.shape[0]
    moved = np.empty((n, 3))
    src = np.empty((n, 3))
    dst = np.empty((n, 3))
    w = np.empty(n)
    rmse = np.inf
    count = 0
    it = 0
    for it in range(1, max_iterations + 1):
        for i in range(n):
            for r in range(3):
                moved[i, r] = T[r, 0] * source[i, 0] + T[r, 1] * source[i, 1] + T[r, 2] * source[i, 2] + T[r, 3]
        d, j = grid_query(sorted_pts, start, origin, cell, dims, moved, threshold)
        count = 0
        se = 0.0
        wsum = 0.0
        for i in range(n):
            if j[i] >= 0:
                for r in range(3):
                    src[count, r] = moved[i, r]
                    dst[count, r] = sorted_pts[j[i], r]
                w[count] = (threshold - d[i]) / threshold  # paper Eq. 12 with d_max = threshold
                se += w[count] * d[i] * d[i]
                wsum += w[count]
                count += 1
        if count < min_correspondences or wsum <= 0.0:
            return T, count, it, np.inf, False
        R, t = _kabsch(src, dst, w, count)
        dT = np.eye(4)
        dT[:3, :3] = R
        dT[:3, 3] = t
        T = dT @ T
        rmse = np.sqrt(se / wsum)
        sin = 0.5 * np.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
        angle = np.arctan2(sin, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0)
        if np.sqrt(t[0] ** 2 + t[1] ** 2 + t[2] ** 2) + angle * threshold < convergence:
            break
    return T, count, it, rmse, True


@njit(cache=True)
def farthest_points(points, n, first):
    """n indices by farthest point sampling of (M, 3) points (M >= n) from index `first`; the reference is
    network.farthest_point_sampling's numpy loop."""
    m = points.shape[0]
    chosen = np.empty(n, np.int64)
    d = np.full(m, np.inf)
    best = first
    for k in range(n):
        chosen[k] = best
        # one pass: each point's distance to the chosen set, and the farthest point (its first index)
        px, py, pz = points[best, 0], points[best, 1], points[best, 2]
        far, far_d = 0, -1.0
        for i in range(m):
            v = (points[i, 0] - px) ** 2 + (points[i, 1] - py) ** 2 + (points[i, 2] - pz) ** 2
            if v < d[i]:
                d[i] = v
            if d[i] > far_d:
                far, far_d = i, d[i]
        best = far
    return chosen


@njit(cache=True, nogil=True)
def knn_brute(query, ref, k):
    """(B, Nq, k) indices of the k nearest `ref` points of each `query` point, nearest first (batched brute
    force with an insertion-sorted list; the reference is torch.cdist + topk in network.knn)."""
    B, nq = query.shape[0], query.shape[1]
    nr = ref.shape[1]
    out = np.empty((B, nq, k), np.int64)
    best_d = np.empty(k)
    best_i = np.empty(k, np.int64)
    for b in range(B):
        r = ref[b]
        for i in range(nq):
            qx, qy, qz = query[b, i, 0], query[b, i, 1], query[b, i, 2]
            filled = 0
            worst = np.inf
            for j in range(nr):
                dx, dy, dz = qx - r[j, 0], qy - r[j, 1], qz - r[j, 2]
                d = dx * dx + dy * dy + dz * dz
                if d >= worst:
                    continue
                pos = filled if filled < k else k - 1
                while pos > 0 and best_d[pos - 1] > d:
                    best_d[pos] = best_d[pos - 1]
                    best_i[pos] = best_i[pos - 1]
                    pos -= 1
                best_d[pos] = d
                best_i[pos] = j
                if filled < k:
                    filled += 1
                if filled == k:
                    worst = best_d[k - 1]
            for p in range(k):
                out[b, i, p] = best_i[p]
    return out


@njit(cache=True, nogil=True)
def knn_grid(query, ref, k):
    """`knn_brute`'s indices, index for index (the k smallest (distance, index) pairs, nearest first), from a
    2-D grid over the reference points' x, y (about 3 points per cell): each query visits rings of cells around
    its own, nearest first, until the next ring cannot hold a point nearer than its k-th."""
    B, nq = query.shape[0], query.shape[1]
    nr = ref.shape[1]
    out = np.empty((B, nq, k), np.int64)
    best_d = np.empty(k)
    best_i = np.empty(k, np.int64)
    for b in range(B):
        r = ref[b]
        x0, x1, y0, y1 = r[0, 0], r[0, 0], r[0, 1], r[0, 1]
        for j in range(1, nr):
            x0, x1 = min(x0, r[j, 0]), max(x1, r[j, 0])
            y0, y1 = min(y0, r[j, 1]), max(y1, r[j, 1])
        cell = max(np.sqrt(3.0 * max(x1 - x0, 1e-3) * max(y1 - y0, 1e-3) / nr), 1e-3)
        nx = min(int((x1 - x0) / cell) + 1, 4096)
        ny = min(int((y1 - y0) / cell) + 1, 4096)
        cell = max((x1 - x0) / (nx - 0.5), (y1 - y0) / (ny - 0.5), cell)  # every point inside the grid
        # counting sort of the points by cell (CSR: start[c] .. start[c + 1])
        cid = np.empty(nr, np.int64)
        start = np.zeros(nx * ny + 1, np.int64)
        for j in range(nr):
            c = int((r[j, 0] - x0) / cell) * ny + int((r[j, 1] - y0) / cell)
            cid[j] = c
            start[c + 1] += 1
        for c in range(nx * ny):
            start[c + 1] += start[c]
        fill = start[:-1].copy()
        members = np.empty(nr, np.int64)
        for j in range(nr):
            members[fill[cid[j]]] = j
            fill[cid[j]] += 1
        for i in range(nq):
            qx, qy, qz = query[b, i, 0], query[b, i, 1], query[b, i, 2]
            cx = min(max(int(np.floor((qx - x0) / cell)), -1), nx)  # may lie outside: clipped to a ring around
            cy = min(max(int(np.floor((qy - y0) / cell)), -1), ny)
            # distance from the query to its cell's border: no point of ring `ring` is nearer than
            # (ring - 1) * cell + edge
            fx, fy = (qx - x0) / cell - cx, (qy - y0) / cell - cy
            edge = cell * max(min(fx, 1.0 - fx, fy, 1.0 - fy), 0.0)
            filled = 0
            ring = 0
            max_ring = max(cx + 1, nx - cx, cy + 1, ny - cy)
            while ring <= max_ring:
                if filled == k and ring > 0:
                    gap = (ring - 1) * cell + edge
                    if gap * gap > best_d[k - 1]:
                        break
                for gx in range(cx - ring, cx + ring + 1):
                    if gx < 0 or gx >= nx:
                        continue
                    side = gx == cx - ring or gx == cx + ring
                    step = 1 if side else 2 * ring
                    gy = cy - ring
                    while gy <= cy + ring:
                        if 0 <= gy < ny:
                            c = gx * ny + gy
                            for m in range(start[c], start[c + 1]):
                                j = members[m]
                                dx, dy, dz = qx - r[j, 0], qy - r[j, 1], qz - r[j, 2]
                                d = dx * dx + dy * dy + dz * dz
                                if filled == k and (d > best_d[k - 1] or (d == best_d[k - 1] and j > best_i[k - 1])):
                                    continue
                                pos = filled if filled < k else k - 1
                                while pos > 0 and (best_d[pos - 1] > d
                                                   or (best_d[pos - 1] == d and best_i[pos - 1] > j)):
                                    best_d[pos] = best_d[pos - 1]
                                    best_i[pos] = best_i[pos - 1]
                                    pos -= 1
                                best_d[pos] = d
                                best_i[pos] = j
                                if filled < k:
                                    filled += 1
                        gy += step
                ring += 1
            for p in range(k):
                out[b, i, p] = best_i[p]
    return out


@njit(cache=True, nogil=True)
def voxel_first(xyz, voxel):
    """Indices (ascending) of the first point of each occupied voxel of edge `voxel` (a scalar of xyz's dtype:
    the voxel keys are floor(xyz / voxel) in that precision, as numpy computes them), by an open-addressing hash
    of the keys in input order; the reference is geometric.voxel_subsample's `np.unique`."""
    n = xyz.shape[0]
    size = 16
    while size < 2 * n:
        size *= 2
    mask = size - 1
    used = np.zeros(size, np.bool_)
    kx = np.empty(size, np.int64)
    ky = np.empty(size, np.int64)
    kz = np.empty(size, np.int64)
    out = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        a = np.int64(np.floor(xyz[i, 0] / voxel))
        b = np.int64(np.floor(xyz[i, 1] / voxel))
        c = np.int64(np.floor(xyz[i, 2] / voxel))
        h = ((a * 73856093) ^ (b * 19349663) ^ (c * 83492791)) & mask
        while used[h] and not (kx[h] == a and ky[h] == b and kz[h] == c):
            h = (h + 1) & mask
        if not used[h]:
            used[h] = True
            kx[h], ky[h], kz[h] = a, b, c
            out[count] = i
            count += 1
    return out[:count]


@njit(cache=True, nogil=True)
def pairs_within(points, eps):
    """Index pairs (P, 2) of (N, 3) points at most eps apart, each pair once, by a sweep along x."""
    n = points.shape[0]
    order = np.argsort(points[:, 0])
    eps2 = eps * eps
    found = []
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            if points[j, 0] - points[i, 0] > eps:
                break
            d = ((points[i, 0] - points[j, 0]) ** 2 + (points[i, 1] - points[j, 1]) ** 2
                 + (points[i, 2] - points[j, 2]) ** 2)
            if d <= eps2:
                found.append((i, j))
    out = np.empty((len(found), 2), np.int64)
    for p in range(len(found)):
        out[p, 0], out[p, 1] = found[p]
    return out


@njit(cache=True, nogil=True)
def dbscan(points, eps, min_samples):
    """DBSCAN labels (N,) of (N, 3) points, -1 for noise, in scikit-learn's order: neighbours within eps (itself
    included; `pairs_within`), clusters grown from the lowest unlabelled core point, a border point kept by the
    first cluster that reaches it. The reference is scans.dbscan_labels(..., backend="scipy")."""
    n = points.shape[0]
    labels = np.full(n, -1, np.int64)
    if n == 0:
        return labels
    pairs = pairs_within(points, eps)
    start = np.zeros(n + 1, np.int64)  # neighbour lists, both ends of each pair
    for p in range(pairs.shape[0]):
        start[pairs[p, 0] + 1] += 1
        start[pairs[p, 1] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    nbr = np.empty(start[n], np.int64)
    fill = start[:n].copy()
    for p in range(pairs.shape[0]):
        i, j = pairs[p, 0], pairs[p, 1]
        nbr[fill[i]] = j
        fill[i] += 1
        nbr[fill[j]] = i
        fill[j] += 1
    core = start[1:] - start[:-1] + 1 >= min_samples  # itself included
    stack = np.empty(n, np.int64)
    cluster = 0
    for seed in range(n):
        if not core[seed] or labels[seed] >= 0:
            continue
        labels[seed] = cluster
        top = 1
        stack[0] = seed
        while top > 0:
            top -= 1
            p = stack[top]
            for e in range(start[p], start[p + 1]):
                q = nbr[e]
                if labels[q] < 0:
                    labels[q] = cluster
                    if core[q]:
                        stack[top] = q
                        top += 1
        cluster += 1
    return labels


@njit(cache=True, nogil=True)
def _residual_columns(At, v):
    """The columns of At (d, N), d = 2 or 3, and v's entries, padded to three (zeros)."""
    if At.shape[0] == 3:
        return At[0], At[1], At[2], v[0], v[1], v[2]
    return At[0], At[1], np.zeros(At.shape[1]), v[0], v[1], 0.0


@njit(cache=True, nogil=True)
def _count_agreeing(At, b, v, threshold):
    """How many rows of A (given as its columns At) have |A v - b| < threshold (a loop the compiler vectorizes)."""
    a0, a1, a2, v0, v1, v2 = _residual_columns(At, v)
    count = 0
    for i in range(b.shape[0]):
        count += abs(a0[i] * v0 + a1[i] * v1 + a2[i] * v2 - b[i]) < threshold
    return count


@njit(cache=True, nogil=True)
def _agreeing(At, b, v, threshold):
    """|A v - b| < threshold per row, and how many."""
    a0, a1, a2, v0, v1, v2 = _residual_columns(At, v)
    agree = np.empty(b.shape[0], np.bool_)
    for i in range(b.shape[0]):
        agree[i] = abs(a0[i] * v0 + a1[i] * v1 + a2[i] * v2 - b[i]) < threshold
    return agree, int(np.count_nonzero(agree))


@njit(cache=True, nogil=True)
def _det(M, d):
    """Determinant of the leading d x d block of M, d = 2 or 3 (by cofactors)."""
    if d == 2:
        return M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]) - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@njit(cache=True, nogil=True)
def _solve(M, y, d, det):
    """x with M x = y for a d x d M (d = 2 or 3) of determinant `det` != 0 (Cramer's rule)."""
    x = np.empty(d)
    C = np.empty((d, d))
    for k in range(d):
        for r in range(d):
            for c in range(d):
                C[r, c] = y[r] if c == k else M[r, c]
        x[k] = _det(C, d) / det
    return x


@njit(cache=True, nogil=True)
def doppler_fit(At, b, As, bs, threshold, refinements):
    """The Doppler ego velocity's RANSAC and Huber refinement (doppler.estimate_ego_velocity; its numpy code,
    `_fit_numpy`, is the reference): the minimal sets As (H, d, d), bs (H, d), d = 2 or 3, solved and scored
    against the rows of A, given as its columns At (d, N), and b (N,) (the first best; sets with |det| < 1e-6
    skipped; a least-squares fit to every row when none is solvable), then `refinements` iteratively reweighted
    least squares (Huber at threshold / 2) on the agreeing rows, by their normal equations (numpy's least squares
    where those are near singular). Returns the velocity (d,) and the mask of the rows that agree with it."""
    d, n = At.shape
    v = np.zeros(d)
    best = -1
    for k in range(As.shape[0]):
        det = _det(As[k], d)
        if abs(det) < 1e-6:
            continue
        x = _solve(As[k], bs[k], d, det)
        count = _count_agreeing(At, b, x, threshold)
        if count > best:
            best = count
            v[:] = x
    eps = np.finfo(np.float64).eps
    if best < 0:
        v = np.linalg.lstsq(np.ascontiguousarray(At.T), b, eps * max(n, d))[0]  # numpy's default cutoff
    agree, count = _agreeing(At, b, v, threshold)
    scale = threshold / 2
    N = np.empty((d, d))
    g = np.empty(d)
    w = np.empty(n)
    for _ in range(refinements):
        if count < d:
            break
        a0, a1, a2, v0, v1, v2 = _residual_columns(At, v)
        for i in range(n):
            r = abs(a0[i] * v0 + a1[i] * v1 + a2[i] * v2 - b[i])
            w[i] = 0.0 if not agree[i] else 1.0 if r <= scale else scale / max(r, 1e-12)
        for c in range(d):
            g[c] = np.sum(w * At[c] * b)
            for e in range(c, d):
                N[c, e] = N[e, c] = np.sum(w * At[c] * At[e])
        det = _det(N, d)
        trace = 0.0
        for c in range(d):
            trace += N[c, c]
        if det > 1e-9 * trace ** d:  # well conditioned (the normal matrix is positive semi-definite)
            v = _solve(N, g, d, det)
        else:
            keep = np.flatnonzero(agree)
            sw = np.sqrt(w[keep])
            Aw = np.empty((keep.shape[0], d))
            for c in range(d):
                Aw[:, c] = At[c][keep] * sw
            v = np.linalg.lstsq(Aw, b[keep] * sw, eps * max(keep.shape[0], d))[0]
        agree, count = _agreeing(At, b, v, threshold)
    return v, agree
