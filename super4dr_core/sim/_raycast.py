"""numba ray caster of the simulated world (compiled on first call, cached on disk; import lazily).

The world is a ground plane z = 0 plus primitives in a local frame rotated by yaw about z:
BOX (half extents hx, hy, hz), CYLINDER (vertical, radius hx, half height hz) and ELLIPSOID (semi-axes hx, hx,
hz). Rays come as a (H, W) grid; each primitive carries a rectangle of that grid outside which its rays cannot hit
it (computed by the caller from its corners), so a cast costs about the covered area, like a rasterizer.
"""

import numpy as np
from numba import njit, prange

from super4dr_core.sim.world import BOX, CYLINDER, GROUND, SKY

_EPS = 1e-6


@njit(cache=True, inline="always")
def _slab(o, d, h, t0, t1, ax, sgn, a):
    """One axis of the slab test: narrows [t0, t1]; records the entry axis and the side."""
    if abs(d) < 1e-12:
        if abs(o) > h:
            return 1.0, -1.0, ax, sgn  # parallel and outside: empty interval
        return t0, t1, ax, sgn
    ta = (-h - o) / d
    tb = (h - o) / d
    s = -1.0
    if ta > tb:
        ta, tb = tb, ta
        s = 1.0
    if ta > t0:
        t0, ax, sgn = ta, a, s
    t1 = min(t1, tb)
    return t0, t1, ax, sgn


@njit(cache=True, inline="always")
def _box(ox, oy, oz, dx, dy, dz, hx, hy, hz):
    t0, t1, ax, sgn = _slab(ox, dx, hx, -1e30, 1e30, 0, 1.0, 0)
    t0, t1, ax, sgn = _slab(oy, dy, hy, t0, t1, ax, sgn, 1)
    t0, t1, ax, sgn = _slab(oz, dz, hz, t0, t1, ax, sgn, 2)
    if t0 > t1 or t0 < _EPS:  # miss, behind, or the origin is inside
        return -1.0, 0.0, 0.0, 0.0
    if ax == 0:
        return t0, sgn, 0.0, 0.0
    if ax == 1:
        return t0, 0.0, sgn, 0.0
    return t0, 0.0, 0.0, sgn


@njit(cache=True, inline="always")
def _cylinder(ox, oy, oz, dx, dy, dz, r, hz):
    best = -1.0
    nx = ny = nz = 0.0
    a = dx * dx + dy * dy
    if a > 1e-12:
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - r * r
        disc = b * b - a * c
        if disc >= 0.0:
            t = (-b - np.sqrt(disc)) / a
            if t > _EPS and abs(oz + t * dz) <= hz:
                best = t
                nx, ny = (ox + t * dx) / r, (oy + t * dy) / r
    if abs(dz) > 1e-12:
        for cap in (hz, -hz):
            t = (cap - oz) / dz
            if t > _EPS and (best < 0.0 or t < best):
                x, y = ox + t * dx, oy + t * dy
                if x * x + y * y <= r * r:
                    best = t
                    nx, ny, nz = 0.0, 0.0, 1.0 if cap > 0 else -1.0
    return best, nx, ny, nz


@njit(cache=True, inline="always")
def _ellipsoid(ox, oy, oz, dx, dy, dz, ra, rc):
    sx, sz = 1.0 / ra, 1.0 / rc
    px, py, pz = ox * sx, oy * sx, oz * sz
    qx, qy, qz = dx * sx, dy * sx, dz * sz
    a = qx * qx + qy * qy + qz * qz
    b = px * qx + py * qy + pz * qz
    c = px * px + py * py + pz * pz - 1.0
    disc = b * b - a * c
    if disc < 0.0 or c < 0.0:  # miss, or the origin is inside
        return -1.0, 0.0, 0.0, 0.0
    t = (-b - np.sqrt(disc)) / a
    if t < _EPS:
        return -1.0, 0.0, 0.0, 0.0
    x, y, z = ox + t * dx, oy + t * dy, oz + t * dz
    nx, ny, nz = x * sx * sx, y * sx * sx, z * sz * sz
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    return t, nx / norm, ny / norm, nz / norm


@njit(cache=True, inline="always")
def intersect(kind, ox, oy, oz, dx, dy, dz, cx, cy, cz, c, s, hx, hy, hz):
    """(t, normal in world) of one ray with one primitive; t < 0: no hit."""
    # into the primitive's frame: translate, rotate by -yaw
    px, py, pz = ox - cx, oy - cy, oz - cz
    lx, ly = c * px + s * py, -s * px + c * py
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    if kind == BOX:
        t, nx, ny, nz = _box(lx, ly, pz, ldx, ldy, dz, hx, hy, hz)
    elif kind == CYLINDER:
        t, nx, ny, nz = _cylinder(lx, ly, pz, ldx, ldy, dz, hx, hz)
    else:
        t, nx, ny, nz = _ellipsoid(lx, ly, pz, ldx, ldy, dz, hx, hz)
    return t, c * nx - s * ny, s * nx + c * ny, nz


@njit(cache=True, parallel=True)
def cast(origin, dirs, rects, kind, center, cos_yaw, sin_yaw, half, t_max, ground):
    """Nearest hit of every ray of the (H, W, 3) unit-direction grid `dirs` from `origin`.

    rects (P, 4) int: row0, row1, col0, col1 (half-open) of the grid each primitive may cover.
    Returns t (H, W) (t_max where nothing is hit), hit (H, W) int32 (primitive index, GROUND or SKY) and
    normals (H, W, 3) in world.
    """
    H, W = dirs.shape[0], dirs.shape[1]
    t_out = np.full((H, W), t_max)
    hit = np.full((H, W), SKY, np.int32)
    normal = np.zeros((H, W, 3))
    ox, oy, oz = origin[0], origin[1], origin[2]
    P = kind.shape[0]
    for r in prange(H):
        if ground:
            for col in range(W):
                dz = dirs[r, col, 2]
                if dz < -1e-9:
                    t = -oz / dz
                    if t < t_out[r, col]:
                        t_out[r, col] = t
                        hit[r, col] = GROUND
                        normal[r, col, 2] = 1.0
        for p in range(P):
            if r < rects[p, 0] or r >= rects[p, 1]:
                continue
            for col in range(rects[p, 2], rects[p, 3]):
                t, nx, ny, nz = intersect(kind[p], ox, oy, oz, dirs[r, col, 0], dirs[r, col, 1], dirs[r, col, 2],
                                          center[p, 0], center[p, 1], center[p, 2], cos_yaw[p], sin_yaw[p],
                                          half[p, 0], half[p, 1], half[p, 2])
                if t > 0.0 and t < t_out[r, col]:
                    t_out[r, col] = t
                    hit[r, col] = p
                    normal[r, col, 0] = nx
                    normal[r, col, 1] = ny
                    normal[r, col, 2] = nz
    return t_out, hit, normal
