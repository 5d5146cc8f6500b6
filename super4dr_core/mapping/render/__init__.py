"""Differentiable gaussian rasterizer with a gsplat-like functional API.

    out = render(means, quats, scales, opacities, colors, camera, backend="numba")
    out.rgb (H, W, C), out.depth (H, W), out.normal (H, W, 3), out.alpha (H, W), out.radii (N,)

`geometry=False` composites the colours alone (depth and normal None): a colour-only loss or view renders with
fewer channels per pixel.

`colors` are per-gaussian colours (N, C) (any C: 3 for RGB, 1 for thermal). Depth and normals are composited as
Eq. 34 of the paper (not divided by alpha; `RenderOutput.expected_depth` does that). Backends: "numba" (default on
CPU), "torch" (reference), "gsplat" (CUDA; when gsplat is installed and a GPU is there).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from super4dr_core.camera import Camera
from super4dr_core.errors import ConfigError
from super4dr_core.mapping.render.projection import Projected, project, project_numba

__all__ = ["BACKENDS", "Camera", "RenderOutput", "available_backends", "render"]

BACKENDS = ("numba", "torch", "gsplat")


@dataclass
class RenderOutput:
    rgb: torch.Tensor  # (H, W, C), background composited
    depth: torch.Tensor | None  # (H, W), sum d_i w_i (None: rendered without geometry)
    normal: torch.Tensor | None  # (H, W, 3), camera frame, sum n_i w_i
    alpha: torch.Tensor  # (H, W)
    radii: torch.Tensor  # (N,) int32, 0 where not visible
    means2d: torch.Tensor  # (N, 2) pixels; call retain_grad() before backward to read the screen gradients
    projected: Projected | None = None

    def expected_depth(self, eps: float = 1e-6) -> torch.Tensor:
        return self.depth / self.alpha.clamp_min(eps)

    def unit_normal(self) -> torch.Tensor:
        return self.normal / self.normal.norm(dim=-1, keepdim=True).clamp_min(1e-8)


def available_backends() -> list[str]:
    out = ["numba", "torch"]
    if _gsplat_ok():
        out.append("gsplat")
    return out


def _gsplat_ok() -> bool:
    try:
        import gsplat  # noqa: F401  # deferred: gsplat (optional, CUDA)
    except ImportError:
        return False
    return torch.cuda.is_available()


def render(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
           colors: torch.Tensor, camera: Camera, *, backend: str = "numba",
           background: torch.Tensor | None = None, viewmat: torch.Tensor | None = None,
           geometry: bool = True) -> RenderOutput:
    """Render gaussians (means (N,3), quats (N,4) wxyz, scales (N,3), opacities (N,) in [0,1], colors (N,C)).
    `viewmat` (4, 4): T_camera_world in place of the camera's, e.g. a refined pose that takes gradients;
    `geometry`: depth and normals composited too (False: colours and alpha only)."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown render backend '{backend}' (choose from {', '.join(BACKENDS)})")
    own, K = camera.tensors(means.dtype, means.device)
    viewmat = own if viewmat is None else viewmat.to(means)
    W, H = camera.width, camera.height
    C = colors.shape[1]
    if backend == "gsplat":
        return _render_gsplat(means, quats, scales, opacities, colors, viewmat, K, W, H, background, geometry)
    from super4dr_core.mapping.render.rasterize import rasterize_numba, rasterize_torch  # deferred: torch

    proj = (project_numba if backend == "numba" and means.device.type == "cpu" else project)(
        means, quats, scales, viewmat, K, W, H)
    idx = torch.nonzero(proj.valid).squeeze(1)
    feats = torch.cat([colors[idx], proj.depths[idx, None], proj.normals[idx]], 1) if geometry else colors[idx]
    raster = rasterize_numba if backend == "numba" else rasterize_torch
    image, alpha = raster(proj.means2d[idx], proj.conics[idx], opacities[idx], feats, proj.radii[idx],
                          proj.depths[idx], W, H)
    return _finish(image, alpha, C, background, proj.radii, proj.means2d, proj)


def _finish(image, alpha, C, background, radii, means2d, proj=None) -> RenderOutput:
    rgb = image[..., :C]
    if background is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * background.to(rgb)
    geometry = image.shape[-1] > C
    return RenderOutput(rgb, image[..., C] if geometry else None, image[..., C + 1:C + 4] if geometry else None,
                        alpha, radii, means2d, proj)


def _render_gsplat(means, quats, scales, opacities, colors, viewmat, K, W, H, background, geometry=True
                   ) -> RenderOutput:
    """gsplat's CUDA projection and rasterizer, with our camera-frame normals and depth as extra channels."""
    import gsplat  # deferred: gsplat (optional, CUDA)

    proj = project(means, quats, scales, viewmat, K, W, H)
    feats = torch.cat([colors, proj.depths[:, None], proj.normals], 1) if geometry else colors
    image, alphas, meta = gsplat.rasterization(means, quats, scales, opacities, feats, viewmat[None], K[None], W, H,
                                               eps2d=0.3, packed=False, render_mode="RGB")
    radii = meta["radii"][0]
    if radii.dim() > 1:  # gsplat >= 1.5 gives per-axis radii
        radii = radii.max(dim=-1).values
    return _finish(image[0], alphas[0, ..., 0], colors.shape[1], background, radii.to(torch.int32),
                   meta["means2d"][0], proj)
