"""A pinhole camera for the rasterizer: intrinsics, image size and the world -> camera (optical) transform."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["Camera", "in_image"]


def in_image(uv: np.ndarray, depths: np.ndarray, width: int, height: int, near: float = 0.1,
             far: float = np.inf) -> np.ndarray:
    """Mask of projections (pixels `uv` (N, 2), camera depths (N,)) with near < depth < far whose pixel lies
    inside a width x height image."""
    return ((depths > near) & (depths < far) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0)
            & (uv[:, 1] < height))


@dataclass(frozen=True)
class Camera:
    """Pinhole camera. `viewmat` is T_camera_world (4x4): it maps world points into the optical frame
    (x right, y down, z forward), as gsplat's `viewmats`."""

    K: np.ndarray  # (3, 3)
    viewmat: np.ndarray  # (4, 4)
    width: int
    height: int

    @classmethod
    def from_pose(cls, K: np.ndarray, T_world_camera: np.ndarray, width: int, height: int) -> Camera:
        return cls(np.array(K, np.float64), np.linalg.inv(np.asarray(T_world_camera, np.float64)),
                   int(width), int(height))

    @property
    def T_world_camera(self) -> np.ndarray:
        return np.linalg.inv(self.viewmat)

    @property
    def position(self) -> np.ndarray:
        return self.T_world_camera[:3, 3]

    def scaled(self, factor: float) -> Camera:
        """The same camera with the image resized by `factor` (pixel centres stay consistent)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return Camera(K, self.viewmat, w, h)

    def tensors(self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
                ) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.as_tensor(self.viewmat, dtype=dtype, device=device),
                torch.as_tensor(self.K, dtype=dtype, device=device))

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixel coordinates (N, 2) and depths (N,) (depth <= 0: behind the camera)."""
        p = np.asarray(points, np.float64) @ self.viewmat[:3, :3].T + self.viewmat[:3, 3]
        z = p[:, 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        uv = np.stack([self.K[0, 0] * p[:, 0] / safe + self.K[0, 2], self.K[1, 1] * p[:, 1] / safe + self.K[1, 2]], 1)
        return uv, z

    def in_view(self, points: np.ndarray, near: float = 0.1, far: float = np.inf
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`project` plus the mask of points with near < depth < far whose pixel lies inside the image."""
        uv, z = self.project(points)
        return uv, z, in_image(uv, z, self.width, self.height, near, far)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel ray directions (H, W, 3) in the world frame (unit z in the camera) and the origin (3,)."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u)], -1)
        T = self.T_world_camera
        return d @ T[:3, :3].T, T[:3, 3]
