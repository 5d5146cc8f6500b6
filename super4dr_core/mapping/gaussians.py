"""The gaussian map: parameters as torch tensors, initialization from a radar map and posed images (Sec. IV-A)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from super4dr_core.errors import Super4DRError
from super4dr_core.mapping.render import Camera, RenderOutput, render
from super4dr_core.mapping.render.sh import eval_sh, num_coeffs, rgb_to_sh0
from super4dr_core.types import Trajectory

__all__ = ["Gaussians", "Keyframe", "MappingInput", "colors_from_keyframes", "init_gaussians", "neighbour_scales"]

PARAM_NAMES = ("means", "scales", "quats", "opacities", "sh0", "shN")


@dataclass
class Keyframe:
    """A posed image: `image` (H, W, C) float32 in [0, 1] and its camera (T_world_camera inside)."""

    image: np.ndarray
    camera: Camera
    stamp_ns: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.ndim == 2:
            img = img[..., None]
        if img.dtype == np.uint8:
            img = img.astype(np.float32) / 255.0
        self.image = img.astype(np.float32)
        if img.shape[:2] != (self.camera.height, self.camera.width):
            raise Super4DRError(f"keyframe image {img.shape[:2]} does not match the camera "
                                f"{self.camera.height}x{self.camera.width}")

    def resized(self, width: int) -> Keyframe:
        """The keyframe downscaled to `width` pixels (area interpolation)."""
        import cv2  # deferred: OpenCV

        if width >= self.camera.width:
            return self
        cam = self.camera.scaled(width / self.camera.width)
        img = cv2.resize(self.image, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        return Keyframe(img.reshape(cam.height, cam.width, -1), cam, self.stamp_ns, self.name)


@dataclass(kw_only=True)
class MappingInput:
    """What the map optimizer takes: the sparse map, the posed keyframes and, for metrics, a reference."""

    points: np.ndarray  # (N, 3) the sparse (radar) map, world frame
    keyframes: list[Keyframe]
    reference: np.ndarray | None = None  # (M, 3) a reference map for metrics, when the recording has one
    trajectory: Trajectory | None = None
    reference_poses: np.ndarray | None = None  # (K, 4, 4) true T_world_camera of the keyframes, for metrics
    fscore_threshold_m: float = 0.3
    source: str = ""
    eval_depth_m: float = 40.0  # map metrics compare maps inside the views up to this depth (scene units)


class Gaussians:
    """Trainable gaussians: means, log-scales, quaternions (w x y z), opacity logits, SH coefficients."""

    def __init__(self, params: dict[str, torch.Tensor], sh_degree: int = 0) -> None:
        self.params = {k: torch.nn.Parameter(params[k].detach().clone().float()) for k in PARAM_NAMES}
        self.sh_degree = int(sh_degree)

    def __len__(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def channels(self) -> int:
        return int(self.params["sh0"].shape[-1])

    @property
    def means(self) -> torch.Tensor:
        return self.params["means"]

    def scales(self) -> torch.Tensor:
        return torch.exp(self.params["scales"])

    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.params["opacities"])

    def colors(self, camera_position: np.ndarray | None = None, degree: int | None = None) -> torch.Tensor:
        """(N, C) colours seen from `camera_position` (SH degree `degree`, default all), clamped at 0."""
        deg = self.sh_degree if degree is None else min(degree, self.sh_degree)
        coeffs = torch.cat([self.params["sh0"], self.params["shN"]], 1)
        if deg == 0 or camera_position is None:
            dirs = self.means.new_zeros(len(self), 3)
            deg = 0
        else:
            dirs = self.means - torch.as_tensor(camera_position, dtype=self.means.dtype)
        return eval_sh(deg, coeffs[:, :num_coeffs(deg)], dirs).clamp_min(0.0)

    def render(self, camera: Camera, *, backend: str = "numba", background: torch.Tensor | None = None,
               sh_degree: int | None = None, viewmat: torch.Tensor | None = None, geometry: bool = True
               ) -> RenderOutput:
        """`viewmat`: a T_camera_world (4, 4) in place of the camera's (a refined pose); `geometry`: depth and
        normals too (False: colours only, fewer channels to composite)."""
        return render(self.means, self.params["quats"], self.scales(), self.opacities(),
                      self.colors(camera.position, sh_degree), camera, backend=backend, background=background,
                      viewmat=viewmat, geometry=geometry)

    def numpy(self) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().numpy() for k, v in self.params.items()}


def neighbour_scales(points: np.ndarray, k: int = 3, min_scale: float = 1e-3, max_scale: float | None = None
                     ) -> np.ndarray:
    """Mean distance of each point to its k nearest neighbours (N,)."""
    pts = np.asarray(points, np.float64)
    if len(pts) < 2:
        return np.full(len(pts), 0.1)
    kk = min(k + 1, len(pts))
    d, _ = cKDTree(pts).query(pts, k=kk)
    s = d[:, 1:].mean(1)
    return np.clip(s, min_scale, max_scale if max_scale is not None else np.inf)


def colors_from_keyframes(points: np.ndarray, keyframes: list[Keyframe], *, max_depth_m: float = 80.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Mean pixel colour of each point over the keyframes that see it, and how many do (grey 0.5 where none)."""
    pts = np.asarray(points, np.float64)
    C = keyframes[0].image.shape[2] if keyframes else 3
    total = np.zeros((len(pts), C))
    count = np.zeros(len(pts), np.int64)
    for kf in keyframes:
        uv, _, ok = kf.camera.in_view(pts, far=max_depth_m)
        u, v = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        total[ok] += kf.image[v[ok], u[ok]]
        count[ok] += 1
    colors = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], 0.5)
    return colors, count


def init_gaussians(points: np.ndarray, keyframes: list[Keyframe], *, sh_degree: int = 0,
                   initial_opacity: float = 0.1, colors: np.ndarray | None = None,
                   max_scale: float | None = None) -> Gaussians:
    """Gaussians at the radar map's points: colours from the keyframes, scales from neighbour distances,
    opacity 0.1 and identity rotations (Sec. IV-A)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise Super4DRError("cannot initialize gaussians from an empty map")
    if colors is None:
        colors, _ = colors_from_keyframes(pts, keyframes)
    colors = np.asarray(colors, np.float64).reshape(len(pts), -1)
    n, C = len(pts), colors.shape[1]
    scales = neighbour_scales(pts, max_scale=max_scale)
    quats = np.zeros((n, 4))
    quats[:, 0] = 1.0
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)
    params = {
        "means": t(pts),
        "scales": t(np.log(np.repeat(scales[:, None], 3, 1))),
        "quats": t(quats),
        "opacities": torch.logit(torch.full((n,), float(initial_opacity))),
        "sh0": rgb_to_sh0(t(colors))[:, None, :],
        "shN": torch.zeros(n, num_coeffs(sh_degree) - 1, C),
    }
    return Gaussians(params, sh_degree)
