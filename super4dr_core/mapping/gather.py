"""Keyframe gathering while odometry runs: poses, radar scans and images in (any order), a spool out.

Scans and images wait until the odometry covers their stamp; then each is posed by interpolating the two poses
around it (T_odom_base), placed through the extrinsics (T_base_radar, T_radar_camera) and spooled: every scan's
points go to the world map, and an image becomes a keyframe when the `KeyframeSelector` says so. Items whose
stamp falls in a gap of the odometry longer than `max_pose_gap_s`, or before it started, are dropped (counted).
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from super4dr_core.geometry import interpolate_pose
from super4dr_core.mapping.config import GatherConfig
from super4dr_core.mapping.render import Camera
from super4dr_core.mapping.spool import KeyframeSelector, KeyframeSpool

__all__ = ["GatherConfig", "GatherStats", "KeyframeGatherer"]


@dataclass
class GatherStats:
    keyframes: int = 0
    scans: int = 0
    images_seen: int = 0
    dropped: int = 0


class KeyframeGatherer:
    """`add_pose`, `add_scan`, `add_image` as messages arrive; everything posed is written to `spool` at once."""

    def __init__(self, spool: KeyframeSpool, config: GatherConfig, T_base_radar: np.ndarray,
                 T_radar_camera: np.ndarray) -> None:
        config.validate()
        self.spool = spool
        self.config = config
        self.T_base_radar = np.asarray(T_base_radar, np.float64)
        self.T_base_camera = self.T_base_radar @ np.asarray(T_radar_camera, np.float64)
        self.selector = KeyframeSelector(config.min_distance_m, config.min_angle_deg, config.max_interval_s)
        last = spool.last_keyframe()
        if last is not None:
            self.selector.resume(*last)
        self.stats = GatherStats(keyframes=len(spool), scans=spool.scans)
        self._poses: deque[tuple[int, np.ndarray]] = deque()
        self._scans: deque[tuple[int, np.ndarray]] = deque()
        self._images: deque[tuple[int, np.ndarray, np.ndarray, int, int]] = deque()
        self._camera: tuple[np.ndarray, int, int] | None = None  # K, width, height (`set_camera`)
        self._waiting: tuple[int, np.ndarray] | None = None  # the last image before the intrinsics

    def set_camera(self, K: np.ndarray, width: int, height: int) -> bool:
        """The camera's intrinsics (from its first camera_info; later calls change nothing). The last image that
        came before them (a driver may send the pair in either order) is added now; False: it was dropped, its
        size is not the camera's."""
        if self._camera is not None:
            return True
        self._camera = (np.asarray(K, np.float64), int(width), int(height))
        waiting, self._waiting = self._waiting, None
        return waiting is None or self.add_camera_image(*waiting)

    def add_camera_image(self, stamp_ns: int, image: np.ndarray) -> bool:
        """An image of the camera of `set_camera` (before it: the last such image waits for it). False: dropped,
        its size is not the camera's."""
        if self._camera is None:
            self._waiting = (int(stamp_ns), image)
            return True
        K, width, height = self._camera
        if image.shape[:2] != (height, width):
            return False
        self.add_image(stamp_ns, image, K, width, height)
        return True

    def add_pose(self, stamp_ns: int, T_odom_base: np.ndarray) -> None:
        if self._poses and stamp_ns < self._poses[-1][0]:  # time went backwards (a looped bag): start over
            self._poses.clear()
        self._poses.append((int(stamp_ns), np.asarray(T_odom_base, np.float64)))
        horizon = stamp_ns - int(self.config.buffer_s * 1e9)
        while len(self._poses) > 2 and self._poses[1][0] < horizon:
            self._poses.popleft()
        self._flush()

    def add_scan(self, stamp_ns: int, xyz_radar: np.ndarray) -> None:
        xyz = np.asarray(xyz_radar, np.float64).reshape(-1, 3)
        r = np.linalg.norm(xyz, axis=1)
        keep = (r >= self.config.min_range_m) & (r <= self.config.max_range_m) & np.isfinite(r)
        self._scans.append((int(stamp_ns), xyz[keep]))
        self._flush()

    def add_image(self, stamp_ns: int, image: np.ndarray, K: np.ndarray, width: int, height: int) -> None:
        self.stats.images_seen += 1
        self._images.append((int(stamp_ns), image, np.asarray(K, np.float64), int(width), int(height)))
        self._flush()

    def pose_at(self, stamp_ns: int) -> np.ndarray | None | bool:
        """T_odom_base at `stamp_ns`; None while the odometry has not reached it yet, False if it never will."""
        if not self._poses or stamp_ns > self._poses[-1][0]:
            return None
        j = bisect.bisect_left(self._poses, stamp_ns, key=lambda p: p[0])
        if j == 0:
            return self._poses[0][1].copy() if self._poses[0][0] == stamp_ns else False
        (s0, T0), (s1, T1) = self._poses[j - 1], self._poses[j]
        if (s1 - s0) * 1e-9 > self.config.max_pose_gap_s:
            return False
        return interpolate_pose(T0, T1, (stamp_ns - s0) / (s1 - s0)) if s1 > s0 else T1.copy()

    def _flush(self) -> None:
        horizon = int(self.config.buffer_s * 1e9)
        for queue, handle in ((self._scans, self._place_scan), (self._images, self._place_image)):
            while queue and queue[-1][0] - queue[0][0] > horizon:  # odometry stalled: waiting items are bounded
                queue.popleft()
                self.stats.dropped += 1
            while queue:
                T = self.pose_at(queue[0][0])
                if T is None:
                    break
                item = queue.popleft()
                if T is False:
                    self.stats.dropped += 1
                    continue
                handle(item, T)

    def _place_scan(self, item: tuple, T_odom_base: np.ndarray) -> None:
        _, xyz = item
        T = T_odom_base @ self.T_base_radar
        self.spool.add_points(xyz @ T[:3, :3].T + T[:3, 3])
        self.stats.scans += 1

    def _place_image(self, item: tuple, T_odom_base: np.ndarray) -> None:
        stamp, image, K, w, h = item
        T_world_camera = T_odom_base @ self.T_base_camera
        if self.selector.accept(stamp, T_world_camera):
            self.spool.add_keyframe(image, Camera.from_pose(K, T_world_camera, w, h), stamp)
            self.stats.keyframes += 1
