"""Image priors of the map optimization behind small protocols: depth, normals, sky masks.

Models load from local paths only (nothing is downloaded): depth with a Depth Anything V2 checkpoint through
`transformers` (metric weights give metres), sky with a semantic segmentation checkpoint (`transformers`,
e.g. SegFormer or Mask2Former trained on ADE20K/Cityscapes: the classes whose name contains "sky"), normals with a
TorchScript module (image (1,3,H,W) in [0,1] -> normals (1,3,H,W), camera frame). Without weights the documented
geometric fallbacks run:
  depth   `RadarDepthPrior`: the radar map's ground plane (iterative RANSAC) intersected with each pixel's ray, and
          the nearest radar structure in front of it (a z-buffer of the map points, spread by a min filter)
  normals `DepthNormalPrior`: cross products of the depth prior's back-projected neighbours
  sky     `HeuristicSkyPrior`: bright, bluish or grey, smooth pixels above the horizon connected to the image top
          and with no radar structure behind them, and, given neighbouring keyframes, only the regions that stay
          put under the infinite homography (the sky does; a bright ceiling at finite depth shows parallax)
`PriorSet.describe()` says which were used (the optimizer logs it).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from super4dr_core.errors import ConfigError
from super4dr_core.mapping.gaussians import Keyframe

__all__ = ["DepthAnythingPrior", "DepthNormalPrior", "DepthPrior", "HeuristicSkyPrior", "NormalPrior", "PriorSet",
           "RadarDepthPrior", "SegmentationSkyPrior", "SkyPrior", "TorchScriptNormalPrior", "build_priors",
           "infinite_homography", "parallax_residual"]

log = logging.getLogger(__name__)


class DepthPrior(Protocol):
    name: str

    def __call__(self, keyframe: Keyframe) -> np.ndarray: ...  # (H, W) metres, nan where unknown


class SkyPrior(Protocol):
    name: str

    # (H, W) bool; `neighbours`: nearby keyframes, for priors that compare views
    def __call__(self, keyframe: Keyframe, neighbours: Sequence[Keyframe] = ()) -> np.ndarray: ...


class NormalPrior(Protocol):
    name: str

    def __call__(self, keyframe: Keyframe, depth: np.ndarray | None) -> np.ndarray: ...  # (H, W, 3), 0 unknown


def _image_tensor(keyframe: Keyframe):
    import torch  # deferred: torch

    img = keyframe.image
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float()


def _resize(t, height: int, width: int):
    import torch.nn.functional as F  # deferred: torch

    return F.interpolate(t, size=(height, width), mode="bilinear", align_corners=False)


def _model_input(keyframe: Keyframe, size: int):
    """The image resized to size x size and normalized with the ImageNet mean and std (1, 3, size, size)."""
    import torch  # deferred: torch

    x = _resize(_image_tensor(keyframe), size, size)
    mean = torch.tensor([0.485, 0.456, 0.406])[None, :, None, None]
    std = torch.tensor([0.229, 0.224, 0.225])[None, :, None, None]
    return (x - mean) / std


def _check_path(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{what} weights not found at {p} (models load from local paths only)")
    return p


class DepthAnythingPrior:
    """Depth Anything V2 (transformers `AutoModelForDepthEstimation`) from a local folder."""

    def __init__(self, path: str | Path, *, input_size: int = 518, scale: float = 1.0) -> None:
        import torch  # deferred: torch
        from transformers import (
            AutoModelForDepthEstimation,  # deferred: transformers (optional)
        )

        self.model = AutoModelForDepthEstimation.from_pretrained(str(_check_path(path, "depth model"))).eval()
        self.input_size = int(input_size) // 14 * 14
        self.scale = float(scale)
        self.name = f"depth-anything ({Path(path).name})"
        self._torch = torch

    def __call__(self, keyframe: Keyframe) -> np.ndarray:
        torch = self._torch
        H, W = keyframe.image.shape[:2]
        x = _model_input(keyframe, self.input_size)
        with torch.no_grad():
            pred = self.model(pixel_values=x).predicted_depth
        depth = _resize(pred[:, None], H, W)[0, 0].numpy() * self.scale
        return np.where(depth > 0, depth, np.nan).astype(np.float32)


class SegmentationSkyPrior:
    """A semantic segmentation model (transformers `AutoModelForSemanticSegmentation`): its "sky" classes."""

    def __init__(self, path: str | Path, *, input_size: int = 512) -> None:
        import torch  # deferred: torch
        from transformers import (
            AutoModelForSemanticSegmentation,  # deferred: transformers (optional)
        )

        self.model = AutoModelForSemanticSegmentation.from_pretrained(str(_check_path(path, "sky model"))).eval()
        labels = getattr(self.model.config, "id2label", {}) or {}
        self.sky_ids = [int(i) for i, name in labels.items() if "sky" in str(name).lower()]
        if not self.sky_ids:
            raise ConfigError(f"segmentation model at {path} has no 'sky' class in its id2label")
        self.input_size = int(input_size)
        self.name = f"segmentation ({Path(path).name})"
        self._torch = torch

    def __call__(self, keyframe: Keyframe, neighbours: Sequence[Keyframe] = ()) -> np.ndarray:
        torch = self._torch
        H, W = keyframe.image.shape[:2]
        x = _model_input(keyframe, self.input_size)
        with torch.no_grad():
            out = self.model(pixel_values=x)
        labels = _resize(out.logits, H, W)[0].argmax(0).numpy()
        return np.isin(labels, self.sky_ids)


class TorchScriptNormalPrior:
    """A normal estimator saved with torch.jit.save: (1,3,H,W) image in [0,1] -> (1,3,H,W) camera-frame normals."""

    def __init__(self, path: str | Path) -> None:
        import torch  # deferred: torch

        self.model = torch.jit.load(str(_check_path(path, "normal model")), map_location="cpu").eval()
        self.name = f"torchscript ({Path(path).name})"
        self._torch = torch

    def __call__(self, keyframe: Keyframe, depth: np.ndarray | None) -> np.ndarray:
        with self._torch.no_grad():
            n = self.model(_image_tensor(keyframe))[0].permute(1, 2, 0).numpy()
        return n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-8)


class RadarDepthPrior:
    """Geometric fallback: the ground plane of the radar map near the view and the nearest radar structure."""

    name = "radar-geometry (no depth model given)"

    def __init__(self, points: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0), *,
                 max_depth_m: float = 60.0,
                 spread_px: int = 7) -> None:
        self.points = np.asarray(points, np.float64)
        self.up = np.asarray(up, np.float64)
        self.max_depth_m = max_depth_m
        self.spread_px = spread_px

    def structure_depth(self, keyframe: Keyframe) -> np.ndarray:
        """z-buffer of the map points above the ground, each spread over spread_px (inf where none)."""
        import cv2  # deferred: OpenCV

        cam = keyframe.camera
        uv, z, ok = cam.in_view(self.points, near=0.3, far=self.max_depth_m)
        zb = np.full((cam.height, cam.width), np.inf, np.float32)
        u, v = uv[ok, 0].astype(np.int64), uv[ok, 1].astype(np.int64)
        np.minimum.at(zb, (v, u), z[ok].astype(np.float32))
        k = max(1, self.spread_px)
        zb = cv2.erode(np.where(np.isfinite(zb), zb, 1e9).astype(np.float32), np.ones((k, k), np.uint8))
        return np.where(zb < 1e8, zb, np.inf).astype(np.float32)

    def __call__(self, keyframe: Keyframe) -> np.ndarray:
        from super4dr_core.mapping.growth import fit_ground_plane  # deferred: torch

        cam = keyframe.camera
        rays, origin = cam.rays()
        _, z = cam.project(self.points)
        near = (z > 0.3) & (z < self.max_depth_m) & (self.points @ self.up < origin @ self.up - 0.3)
        fit = fit_ground_plane(self.points[near], self.up)
        depth = np.full((cam.height, cam.width), np.inf, np.float32)
        if fit is not None:
            plane = fit[0]
            denom = rays @ plane.normal
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -(origin @ plane.normal + plane.d) / denom
            hit = (denom < -1e-6) & (t > 0) & (t < self.max_depth_m)
            depth[hit] = t[hit]
        depth = np.minimum(depth, self.structure_depth(keyframe))
        return np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)


class DepthNormalPrior:
    """Normals from a depth map: cross products of back-projected neighbours, facing the camera."""

    name = "from-depth"

    def __call__(self, keyframe: Keyframe, depth: np.ndarray | None) -> np.ndarray:
        cam = keyframe.camera
        H, W = cam.height, cam.width
        if depth is None:
            return np.zeros((H, W, 3), np.float32)
        u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        P = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0] * depth, (v - cam.K[1, 2]) / cam.K[1, 1] * depth, depth], -1)
        dx = np.zeros_like(P)
        dy = np.zeros_like(P)
        dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
        dy[1:-1] = P[2:] - P[:-2]
        n = np.cross(dx, dy)
        norm = np.linalg.norm(n, axis=2, keepdims=True)
        n = np.where((norm > 1e-9) & np.isfinite(norm), n / np.maximum(norm, 1e-9), 0.0)
        n = np.where(((n * P).sum(-1, keepdims=True) > 0), -n, n)
        # depth edges are not surfaces: on a plane the inverse depth is affine in the pixel coordinates
        ok = np.isfinite(depth)
        inv = np.where(ok, 1.0 / np.maximum(np.nan_to_num(depth, nan=1.0), 1e-6), 0.0)
        jump = np.zeros_like(ok)
        lap_u = np.abs(inv[1:-1, 2:] - 2 * inv[1:-1, 1:-1] + inv[1:-1, :-2])
        lap_v = np.abs(inv[2:, 1:-1] - 2 * inv[1:-1, 1:-1] + inv[:-2, 1:-1])
        jump[1:-1, 1:-1] = (lap_u > 0.05 * inv[1:-1, 1:-1]) | (lap_v > 0.05 * inv[1:-1, 1:-1])
        ok[1:-1, 1:-1] &= ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1]
        n[~ok | jump] = 0.0
        return np.nan_to_num(n).astype(np.float32)


def infinite_homography(a, b) -> np.ndarray:
    """H (3, 3) taking pixels of camera `a` to camera `b` for points at infinity: K_b R_ba K_a^-1 (the translation
    between the views does not move them)."""
    R_ba = b.viewmat[:3, :3] @ a.viewmat[:3, :3].T
    return b.K @ R_ba @ np.linalg.inv(a.K)


def parallax_residual(keyframe: Keyframe, neighbours: Sequence[Keyframe]) -> np.ndarray:
    """(H, W) per-pixel |image - neighbour warped by the infinite homography| (mean over channels), the smallest
    over the neighbours (an edge that one neighbour's motion occludes may be seen in another); NaN where no
    neighbour sees the pixel."""
    import cv2  # deferred: OpenCV

    img = keyframe.image
    H, W = img.shape[:2]
    best = np.full((H, W), np.nan, np.float32)
    for nb in neighbours:
        if nb.image.shape[2] != img.shape[2]:
            continue
        M = infinite_homography(keyframe.camera, nb.camera)
        warped = cv2.warpPerspective(nb.image, M, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        best = np.fmin(best, np.abs(img - warped.reshape(img.shape)).mean(2))
    return best


class HeuristicSkyPrior:
    """Geometric/colour fallback: bright, bluish or grey, smooth pixels connected to the top border, above the
    horizon, with no radar structure there (when a `RadarDepthPrior` is given). Given neighbouring keyframes, a
    connected region stays sky only if at most `max_parallax_fraction` of its pixels differ by more than
    `parallax_tolerance` from the neighbours warped by the infinite homography (`parallax_residual`): the sky is at
    infinity, a bright ceiling is not (measured: on LLFF fern the ceiling's sky pixels halve, 1.05 -> 0.52 % of the
    pixels; on the simulated street the IoU with the true sky goes 0.690 -> 0.667, the first keyframe having no
    earlier view; both with the keyframes 1 and 2 before and after as neighbours). A textureless region shows no
    parallax either way and stays."""

    name = "heuristic (no sky model given)"

    def __init__(self, radar: RadarDepthPrior | None = None, up: tuple[float, float, float] = (0.0, 0.0, 1.0), *,
                 parallax_tolerance: float = 0.1, max_parallax_fraction: float = 0.1) -> None:
        self.radar = radar
        self.up = np.asarray(up, np.float64)
        self.parallax_tolerance = float(parallax_tolerance)
        self.max_parallax_fraction = float(max_parallax_fraction)

    def __call__(self, keyframe: Keyframe, neighbours: Sequence[Keyframe] = ()) -> np.ndarray:
        import cv2  # deferred: OpenCV

        img = keyframe.image
        rgb = np.repeat(img, 3, 2) if img.shape[2] == 1 else img
        gray = rgb.mean(2)
        r, b = rgb[..., 0], rgb[..., 2]
        grad = np.abs(cv2.Sobel(gray, cv2.CV_32F, 1, 0)) + np.abs(cv2.Sobel(gray, cv2.CV_32F, 0, 1))
        grad = cv2.blur(grad, (5, 5))
        cand = (gray > 0.45) & (b >= r - 0.02) & (grad < 0.25)
        rays, _ = keyframe.camera.rays()
        cand &= rays @ self.up > 0.0  # above the horizon
        if self.radar is not None:
            cand &= ~np.isfinite(self.radar.structure_depth(keyframe))
        _, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
        top = np.unique(labels[0][cand[0]])
        top = top[top > 0]
        if len(neighbours) and len(top):
            r = parallax_residual(keyframe, neighbours)
            keep = []
            for label in top:
                v = r[labels == label]
                v = v[np.isfinite(v)]
                if not len(v) or np.mean(v > self.parallax_tolerance) <= self.max_parallax_fraction:
                    keep.append(label)
            top = np.array(keep, dtype=top.dtype)
        return np.isin(labels, top)


@dataclass(frozen=True)
class ViewPriors:
    """What the priors say about one keyframe (None: that prior is off)."""

    depth: np.ndarray | None = None  # (H, W) metres along the optical axis, NaN where unknown
    normals: np.ndarray | None = None  # (H, W, 3) camera frame
    sky: np.ndarray | None = None  # (H, W) bool


@dataclass
class PriorSet:
    """The priors in use and a per-keyframe cache of their outputs."""

    depth: DepthPrior | None = None
    sky: SkyPrior | None = None
    normal: NormalPrior | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def describe(self) -> dict[str, str]:
        return {k: (getattr(self, k).name if getattr(self, k) is not None else "off")
                for k in ("depth", "normal", "sky")}

    def built(self) -> set[tuple[int, int]]:
        """The (keyframe index, width) of every view's priors built so far."""
        return set(self._cache)

    def get(self, index: int, keyframe: Keyframe, neighbours: Sequence[Keyframe] = ()) -> ViewPriors:
        """The priors of keyframe `index` at the keyframe's resolution, computed once per resolution (`neighbours`:
        nearby keyframes at the same resolution, for the sky's parallax test)."""
        key = (index, keyframe.camera.width)
        if key not in self._cache:
            d = self.depth(keyframe) if self.depth is not None else None
            self._cache[key] = ViewPriors(depth=d, normals=self.normal(keyframe, d) if self.normal is not None
                                          else None,
                                          sky=self.sky(keyframe, neighbours) if self.sky is not None else None)
        return self._cache[key]


def build_priors(points: np.ndarray, up: np.ndarray, *, depth_model: str = "", sky_model: str = "",
                 normal_model: str = "") -> PriorSet:
    """Model priors where a local path is given, the geometric fallbacks elsewhere."""
    radar = RadarDepthPrior(points, up)
    depth = DepthAnythingPrior(depth_model) if depth_model else radar
    sky = SegmentationSkyPrior(sky_model) if sky_model else HeuristicSkyPrior(radar, up)
    normal = TorchScriptNormalPrior(normal_model) if normal_model else DepthNormalPrior()
    return PriorSet(depth, sky, normal)
