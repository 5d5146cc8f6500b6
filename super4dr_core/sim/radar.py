"""The 4D radar model: detections drawn from a ray cast by incidence angle, material and range; noise in range,
azimuth and elevation; multipath ghosts and clutter; radial velocity from ego and object motion; RCS."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from super4dr_core.sim.config import RadarConfig
from super4dr_core.sim.rays import SphericalGrid, cast
from super4dr_core.sim.world import BOX, GROUND, MATERIALS, SKY, MaterialId, Primitives
from super4dr_core.types import RadarScan

__all__ = ["PointKind", "RadarLabels", "RadarModel", "SimRadarScan", "scatterer_gain"]


class PointKind:
    STATIC, MOVING, GHOST, CLUTTER = 0, 1, 2, 3


@dataclass
class RadarLabels:
    """Ground truth per detection: kind (PointKind), object id (0 ground, -1 clutter), material, and the
    noise-free position (radar frame; for ghosts the apparent position)."""

    kind: np.ndarray
    object_id: np.ndarray
    material: np.ndarray
    true_xyz: np.ndarray

    @property
    def is_ground(self) -> np.ndarray:
        return (self.object_id == 0) & (self.kind <= PointKind.MOVING)


@dataclass
class SimRadarScan:
    scan: RadarScan
    labels: RadarLabels
    rays_on_ground: float  # fraction of the scan's rays that hit the ground (what a LiDAR would see)


_REFLECT = np.array([MATERIALS[m].reflectivity for m in MaterialId])
_RCS = np.array([MATERIALS[m].rcs_dbsm for m in MaterialId])


def _cell_hash(cells: np.ndarray, salt: np.ndarray) -> np.ndarray:
    """Deterministic uniform [0, 1) per integer cell (N, 3) and salt (N,)."""
    h = (cells[:, 0].astype(np.uint64) * np.uint64(73856093)) ^ (cells[:, 1].astype(np.uint64) * np.uint64(19349663))
    h ^= cells[:, 2].astype(np.uint64) * np.uint64(83492791) ^ (salt.astype(np.uint64) * np.uint64(2654435761))
    h ^= h >> np.uint64(29)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(32)
    return (h & np.uint64(0xFFFFFF)).astype(np.float64) / float(0xFFFFFF + 1)


def scatterer_gain(points: np.ndarray, index: np.ndarray, prims: Primitives, cell_m: float) -> np.ndarray:
    """Radar returns come from persistent scattering centres, not from anywhere on a surface: a fixed random
    strength per world cell (the same spots light up scan after scan: blocky clusters), stronger at dihedral
    corners (walls meeting the ground, vertical box edges)."""
    obj = np.where(index >= 0, prims.object_id[np.maximum(index, 0)], 0)
    u = _cell_hash(np.floor(points / cell_m).astype(np.int64), obj)
    gain = 0.05 + 4.0 * u**4
    box = (index >= 0) & (prims.kind[np.maximum(index, 0)] == BOX)
    if np.any(box):
        i = index[box]
        d = points[box] - prims.center[i]
        c, s = np.cos(prims.yaw[i]), np.sin(prims.yaw[i])
        lx, ly = np.abs(c * d[:, 0] + s * d[:, 1]), np.abs(-s * d[:, 0] + c * d[:, 1])
        edge = (prims.half[i, 0] - lx < 0.4) & (prims.half[i, 1] - ly < 0.4)
        base = points[box, 2] < 0.4
        gain[box] *= np.where(edge, 4.0, 1.0) * np.where(base, 3.0, 1.0)
    return gain


class RadarModel:
    def __init__(self, config: RadarConfig) -> None:
        config.validate()
        self.config = config
        c = config
        az_res, el_res = c.azimuth_res_deg, c.elevation_res_deg
        n_rays = (c.azimuth_fov_deg / az_res) * ((c.elevation_max_deg - c.elevation_min_deg) / el_res)
        if n_rays < 6 * c.points_per_scan:  # denser radars need a finer ray grid to draw from
            k = np.sqrt(6 * c.points_per_scan / n_rays)
            az_res, el_res = az_res / k, el_res / k
        self.grid = SphericalGrid.from_fov(c.azimuth_fov_deg, az_res, c.elevation_min_deg, c.elevation_max_deg,
                                           el_res)
        self._dirs = self.grid.directions()

    def scan(self, stamp_ns: int, frame_id: str, T_world_radar: np.ndarray, v_radar_world: np.ndarray,
             prims: Primitives, rng: np.random.Generator) -> SimRadarScan:
        """One scan at pose T_world_radar moving at v_radar_world among `prims` (their velocities included)."""
        c = self.config
        hits = cast(T_world_radar, self.grid, prims, c.max_range_m, dirs_sensor=self._dirs)
        idx, t = hits.index.ravel(), hits.t.ravel()
        valid = (idx != SKY) & (t >= c.min_range_m) & (t < c.max_range_m)
        ground_rays = float(np.mean(idx == GROUND))
        material = np.where(idx == GROUND, int(MaterialId.GROUND), prims.material[np.maximum(idx, 0)])
        cos_inc = np.abs(np.einsum("ij,ij->i", hits.normal.reshape(-1, 3), hits.direction.reshape(-1, 3)))
        refl = np.where(idx == GROUND, c.ground_reflectivity, _REFLECT[material])
        # near objects cover many rays: weight by range up to the falloff range, then 1 / r falloff
        q = t / c.range_falloff_m
        weight = refl * (cos_inc**2 + 0.02) * 2.0 * q / (1.0 + q * q)
        weight *= scatterer_gain(hits.point.reshape(-1, 3), idx, prims, c.scatterer_cell_m)
        weight[~valid] = 0.0

        n_total = rng.poisson(c.points_per_scan)
        n_ghost = rng.binomial(n_total, c.ghost_fraction)
        n_clutter = rng.binomial(n_total, c.clutter_fraction)
        n_real = min(n_total - n_ghost - n_clutter, int(np.count_nonzero(weight)))
        # weighted sampling without replacement (Gumbel top-k)
        keys = np.where(weight > 0, np.log(np.maximum(weight, 1e-300)) - np.log(-np.log(rng.random(weight.size))),
                        -np.inf)
        pick = np.argpartition(-keys, n_real)[:n_real] if n_real < keys.size else np.arange(keys.size)
        pick = pick[np.isfinite(keys[pick])]

        R, o = T_world_radar[:3, :3], T_world_radar[:3, 3]
        p_world = hits.point.reshape(-1, 3)[pick]
        obj_vel = np.where((idx[pick] >= 0)[:, None], prims.velocity[np.maximum(idx[pick], 0)], 0.0)
        true_xyz = (p_world - o) @ R
        u = true_xyz / np.linalg.norm(true_xyz, axis=1, keepdims=True)
        rrv = np.einsum("ij,ij->i", u, (obj_vel - v_radar_world) @ R)
        rcs = _RCS[material[pick]] + 10 * np.log10(cos_inc[pick] + 0.05)
        oid = np.where(idx[pick] == GROUND, 0, prims.object_id[np.maximum(idx[pick], 0)])
        moving = np.linalg.norm(obj_vel, axis=1) > 1e-6
        kind = np.where(moving, PointKind.MOVING, PointKind.STATIC)
        parts = [(true_xyz, rrv, rcs, kind, oid, material[pick])]

        # multipath ghosts from non-ground detections: mirrored in the road, or a longer path on the same bearing
        src = np.flatnonzero(oid != 0)
        if n_ghost and src.size:
            s = rng.choice(src, n_ghost)
            mirror = rng.random(n_ghost) < 0.5
            p_src = p_world[s]
            g_world = np.where(mirror[:, None], p_src * [1.0, 1.0, -1.0], p_src)
            g_xyz = (g_world - o) @ R
            extra = np.where(mirror, 0.0, rng.uniform(2.0, 12.0, n_ghost))
            r_g = np.linalg.norm(g_xyz, axis=1, keepdims=True)
            g_xyz = g_xyz * (r_g + extra[:, None]) / r_g
            v_src = np.where(mirror[:, None], obj_vel[s] * [1.0, 1.0, -1.0], obj_vel[s])
            g_rrv = np.einsum("ij,ij->i", g_xyz / np.linalg.norm(g_xyz, axis=1, keepdims=True),
                              (v_src - v_radar_world) @ R)
            parts.append((g_xyz, g_rrv, rcs[s] - rng.uniform(3.0, 10.0, n_ghost), np.full(n_ghost, PointKind.GHOST),
                          oid[s], material[pick][s]))
        if n_clutter:
            r = rng.uniform(c.min_range_m, c.max_range_m, n_clutter)
            az = np.radians(rng.uniform(-c.azimuth_fov_deg / 2, c.azimuth_fov_deg / 2, n_clutter))
            el = np.radians(rng.uniform(c.elevation_min_deg, c.elevation_max_deg, n_clutter))
            xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1)
            parts.append((xyz, rng.uniform(-15.0, 15.0, n_clutter), rng.normal(-15.0, 3.0, n_clutter),
                          np.full(n_clutter, PointKind.CLUTTER), np.full(n_clutter, -1), np.full(n_clutter, -1)))
        xyz, rrv, rcs, kind, oid, mat = (np.concatenate(col) for col in zip(*parts))
        # keep what lies in the field of view (mirror ghosts may fall below it), then shuffle
        az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
        el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
        rng_m = np.linalg.norm(xyz, axis=1)
        inside = ((np.abs(az) <= c.azimuth_fov_deg / 2) & (el >= c.elevation_min_deg) & (el <= c.elevation_max_deg)
                  & (rng_m <= c.max_range_m))
        order = rng.permutation(np.flatnonzero(inside))
        xyz, rrv, rcs, kind, oid, mat, rng_m = (a[order] for a in (xyz, rrv, rcs, kind, oid, mat, rng_m))
        noisy = self._measure(xyz, rng_m, rng)
        n = len(order)
        scan = RadarScan(stamp_ns=stamp_ns, frame_id=frame_id, xyz=noisy,
                         rrv=rrv + rng.normal(0.0, c.rrv_noise_mps, n), rcs=rcs + rng.normal(0.0, c.rcs_noise_db, n))
        labels = RadarLabels(kind.astype(np.int8), oid.astype(np.int32), mat.astype(np.int8), xyz)
        return SimRadarScan(scan, labels, ground_rays)

    def _measure(self, xyz: np.ndarray, r: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noise in range, azimuth and elevation (the radar measures in spherical coordinates)."""
        c = self.config
        n = len(r)
        az = np.arctan2(xyz[:, 1], xyz[:, 0]) + np.radians(rng.normal(0.0, c.azimuth_noise_deg, n))
        el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])) + np.radians(
            rng.normal(0.0, c.elevation_noise_deg, n))
        rr = np.maximum(r + rng.normal(0.0, c.range_noise_m, n), 0.1)
        return np.stack([rr * np.cos(el) * np.cos(az), rr * np.cos(el) * np.sin(az), rr * np.sin(el)], 1)
