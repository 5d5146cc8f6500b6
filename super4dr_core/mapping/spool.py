"""Keyframe spool: the map optimizer's inputs written to disk as they arrive, so a crash or restart loses none.

Layout of a spool folder::

    spool.json                      version, frame of the poses
    keyframes/kf_000000.png         the image (8-bit RGB or mono)
    keyframes/kf_000000.json        stamp_ns, K, width, height, T_world_camera (written last: its presence commits)
    radar/scan_000000.npy           (N, 3) float32 radar points of one scan in the world frame

Every file is written under a temporary name and renamed into place, so a reader (or a node restarted after a
crash) never sees half a keyframe. With `max_bytes`, the spool stays under that size: the oldest radar scans are
deleted first, then (only if keyframes alone exceed it) the oldest keyframes, json before image. Files are not
fsynced (one per scan would throttle a fast replay): a power cut may lose the last seconds. Nothing is created
on disk before the first keyframe or scan. `KeyframeSelector` decides which images become keyframes (distance,
angle or time since the last).
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from super4dr_core.errors import Super4DRError
from super4dr_core.io.ply import read_reference_map
from super4dr_core.mapping.gaussians import Keyframe, MappingInput
from super4dr_core.mapping.render import Camera
from super4dr_core.voxel_map import VoxelMap

__all__ = ["KeyframeSelector", "KeyframeSpool", "SpoolError"]

SPOOL_VERSION = 1


class SpoolError(Super4DRError):
    """A spool folder that cannot be read or written."""


@dataclass
class KeyframeSelector:
    """An image becomes a keyframe when the camera moved `min_distance_m`, turned `min_angle_deg` or
    `max_interval_s` passed since the last keyframe (0 disables a criterion, all three 0: every image; the first
    image always counts)."""

    min_distance_m: float = 1.0
    min_angle_deg: float = 10.0
    max_interval_s: float = 5.0
    _last: tuple[int, np.ndarray] | None = None

    def accept(self, stamp_ns: int, T_world_camera: np.ndarray) -> bool:
        if self._last is None or not (self.min_distance_m or self.min_angle_deg or self.max_interval_s):
            self._last = (stamp_ns, T_world_camera)
            return True
        s0, T0 = self._last
        dist = float(np.linalg.norm(T_world_camera[:3, 3] - T0[:3, 3]))
        cos = (np.trace(T0[:3, :3].T @ T_world_camera[:3, :3]) - 1.0) / 2.0
        angle = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        dt = (stamp_ns - s0) * 1e-9
        ok = ((self.min_distance_m > 0 and dist >= self.min_distance_m)
              or (self.min_angle_deg > 0 and angle >= self.min_angle_deg)
              or (self.max_interval_s > 0 and dt >= self.max_interval_s))
        if ok:
            self._last = (stamp_ns, T_world_camera)
        return ok

    def resume(self, stamp_ns: int, T_world_camera: np.ndarray) -> None:
        """Continue from a keyframe already in a spool."""
        self._last = (stamp_ns, T_world_camera)


def thin_evenly(items: list, n: int) -> list:
    """At most `n` of `items`, evenly spread over them, first and last included (0: all)."""
    if not n or len(items) <= n:
        return list(items)
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)  # atomic: a killed process leaves the old state or the new file, never half of it


class KeyframeSpool:
    """Append keyframes and radar points to a folder; read them back as keyframes and a radar map.

    Opening an existing spool resumes it: new keyframes and scans continue its numbering."""

    def __init__(self, path: str | Path, *, frame_id: str = "odom", max_bytes: int = 0) -> None:
        self.path = Path(path)
        self.max_bytes = int(max_bytes)  # 0: unbounded; see `_enforce_bound`
        self.dropped_scans = 0
        self.dropped_keyframes = 0
        self.kf_dir = self.path / "keyframes"
        self.radar_dir = self.path / "radar"
        meta = self.path / "spool.json"
        self.frame_id = frame_id
        try:
            if meta.exists():  # resumed; a new spool's folders are created by its first write (`_create`)
                info = json.loads(meta.read_text())
                if info.get("version") != SPOOL_VERSION:
                    raise SpoolError(f"{self.path}: spool version {info.get('version')}, expected {SPOOL_VERSION}")
                self.frame_id = str(info.get("frame_id", frame_id))
        except (OSError, ValueError) as err:
            raise SpoolError(f"cannot open the spool {self.path}: {err}") from err
        self._n_kf = self._next_index(self.kf_dir, "kf_", ".json")
        self._n_scan = self._next_index(self.radar_dir, "scan_", ".npy")
        scans = [int(p.name[5:-4]) for p in self.radar_dir.glob("scan_*.npy")]
        self._oldest_scan = min(scans, default=self._n_scan)  # the next one the size bound deletes
        self.bytes = sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
        self._enforce_bound()

    def _create(self) -> None:
        """The spool's folders and spool.json, before its first file (nothing is created until then)."""
        meta = self.path / "spool.json"
        if meta.exists():
            return
        self.kf_dir.mkdir(parents=True, exist_ok=True)
        self.radar_dir.mkdir(parents=True, exist_ok=True)
        _atomic_write(meta, json.dumps({"version": SPOOL_VERSION, "frame_id": self.frame_id}).encode())

    @staticmethod
    def is_spool(path: str | Path) -> bool:
        return (Path(path) / "spool.json").exists()

    @staticmethod
    def _next_index(folder: Path, prefix: str, suffix: str) -> int:
        idx = [int(p.name[len(prefix):-len(suffix)]) for p in folder.glob(f"{prefix}*{suffix}")]
        return max(idx) + 1 if idx else 0

    def __len__(self) -> int:
        return len(self._keyframe_files())

    @property
    def scans(self) -> int:
        return len(sorted(self.radar_dir.glob("scan_*.npy")))

    def add_keyframe(self, image: np.ndarray, camera: Camera, stamp_ns: int) -> int:
        """Write one posed image; returns its index."""
        import cv2  # deferred: OpenCV

        img = np.asarray(image)
        if img.dtype != np.uint8:
            img = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        if img.shape[:2] != (camera.height, camera.width):
            raise SpoolError(f"image {img.shape[:2]} does not match the camera {camera.height}x{camera.width}")
        i = self._n_kf
        ok, png = cv2.imencode(".png", img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:
            raise SpoolError("could not encode a keyframe image")
        meta = {"index": i, "stamp_ns": int(stamp_ns), "width": camera.width, "height": camera.height,
                "K": np.asarray(camera.K).tolist(), "T_world_camera": np.asarray(camera.T_world_camera).tolist(),
                "frame_id": self.frame_id}
        meta_bytes = json.dumps(meta).encode()
        try:
            self._create()
            _atomic_write(self.kf_dir / f"kf_{i:06d}.png", png.tobytes())
            _atomic_write(self.kf_dir / f"kf_{i:06d}.json", meta_bytes)
        except OSError as err:
            raise SpoolError(f"cannot write keyframe {i} to {self.kf_dir}: {err}") from err
        self._n_kf += 1
        self.bytes += len(png) + len(meta_bytes)
        self._enforce_bound()
        return i

    def add_points(self, points_world: np.ndarray) -> int:
        """Write one scan's radar points (world frame); returns its index."""
        pts = np.asarray(points_world, np.float32).reshape(-1, 3)
        buf = io.BytesIO()
        np.save(buf, pts)
        i = self._n_scan
        try:
            self._create()
            _atomic_write(self.radar_dir / f"scan_{i:06d}.npy", buf.getvalue())
        except OSError as err:
            raise SpoolError(f"cannot write scan {i} to {self.radar_dir}: {err}") from err
        self._n_scan += 1
        self.bytes += buf.getbuffer().nbytes
        self._enforce_bound()
        return i

    def _enforce_bound(self) -> None:
        """Keep the spool under `max_bytes`: the oldest radar scans go first (the map loses its oldest part, the
        keyframes keep their images); only when no scan is left, the oldest keyframes, each by removing its json
        (what commits it) before its image, so that none is ever half there."""
        if not self.max_bytes or self.bytes <= self.max_bytes:
            return
        while self._oldest_scan < self._n_scan:  # by index: no listing of the radar folder on every scan
            if self.bytes <= self.max_bytes:
                return
            removed = self._remove(self.radar_dir / f"scan_{self._oldest_scan:06d}.npy")
            self._oldest_scan += 1
            if removed:
                self.bytes -= removed
                self.dropped_scans += 1
        for meta in self._keyframe_files()[:-1]:  # the newest keyframe stays
            if self.bytes <= self.max_bytes:
                return
            self.bytes -= self._remove(meta) + self._remove(meta.with_suffix(".png"))
            self.dropped_keyframes += 1

    @staticmethod
    def _remove(path: Path) -> int:
        try:
            size = path.stat().st_size
            path.unlink()
            return size
        except OSError:
            return 0

    def _keyframe_files(self) -> list[Path]:
        return sorted(p for p in self.kf_dir.glob("kf_*.json") if p.with_suffix(".png").exists())

    def keyframe_meta(self) -> list[dict]:
        return [json.loads(p.read_text()) for p in self._keyframe_files()]

    def last_keyframe(self) -> tuple[int, np.ndarray] | None:
        """(stamp_ns, T_world_camera) of the newest keyframe, to resume a selector."""
        files = self._keyframe_files()
        if not files:
            return None
        m = json.loads(files[-1].read_text())
        return int(m["stamp_ns"]), np.asarray(m["T_world_camera"], np.float64)

    def keyframes(self) -> list[Keyframe]:
        import cv2  # deferred: OpenCV

        out = []
        for p in self._keyframe_files():
            try:
                m = json.loads(p.read_text())
            except FileNotFoundError:  # deleted by the size bound since the listing
                continue
            img = cv2.imread(str(p.with_suffix(".png")), cv2.IMREAD_UNCHANGED)
            if img is None and not p.exists():
                continue
            if img is None:
                raise SpoolError(f"cannot read {p.with_suffix('.png')}")
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            cam = Camera.from_pose(np.asarray(m["K"]), np.asarray(m["T_world_camera"]), int(m["width"]),
                                   int(m["height"]))
            out.append(Keyframe(img, cam, int(m["stamp_ns"]), p.stem))
        return out

    def points(self, voxel_size_m: float = 0.3, max_voxels: int = 200_000) -> np.ndarray:
        """The radar map: every spooled scan accumulated in a voxel map (as odom_node's map)."""
        vmap = VoxelMap(voxel_size_m, max_voxels)
        for p in sorted(self.radar_dir.glob("scan_*.npy")):
            try:
                pts = np.load(p)
            except FileNotFoundError:  # deleted by the size bound since the listing
                continue
            if len(pts):
                vmap.add(pts.astype(np.float64), pts.mean(0).astype(np.float64))
        return vmap.points()

    def load(self, *, voxel_size_m: float = 0.3, max_keyframes: int = 0):
        """The spool as a MappingInput (a reference map is read from reference_map.ply beside it, when there)."""
        kfs = self.keyframes()
        if not kfs:
            raise SpoolError(f"{self.path}: no keyframes")
        kfs = thin_evenly(kfs, max_keyframes)
        points = self.points(voxel_size_m)
        if not len(points):
            raise SpoolError(f"{self.path}: no radar points")
        return MappingInput(points=points, keyframes=kfs, reference=read_reference_map(self.path),
                            fscore_threshold_m=0.3, source=str(self.path))
