"""Keyframe pose refinement: a per-keyframe SE(3) correction learned with the gaussians (as gsplat's camera
optimization and GS-SLAM systems do), so that posed images from a drifting odometry agree with one map.

Keyframe k's camera pose becomes T_world_camera C_k, with C_k = [exp([phi_k]x) | s rho_k] (a rotation vector
phi_k in rad and a translation rho_k in units of the scene scale s, in the camera frame), zero at the start. The
corrections are frozen for the first iterations (the gaussians settle on the odometry's poses first), take Adam
steps (at a constant rate unless `final_lr_fraction` < 1 decays it), and are pulled back toward the odometry by an
L2 term. Each keyframe's correction is its own parameter, so one that was not rendered in an iteration gets no
gradient and does not move (one shared tensor would keep moving on Adam's momentum). Held-out keyframes are never
trained: they take their neighbours' corrections (interpolated in keyframe order), so that their renders see the
same refined map.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from super4dr_core.camera import Camera
from super4dr_core.geometry import invert, se3_exp
from super4dr_core.mapping.config import HeldoutAlignConfig, PoseRefineConfig
from super4dr_core.mapping.losses import photometric_loss
from super4dr_core.mapping.render import render

__all__ = ["PoseCorrections", "align_view", "pose_errors", "view_loss"]


def _skew(v: torch.Tensor) -> torch.Tensor:
    z = v.new_zeros(())
    return torch.stack([torch.stack([z, -v[2], v[1]]), torch.stack([v[2], z, -v[0]]),
                        torch.stack([-v[1], v[0], z])])


class PoseCorrections:
    """Per-keyframe corrections of `n` keyframes (`trained`: the indices that are optimized)."""

    def __init__(self, n: int, trained: list[int], scene_scale: float, config: PoseRefineConfig,
                 iterations: int = 1) -> None:
        self.config = config
        self.scale = float(scene_scale)
        self.trained = sorted(trained)
        self.rot = [torch.nn.Parameter(torch.zeros(3)) for _ in range(n)]
        self.trans = [torch.nn.Parameter(torch.zeros(3)) for _ in range(n)]
        self.optimizer = torch.optim.Adam([
            {"params": [self.rot[k] for k in self.trained], "lr": config.lr_rotation},
            {"params": [self.trans[k] for k in self.trained], "lr": config.lr_translation}])
        # the rates decay to `final_lr_fraction` of theirs over the iterations the corrections are trained
        self._decay = config.final_lr_fraction ** (1.0 / max(iterations - config.start_iter, 1))

    def active(self, iteration: int) -> bool:
        """Whether the corrections are optimized at `iteration` (and so enter the renders)."""
        return self.config.enabled and iteration > self.config.start_iter

    def viewmat(self, k: int, camera: Camera) -> torch.Tensor:
        """The refined T_camera_world of keyframe k: C_k^-1 T_camera_world (4, 4), differentiable in C_k."""
        R = torch.linalg.matrix_exp(_skew(self.rot[k]))
        t = self.scale * self.trans[k]
        inv = torch.cat([torch.cat([R.T, -(R.T @ t)[:, None]], 1), torch.tensor([[0.0, 0.0, 0.0, 1.0]])], 0)
        return inv @ torch.as_tensor(camera.viewmat, dtype=torch.float32)

    def regularization(self, keys: list[int]) -> torch.Tensor:
        """reg_weight * sum over `keys` of |phi|^2 + |rho|^2: the pull toward the odometry's poses."""
        return self.config.reg_weight * sum((self.rot[k] ** 2).sum() + (self.trans[k] ** 2).sum() for k in keys)

    def step(self) -> None:
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] *= self._decay

    def _delta(self, k: int) -> np.ndarray:
        return np.concatenate([self.rot[k].detach().numpy(), self.trans[k].detach().numpy()]).astype(np.float64)

    def deltas(self) -> np.ndarray:
        """(n, 6) (phi, rho) of every keyframe: the trained ones as learned, the others interpolated in index
        order between the nearest trained ones (the first / last one's beyond the ends)."""
        n = len(self.rot)
        out = np.zeros((n, 6))
        if not self.trained:
            return out
        known = np.array(self.trained)
        vals = np.stack([self._delta(k) for k in self.trained])
        for j in range(6):
            out[:, j] = np.interp(np.arange(n), known, vals[:, j])
        return out

    def refined_viewmats(self, cameras: list[Camera]) -> np.ndarray:
        """(n, 4, 4) refined T_camera_world of every keyframe (held-out ones from their neighbours' corrections)."""
        return np.stack([invert(se3_exp(np.concatenate([self.scale * d[3:], d[:3]]))) @ cam.viewmat
                         for cam, d in zip(cameras, self.deltas(), strict=True)])


def align_view(frozen: dict[str, torch.Tensor], camera: Camera, image: np.ndarray, viewmat: np.ndarray,
               scene_scale: float, config: HeldoutAlignConfig, *, iterations: int | None = None,
               backend: str = "numba", background: torch.Tensor | None = None, ssim_lambda: float = 0.1,
               gamma: float = 1.0) -> np.ndarray:
    """The T_camera_world (4, 4) that best renders `image` from the frozen gaussians (`frozen`: detached means,
    quats, scales, opacities, colors), found from `viewmat` by `config.iterations` Adam steps on the training's
    photometric loss (Eq. 32) over one pose correction (as `PoseCorrections`, without the pull toward the start);
    `iterations` in place of the config's."""
    start = Camera(camera.K, np.asarray(viewmat, np.float64), camera.width, camera.height)
    corr = PoseCorrections(1, [0], scene_scale, PoseRefineConfig(
        enabled=True, start_iter=0, lr_rotation=config.lr_rotation, lr_translation=config.lr_translation,
        reg_weight=0.0))
    target = torch.from_numpy(np.ascontiguousarray(image, np.float32))
    for _ in range(config.iterations if iterations is None else iterations):
        view_loss(frozen, start, target, corr.viewmat(0, start), backend=backend, background=background,
                  ssim_lambda=ssim_lambda, gamma=gamma).backward()
        corr.step()
    return corr.refined_viewmats([start])[0]


def view_loss(frozen: dict[str, torch.Tensor], camera: Camera, target: torch.Tensor, viewmat: torch.Tensor, *,
              backend: str = "numba", background: torch.Tensor | None = None, ssim_lambda: float = 0.1,
              gamma: float = 1.0) -> torch.Tensor:
    """The photometric loss (Eq. 32) of `target` (H, W, C) against the frozen gaussians rendered from `viewmat`
    (a T_camera_world, differentiable)."""
    out = render(frozen["means"], frozen["quats"], frozen["scales"], frozen["opacities"], frozen["colors"], camera,
                 backend=backend, background=background, viewmat=viewmat, geometry=False)
    return photometric_loss(out.rgb, target, ssim_lambda=ssim_lambda, gamma=gamma)


def pose_errors(T_world_camera: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Keyframe pose errors (K, 4, 4) against reference poses (K, 4, 4), in the same world frame: absolute
    translation RMSE (m) and mean rotation (deg), and between consecutive keyframes (the relative motion)."""
    est, ref = np.asarray(T_world_camera, np.float64), np.asarray(reference, np.float64)
    dt = np.linalg.norm(est[:, :3, 3] - ref[:, :3, 3], axis=1)
    dR = np.einsum("kji,kjl->kil", ref[:, :3, :3], est[:, :3, :3])
    out = {"translation_rmse_m": float(np.sqrt(np.mean(dt ** 2))),
           "rotation_mean_deg": float(np.degrees(Rotation.from_matrix(dR).magnitude()).mean())}
    if len(est) >= 2:
        rel_e = np.linalg.inv(est[:-1]) @ est[1:]
        rel_r = np.linalg.inv(ref[:-1]) @ ref[1:]
        err = np.linalg.inv(rel_r) @ rel_e
        out["relative_translation_rmse_m"] = float(np.sqrt(np.mean(np.linalg.norm(err[:, :3, 3], axis=1) ** 2)))
        out["relative_rotation_mean_deg"] = float(np.degrees(Rotation.from_matrix(err[:, :3, :3]).magnitude()).mean())
    return out
