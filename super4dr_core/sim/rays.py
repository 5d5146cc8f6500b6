"""Ray grids of the simulated sensors (pinhole, spherical) and casting them into the world."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from super4dr_core.sim.world import Primitives

__all__ = ["Hits", "PinholeGrid", "SphericalGrid", "cast"]


@dataclass
class PinholeGrid:
    """One ray per pixel centre of a pinhole camera (optical frame: x right, y down, z forward)."""

    K: np.ndarray
    width: int
    height: int

    def directions(self) -> np.ndarray:
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u)], -1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def rects(self, corners_sensor: np.ndarray) -> np.ndarray:
        """(P, 4) row0, row1, col0, col1 of the pixels each box (8 corners, sensor frame) can cover."""
        z = corners_sensor[..., 2]
        near = 1e-3
        zc = np.maximum(z, near)
        u = self.K[0, 0] * corners_sensor[..., 0] / zc + self.K[0, 2]
        v = self.K[1, 1] * corners_sensor[..., 1] / zc + self.K[1, 2]
        rects = np.stack([np.floor(v.min(1)) - 1, np.ceil(v.max(1)) + 1, np.floor(u.min(1)) - 1,
                          np.ceil(u.max(1)) + 1], 1)
        straddle = (z <= near).any(1)
        rects[straddle] = [0, self.height, 0, self.width]
        rects[(z <= near).all(1)] = 0  # behind the camera
        return _clip(rects, self.height, self.width)


@dataclass
class SphericalGrid:
    """Rays on an azimuth x elevation grid (sensor frame x forward, y left, z up); rows = elevation."""

    azimuth_rad: np.ndarray  # (W,) increasing, evenly spaced
    elevation_rad: np.ndarray  # (H,) increasing, evenly spaced

    @staticmethod
    def from_fov(az_fov_deg: float, az_res_deg: float, el_min_deg: float, el_max_deg: float,
                 el_res_deg: float) -> SphericalGrid:
        n_az = max(2, int(round(az_fov_deg / az_res_deg)))
        if az_fov_deg >= 360.0:
            az = -np.pi + np.arange(n_az) * (2 * np.pi / n_az)
        else:
            az = np.radians(np.linspace(-az_fov_deg / 2, az_fov_deg / 2, n_az))
        n_el = max(2, int(round((el_max_deg - el_min_deg) / el_res_deg)) + 1)
        return SphericalGrid(az, np.radians(np.linspace(el_min_deg, el_max_deg, n_el)))

    def directions(self) -> np.ndarray:
        az, el = np.meshgrid(self.azimuth_rad, self.elevation_rad)
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)

    def rects(self, corners_sensor: np.ndarray) -> np.ndarray:
        x, y, z = corners_sensor[..., 0], corners_sensor[..., 1], corners_sensor[..., 2]
        az = np.arctan2(y, x)
        el = np.arctan2(z, np.hypot(x, y))
        a0, da = self.azimuth_rad[0], self.azimuth_rad[1] - self.azimuth_rad[0]
        e0, de = self.elevation_rad[0], self.elevation_rad[1] - self.elevation_rad[0]
        rects = np.stack([np.floor((el.min(1) - e0) / de) - 1, np.ceil((el.max(1) - e0) / de) + 2,
                          np.floor((az.min(1) - a0) / da) - 1, np.ceil((az.max(1) - a0) / da) + 2], 1)
        H, W = len(self.elevation_rad), len(self.azimuth_rad)
        # boxes around the sensor's vertical axis or across the +-pi seam: every column (and row)
        wraps = (az.max(1) - az.min(1)) > np.pi
        rects[wraps, 2:] = [0, W]
        lo = corners_sensor.min(1)
        hi = corners_sensor.max(1)
        around = (lo[:, 0] <= 0) & (hi[:, 0] >= 0) & (lo[:, 1] <= 0) & (hi[:, 1] >= 0)
        rects[around] = [0, H, 0, W]
        return _clip(rects, H, W)


def _clip(rects: np.ndarray, H: int, W: int) -> np.ndarray:
    r = rects.copy()
    r[:, 0:2] = np.clip(r[:, 0:2], 0, H)
    r[:, 2:4] = np.clip(r[:, 2:4], 0, W)
    return r.astype(np.int64)


@dataclass
class Hits:
    """Per ray: distance t (t_max where nothing), index into the primitives (GROUND, SKY), world normal/point."""

    t: np.ndarray  # (H, W)
    index: np.ndarray  # (H, W) int32
    normal: np.ndarray  # (H, W, 3)
    point: np.ndarray  # (H, W, 3)
    direction: np.ndarray  # (H, W, 3) world ray directions


def cast(T_world_sensor: np.ndarray, grid: PinholeGrid | SphericalGrid, prims: Primitives, t_max: float, *,
         dirs_sensor: np.ndarray | None = None, ground: bool = True) -> Hits:
    """Cast the grid's rays from the sensor pose into `prims` (+ the ground plane when `ground`)."""
    from super4dr_core.sim import _raycast  # deferred: numba kernels (compiled or loaded from the cache on first use)

    R, o = T_world_sensor[:3, :3], T_world_sensor[:3, 3]
    d_sensor = grid.directions() if dirs_sensor is None else dirs_sensor
    d_world = np.ascontiguousarray(d_sensor @ R.T)
    keep = np.linalg.norm(prims.center - o, axis=1) - np.linalg.norm(prims.half, axis=1) < t_max
    sub = prims.select(keep)
    idx = np.flatnonzero(keep)
    corners = (sub.corners() - o) @ R  # into the sensor frame
    rects = grid.rects(corners) if len(sub) else np.zeros((0, 4), np.int64)
    covered = (rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])
    sub, idx, rects = sub.select(covered), idx[covered], np.ascontiguousarray(rects[covered])
    t, hit, normal = _raycast.cast(np.ascontiguousarray(o, dtype=np.float64), d_world, rects, sub.kind,
                                   np.ascontiguousarray(sub.center), np.cos(sub.yaw), np.sin(sub.yaw),
                                   np.ascontiguousarray(sub.half), float(t_max), ground)
    index = np.where(hit >= 0, idx[np.maximum(hit, 0)] if len(idx) else hit, hit).astype(np.int32)
    return Hits(t, index, normal, o + t[..., None] * d_world, d_world)
