"""numba shading of camera rays: procedural textures, sun and ambient light, sky, night, fog, thermal.

Textures are functions of the world hit point (bricks and windows on facades, foliage and bark noise, asphalt
with lane markings and parking slots, pavement, grass, car paint with windows and tyres), so a point looks the
same from every view: what multi-view reconstruction needs.
"""

import numpy as np
from numba import njit, prange

from super4dr_core.sim.world import GROUND, SKY

# material ids (world.MaterialId)
_GROUND, _BRICK, _CONCRETE, _FOLIAGE, _BARK, _METAL, _CAR, _PERSON = 0, 1, 2, 3, 4, 5, 6, 7


@njit(cache=True, inline="always")
def _hash(i, j, k):
    h = (i * 73856093) ^ (j * 19349663) ^ (k * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True, inline="always")
def _noise(x, y, z):
    """Value noise in [0, 1): trilinear blend of lattice hashes."""
    ix, iy, iz = int(np.floor(x)), int(np.floor(y)), int(np.floor(z))
    fx, fy, fz = x - ix, y - iy, z - iz
    fx, fy, fz = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy), fz * fz * (3 - 2 * fz)
    v = 0.0
    for dx in range(2):
        wx = fx if dx else 1 - fx
        for dy in range(2):
            wy = fy if dy else 1 - fy
            for dz in range(2):
                wz = fz if dz else 1 - fz
                v += wx * wy * wz * _hash(ix + dx, iy + dy, iz + dz)
    return v


@njit(cache=True, inline="always")
def _fbm(x, y, z):
    return 0.5 * _noise(x, y, z) + 0.3 * _noise(2.1 * x, 2.1 * y, 2.1 * z) + 0.2 * _noise(4.3 * x, 4.3 * y, 4.3 * z)


@njit(cache=True, inline="always")
def _frac(x):
    return x - np.floor(x)


@njit(cache=True)
def _ground(px, py, roads, lots, slot_w):
    """Colour of the ground at (px, py): asphalt with markings on roads and lots, pavement, grass."""
    best, s_along, half, which = 1e9, 0.0, 0.0, -1.0
    for i in range(roads.shape[0]):
        x0, y0, x1, y1 = roads[i, 0], roads[i, 1], roads[i, 2], roads[i, 3]
        ex, ey = x1 - x0, y1 - y0
        L2 = ex * ex + ey * ey
        a = ((px - x0) * ex + (py - y0) * ey) / L2
        a = min(max(a, 0.0), 1.0)
        qx, qy = x0 + a * ex - px, y0 + a * ey - py
        d2 = qx * qx + qy * qy
        if d2 < best:
            best = d2
            # signed offset (left positive) and arc length along the road
            cross = ex * (py - y0) - ey * (px - x0)
            half = roads[i, 4]
            s_along = roads[i, 5] + a * np.sqrt(L2)
            which = cross / np.sqrt(L2)
    grain = _fbm(px * 3.0, py * 3.0, 0.5)
    asphalt = 0.24 + 0.12 * grain
    d = abs(which)
    if best < 1e8 and d < half:
        v = asphalt
        k = np.round(d / 3.5)  # lane lines every 3.5 m: solid centre line, dashed others, solid edges
        if abs(d - 3.5 * k) < 0.08 and 3.5 * k < half - 0.5 and (k == 0 or _frac(s_along / 6.0) < 0.5):
            v = 0.85
        if abs(d - (half - 0.3)) < 0.08:
            v = 0.85
        return v, v, v
    for i in range(lots.shape[0]):
        if lots[i, 0] <= px <= lots[i, 2] and lots[i, 1] <= py <= lots[i, 3]:
            v = asphalt
            row = np.round((py - lots[i, 5]) / lots[i, 4])  # slot lines across each row of parking bays
            if _frac((px - lots[i, 0]) / slot_w) < 0.05 and abs(py - lots[i, 5] - row * lots[i, 4]) < lots[i, 6]:
                v = 0.8
            return v, v, v
    if best < 1e8 and d < half + 4.5:  # sidewalk tiles
        u, v = _frac(s_along / 0.6), _frac(d / 0.6)
        shade = 0.55 + 0.1 * _hash(int(s_along / 0.6), int(d / 0.6), 7) + 0.05 * grain
        if u < 0.06 or v < 0.06:
            shade -= 0.15
        return shade, shade * 0.98, shade * 0.94
    n = _fbm(px * 0.8, py * 0.8, 3.0)
    return 0.18 + 0.15 * n, 0.34 + 0.2 * n, 0.12 + 0.06 * grain


@njit(cache=True)
def _facade(mat, lx, ly, lz, nlx, nz, hz, cr, cg, cb):
    """Building/wall colour at local point (lx, ly, lz from the box centre, z measured from the ground)."""
    if nz > 0.5:  # roof
        v = 0.45 + 0.15 * _noise(lx, ly, 9.0)
        return v, v, v
    u = ly if abs(nlx) > 0.5 else lx
    z = lz + hz  # height above the box bottom
    tall = hz > 2.0
    if tall and z > 1.0 and z < 2 * hz - 0.8:
        if mat == _BRICK:
            in_win = abs(_frac(u / 3.0) - 0.5) < 0.22 and abs(_frac(z / 3.2) - 0.55) < 0.25
        else:
            in_win = abs(_frac(z / 3.2) - 0.55) < 0.2 and _frac(u / 1.5) > 0.08
        if in_win:
            k = 0.12 + 0.1 * _frac(z / 3.2) + 0.08 * _hash(int(np.floor(u / 3.0)), int(np.floor(z / 3.2)), 3)
            return k * 0.8, k * 0.9, k * 1.1
    if mat == _BRICK:
        row = np.floor(z / 0.3)
        col = np.floor(u / 0.75 + 0.5 * (row % 2))
        if _frac(z / 0.3) < 0.12 or _frac(u / 0.75 + 0.5 * (row % 2)) < 0.05:
            return 0.75, 0.73, 0.7
        k = 0.8 + 0.4 * _hash(int(col), int(row), 1)
        return cr * k, cg * k, cb * k
    k = 0.85 + 0.2 * _fbm(u * 1.5, z * 1.5, 2.0)
    if _frac(u / 2.5) < 0.02 or _frac(z / 3.2) < 0.02:
        k *= 0.75
    return cr * k, cg * k, cb * k


@njit(cache=True)
def _albedo(hz, px, py, pz, nx, ny, nz, mat, cx, cy, cz, c, s, cr, cg, cb):
    """Colour of a primitive's surface (hz: its half height) at world point p with world normal n."""
    dx, dy = px - cx, py - cy
    lx, ly, lz = c * dx + s * dy, -s * dx + c * dy, pz - cz
    if mat == _BRICK or mat == _CONCRETE:
        nlx = c * nx + s * ny
        return _facade(mat, lx, ly, lz, nlx, nz, hz, cr, cg, cb)
    if mat == _FOLIAGE:
        n = _fbm(px * 2.5, py * 2.5, pz * 2.5)
        k = 0.55 + 0.9 * n * n
        return cr * k, cg * k * (0.9 + 0.2 * _noise(px, py, pz)), cb * k
    if mat == _BARK:
        k = 0.7 + 0.5 * _noise(np.arctan2(ly, lx) * 4.0, pz * 1.5, 1.0)
        return cr * k, cg * k, cb * k
    if mat == _CAR:
        z = lz + hz
        if hz < 0.35 and z > 0.12:  # cabin: windows
            return 0.08, 0.1, 0.13
        if z < 0.3:  # tyres / bumper
            return 0.05, 0.05, 0.05
        k = 0.9 + 0.1 * _noise(px * 4, py * 4, pz * 4)
        return cr * k, cg * k, cb * k
    if mat == _PERSON:
        if lz + hz > 1.5:
            return 0.75, 0.58, 0.47
        return cr, cg, cb
    k = 0.9 + 0.15 * _noise(px * 3, py * 3, pz * 3)
    return cr * k, cg * k, cb * k


@njit(cache=True)
def _sky(dx, dy, dz, night):
    if night:
        return 0.02, 0.025, 0.05
    e = max(dz, 0.0)
    r, g, b = 0.78 - 0.4 * e, 0.85 - 0.3 * e, 0.95 - 0.1 * e
    if dz > 0.02:
        k = 1.0 / dz
        cloud = _fbm(dx * k * 0.8, dy * k * 0.8, 0.0)
        w = min(max((cloud - 0.45) * 3.0, 0.0), 1.0) * min(dz * 8.0, 1.0)
        r, g, b = r + (0.95 - r) * w, g + (0.95 - g) * w, b + (0.97 - b) * w
    return r, g, b


@njit(cache=True, parallel=True)
def shade(t, hit, normal, point, dirs, forward, center, cos_yaw, sin_yaw, half, material, color, temps,
          roads, lots, slot_w, sun, night, fog_m, thermal):
    """RGB (H, W, 3) in [0, 1], or one thermal channel in K (H, W, 1), of a cast."""
    H, W = t.shape
    out = np.zeros((H, W, 1 if thermal else 3))
    fog_r, fog_g, fog_b = (0.06, 0.06, 0.07) if night else (0.72, 0.74, 0.76)
    for r in prange(H):
        for col in range(W):
            p = hit[r, col]
            dx, dy, dz = dirs[r, col, 0], dirs[r, col, 1], dirs[r, col, 2]
            tt = t[r, col]
            if thermal:
                if p == SKY:
                    out[r, col, 0] = 255.0 - 8.0 * max(dz, 0.0)
                    continue
                px, py, pz = point[r, col, 0], point[r, col, 1], point[r, col, 2]
                if p == GROUND:
                    temp = temps[0] + 4.0 * _fbm(px * 0.5, py * 0.5, 0.0)
                else:
                    temp = temps[material[p]] + 3.0 * _fbm(px * 1.5, py * 1.5, pz * 1.5)
                    if material[p] == _CAR and pz < 0.6:
                        temp += 12.0  # engine and tyres
                if fog_m > 0:
                    a = np.exp(-tt / (4.0 * fog_m))  # long-wave infrared sees through fog much farther
                    temp = temp * a + 280.0 * (1 - a)
                out[r, col, 0] = temp
                continue
            if p == SKY:
                sr, sg, sb = _sky(dx, dy, dz, night)
                if fog_m > 0:
                    sr, sg, sb = fog_r, fog_g, fog_b
                out[r, col, 0], out[r, col, 1], out[r, col, 2] = sr, sg, sb
                continue
            px, py, pz = point[r, col, 0], point[r, col, 1], point[r, col, 2]
            nx, ny, nz = normal[r, col, 0], normal[r, col, 1], normal[r, col, 2]
            if p == GROUND:
                ar, ag, ab = _ground(px, py, roads, lots, slot_w)
            else:
                ar, ag, ab = _albedo(half[p, 2], px, py, pz, nx, ny, nz, material[p], center[p, 0], center[p, 1],
                                     center[p, 2], cos_yaw[p], sin_yaw[p], color[p, 0], color[p, 1], color[p, 2])
            if night:  # headlights from the platform, falling off with distance
                cos_a = dx * forward[0] + dy * forward[1] + dz * forward[2]
                beam = max(cos_a, 0.0) ** 12
                light = 0.02 + 9.0 * beam * max(-(nx * dx + ny * dy + nz * dz), 0.0) / (1.0 + tt * tt * 0.08)
            else:
                lam = max(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
                light = 0.35 + 0.1 * nz + 0.65 * lam
            cr, cg, cb = ar * light, ag * light, ab * light
            if fog_m > 0:
                a = np.exp(-tt / fog_m)
                cr, cg, cb = cr * a + fog_r * (1 - a), cg * a + fog_g * (1 - a), cb * a + fog_b * (1 - a)
            out[r, col, 0], out[r, col, 1], out[r, col, 2] = cr, cg, cb
    return out
