"""Keyframe gathering while odometry runs: poses, radar scans and images in (any order), a spool out.

Scans and images wait until the odometry covers their stamp; then each is posed by interpolating the two poses
around it (T_odom_base), placed through the extrinsics (T_base_radar, T_radar_camera) and spooled: every scan's
points go to the world map, and an image becomes a keyframe when the `KeyframeSelector` says so. Items whose
stamp falls in a gap of the odometry longer than `max_pose_gap_s`, or before it started, are dropped (counted).
An image's pose is smoothed (`smooth_window_s`): it waits until the odometry is half the window past it, then its
yaw and position are those of a quadratic fitted to the odometry's over the window (a fixed-lag Savitzky-Golay
filter; roll and pitch stay interpolated). The selector still decides on the interpolated pose, so smoothing moves
the keyframes, never changes which images they are. `finish` places what still waits with the poses there are.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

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
    poses: int = 0  # odometry poses received
    dropped: int = 0  # images and scans without a pose (before the first, in a gap, past a stall)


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
        self._half_ns = int(config.smooth_window_s * 0.5e9)  # an image waits this long past its stamp
        self._finishing = False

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
        self.stats.poses += 1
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

    def camera_pose_at(self, stamp_ns: int) -> tuple[np.ndarray, np.ndarray] | None | bool:
        """T_odom_base for an image at `stamp_ns`: `pose_at`'s and the same smoothed over `smooth_window_s`; None
        while the odometry has not reached half the window past it (unless finishing), False if it never will."""
        T = self.pose_at(stamp_ns)
        if T is None or T is False:
            return T
        if self._half_ns == 0:
            return T, T
        if self._poses[-1][0] < stamp_ns + self._half_ns and not self._finishing:
            return None
        return T, smoothed_pose(self._poses, stamp_ns, T, self._half_ns, int(self.config.max_pose_gap_s * 1e9))

    def finish(self) -> None:
        """The end of the input (a job starts, the bag ends): images waiting for the odometry to pass them by half
        the smoothing window are placed with the poses there are."""
        self._finishing = True
        try:
            self._flush()
        finally:
            self._finishing = False

    def _flush(self) -> None:
        horizon = int(self.config.buffer_s * 1e9)
        for queue, handle, pose in ((self._scans, self._place_scan, self.pose_at),
                                    (self._images, self._place_image, self.camera_pose_at)):
            while queue and queue[-1][0] - queue[0][0] > horizon:  # odometry stalled: waiting items are bounded
                queue.popleft()
                self.stats.dropped += 1
            while queue:
                T = pose(queue[0][0])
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

    def _place_image(self, item: tuple, poses: tuple[np.ndarray, np.ndarray]) -> None:
        stamp, image, K, w, h = item
        T_odom_base, T_smoothed = poses
        if self.selector.accept(stamp, T_odom_base @ self.T_base_camera):
            self.spool.add_keyframe(image, Camera.from_pose(K, T_smoothed @ self.T_base_camera, w, h), stamp)
            self.stats.keyframes += 1


def smoothed_pose(poses, stamp_ns: int, T_interp: np.ndarray, half_ns: int, max_gap_ns: int) -> np.ndarray:
    """`T_interp` (the pose at `stamp_ns`) with its yaw and position replaced by a quadratic's, fitted by least
    squares to the `poses` ((stamp_ns, T) in time order) within `half_ns` of the stamp and joined to it by no gap
    over `max_gap_ns`, evaluated at the stamp. Fewer than four such poses: `T_interp` unchanged."""
    stamps = np.fromiter((p[0] for p in poses), np.int64, len(poses))
    lo = int(np.searchsorted(stamps, stamp_ns - half_ns, "left"))
    hi = int(np.searchsorted(stamps, stamp_ns + half_ns, "right"))
    j = int(np.searchsorted(stamps, stamp_ns))  # the first pose at or after the stamp (j - 1, j: no gap, `pose_at`)
    gaps = np.flatnonzero(np.diff(stamps[lo:hi]) > max_gap_ns) + lo  # a gap between i and i + 1
    before, after = gaps[gaps < j - 1], gaps[gaps >= j - 1]
    if before.size:
        lo = int(before[-1]) + 1
    if after.size:
        hi = int(after[0]) + 1
    if hi - lo < 4:
        return T_interp
    Ts = np.stack([poses[i][1] for i in range(lo, hi)])
    tau = (stamps[lo:hi] - stamp_ns) * 1e-9
    yaw0, pitch, roll = Rotation.from_matrix(T_interp[:3, :3]).as_euler("ZYX")
    dyaw = Rotation.from_matrix(Ts[:, :3, :3]).as_euler("ZYX")[:, 0] - yaw0
    dyaw = (dyaw + np.pi) % (2 * np.pi) - np.pi  # about the stamp's yaw: no wrap inside the window
    fit = np.polynomial.polynomial.polyfit(tau, np.column_stack([dyaw, Ts[:, :3, 3]]), 2)[0]  # the value at tau 0
    out = T_interp.copy()
    out[:3, :3] = Rotation.from_euler("ZYX", [yaw0 + fit[0], pitch, roll]).as_matrix()
    out[:3, 3] = fit[1:]
    return out
