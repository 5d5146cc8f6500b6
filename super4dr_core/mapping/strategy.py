"""Densification strategies (gsplat style: a dataclass, its state dict, hooks around backward).

`Vanilla3DGS` is 3DGS's adaptive density control (clone small / split large gaussians with high screen-space
gradients, prune transparent and oversized ones, reset opacities) and the baseline of every comparison.
`RadarGrowth` adds the paper's modules, each switchable: depth-assisted ground completion, geometry-aware re-split
and interpolation (GA densification), sky floater decoupling and neighbourhood-based pruning (Sec. IV-B, IV-C).
With every module off it is `Vanilla3DGS`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from super4dr_core.errors import ConfigError
from super4dr_core.mapping import ops
from super4dr_core.mapping.gaussians import Gaussians, Keyframe
from super4dr_core.mapping.render import RenderOutput

__all__ = ["RadarGrowth", "RefineContext", "Vanilla3DGS", "make_strategy"]

log = logging.getLogger(__name__)


@dataclass
class RefineContext:
    """What a strategy may look at when it refines: the view just optimized and its priors."""

    keyframe: Keyframe
    index: int
    depth: np.ndarray | None = None  # (H, W) metres, nan where unknown
    sky: np.ndarray | None = None  # (H, W) bool
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))


@dataclass
class Vanilla3DGS:
    """3DGS adaptive density control (defaults of gsplat's DefaultStrategy, schedule scaled to short CPU runs)."""

    prune_opa: float = 0.005
    grow_grad2d: float = 0.0002
    grow_scale3d: float = 0.01  # of the scene scale: smaller gaussians are cloned, larger split
    prune_scale3d: float = 0.1  # of the scene scale
    prune_scale2d: float = 0.15  # of the image size (screen radius)
    # the screen-radius criterion of the size pruning (3DGS's max_screen_size) applies before this step; 0, gsplat's
    # default, leaves it off: near the cameras every gaussian has a large screen radius at some view
    refine_scale2d_stop_iter: int = 0
    refine_start_iter: int = 100
    refine_stop_iter: int = 1500
    refine_every: int = 100
    reset_every: int = 1000
    max_gaussians: int = 300_000
    seed: int = 0

    def initialize_state(self, n: int, scene_scale: float) -> dict[str, Any]:
        return {"grad2d": torch.zeros(n), "count": torch.zeros(n), "radii": torch.zeros(n),
                "scene_scale": float(scene_scale),
                "generator": torch.Generator().manual_seed(self.seed), "rng": np.random.default_rng(self.seed)}

    def step_pre_backward(self, out: RenderOutput) -> None:
        if out.means2d.requires_grad:
            out.means2d.retain_grad()

    def step_post_backward(self, gaussians: Gaussians, optimizers: dict, state: dict, step: int,
                           out: RenderOutput, ctx: RefineContext) -> dict[str, int]:
        """Accumulate screen gradients; refine every `refine_every` steps. Returns what changed (counts)."""
        self._accumulate(state, out, ctx.keyframe.camera.width, ctx.keyframe.camera.height)
        report: dict[str, int] = {}
        if self.refine_start_iter < step <= self.refine_stop_iter and step % self.refine_every == 0:
            report = self._refine(gaussians, optimizers, state, step, ctx)
            for k in ("grad2d", "count", "radii"):
                state[k].zero_()
        if step % self.reset_every == 0 and 0 < step <= self.refine_stop_iter:
            ops.reset_opacity(gaussians, optimizers, self.prune_opa * 2.0)
        return report

    def _accumulate(self, state: dict, out: RenderOutput, width: int, height: int) -> None:
        if out.means2d.grad is None:
            return
        vis = out.radii > 0
        g = out.means2d.grad[vis].clone()
        g[:, 0] *= width / 2.0
        g[:, 1] *= height / 2.0
        state["grad2d"][vis] += g.norm(dim=-1)
        state["count"][vis] += 1
        state["radii"][vis] = torch.maximum(state["radii"][vis], out.radii[vis].float() / max(width, height))

    def _refine(self, gaussians, optimizers, state, step, ctx) -> dict[str, int]:
        report = self._grow(gaussians, optimizers, state, step, ctx)
        report.update(self._prune(gaussians, optimizers, state, step, ctx))
        return report

    def _grow(self, gaussians, optimizers, state, step, ctx) -> dict[str, int]:
        grads = state["grad2d"] / state["count"].clamp_min(1)
        high = grads > self.grow_grad2d
        small = gaussians.scales().max(dim=1).values <= self.grow_scale3d * state["scene_scale"]
        room = self.max_gaussians - len(gaussians)
        dup = high & small
        spl = high & ~small
        if room <= 0:
            return {"cloned": 0, "split": 0}
        if int(dup.sum()) + int(spl.sum()) > room:  # keep the highest gradients within the budget
            order = torch.argsort(grads, descending=True)[: max(room // 2, 0)]
            keep = torch.zeros_like(high)
            keep[order] = True
            dup, spl = dup & keep, spl & keep
        n_dup, n_split = int(dup.sum()), int(spl.sum())
        ops.duplicate(gaussians, optimizers, state, dup)
        spl = torch.cat([spl, torch.zeros(n_dup, dtype=torch.bool)])
        ops.split(gaussians, optimizers, state, spl, generator=state["generator"])
        return {"cloned": n_dup, "split": n_split}

    def _prunes_large(self, step: int) -> bool:
        return step > self.reset_every  # gsplat: size pruning after the first opacity reset

    def _prune_large(self, gaussians, state, step) -> torch.Tensor:
        big = gaussians.scales().max(dim=1).values > self.prune_scale3d * state["scene_scale"]
        return big | (state["radii"] > self._tau_r(step))

    def _tau_r(self, step: int) -> float:
        """The screen-radius prune threshold at `step` (infinite once the 2D criterion is off)."""
        return self.prune_scale2d if step < self.refine_scale2d_stop_iter else float("inf")

    def _prune(self, gaussians, optimizers, state, step, ctx) -> dict[str, int]:
        prune = gaussians.opacities() < self.prune_opa
        if self._prunes_large(step):
            prune |= self._prune_large(gaussians, state, step)
        n = int(prune.sum())
        if n:
            ops.keep(gaussians, optimizers, state, ~prune)
        return {"pruned": n}


@dataclass
class RadarGrowth(Vanilla3DGS):
    """The paper's growth and separation modules on top of the 3DGS baseline (each one switchable)."""

    ground_completion: bool = True
    ga_densification: bool = True
    sky_decoupling: bool = True
    nb_pruning: bool = True
    # ground completion (Eq. 24-25)
    ground_every: int = 1  # a view not yet completed is completed at the next multiple of this (1: when first drawn)
    ground_stop_iter: int = 1000
    ground_voxel_m: float = 0.15
    ground_max_depth_m: float = 40.0
    # geometry-aware re-split (Eq. 26-27): gaussians still larger than resplit_scale x scene scale after splitting
    resplit_scale: float = 0.02
    resplit_copies: int = 4
    resplit_decay: float = 0.5
    # interpolation (Eq. 28-29)
    interp_k: int = 4
    interp_d_max_m: float = 0.6
    interp_min_opacity: float = 0.5
    interp_max_new: int = 8000
    # neighbourhood-based pruning (Eq. 31)
    nb_k: int = 4
    nb_tau_d: float = 0.02  # of the scene scale (mean distance to the k nearest gaussians)
    nb_after: int = 1000  # from this step on (the size pruning it replaces waits for an opacity reset)
    # sky completion (with sky decoupling): each view's 2D sky gets gaussians far behind the scene, in the 3D sky
    # mask from the start (rendered, never in the map); the radar map has nothing up there to grow from
    sky_completion: bool = True
    sky_stride_px: int = 4
    sky_depth: float = 3.0  # x the scene scale

    def initialize_state(self, n: int, scene_scale: float) -> dict[str, Any]:
        st = super().initialize_state(n, scene_scale)
        st.update({"sky_hits": torch.zeros(n), "sky_seen": torch.zeros(n), "sky_fixed": torch.zeros(n),
                   "ground_done": set(), "sky_done": set()})
        return st

    @staticmethod
    def sky_mask(state: dict) -> torch.Tensor:
        """The 3D sky mask: gaussians whose centre fell on the 2D sky mask in most views that saw them, and those
        made by sky completion (and their descendants)."""
        voted = (state["sky_seen"] > 0) & (state["sky_hits"] > 0.5 * state["sky_seen"])
        return voted | (state["sky_fixed"] > 0) if "sky_fixed" in state else voted

    def step_post_backward(self, gaussians, optimizers, state, step, out, ctx) -> dict[str, int]:
        if self.sky_decoupling and ctx.sky is not None:  # the rendered gaussians, where the render put them
            from super4dr_core.mapping.separation import sky_votes  # deferred: torch

            seen, sky = sky_votes(out.means2d.detach().numpy(), out.projected.depths.detach().numpy(), ctx.sky)
            state["sky_seen"] += torch.from_numpy(seen.astype(np.float32))
            state["sky_hits"] += torch.from_numpy(sky.astype(np.float32))
        report = super().step_post_backward(gaussians, optimizers, state, step, out, ctx)
        if (self.sky_decoupling and self.sky_completion and ctx.sky is not None
                and ctx.index not in state["sky_done"] and step <= self.ground_stop_iter):
            report["sky"] = self._complete_sky(gaussians, optimizers, state, ctx)
        if (self.ground_completion and ctx.depth is not None and step <= self.ground_stop_iter
                and step % self.ground_every == 0 and ctx.index not in state["ground_done"]):
            report["ground"] = self._complete_ground(gaussians, optimizers, state, ctx)
        return report

    def _not_sky(self, state: dict, n: int) -> torch.Tensor:
        return ~self.sky_mask(state) if self.sky_decoupling else torch.ones(n, dtype=torch.bool)

    def _complete_ground(self, gaussians, optimizers, state, ctx) -> int:
        from super4dr_core.mapping.growth import _rotation_to, ground_completion, new_gaussians  # deferred: torch

        state["ground_done"].add(ctx.index)
        if len(gaussians) >= self.max_gaussians:
            return 0
        centres = gaussians.means.detach().numpy()[self._not_sky(state, len(gaussians)).numpy()]
        res = ground_completion(centres, ctx.depth, ctx.keyframe.image, ctx.keyframe.camera, ctx.up,
                                voxel_m=self.ground_voxel_m, max_depth_m=self.ground_max_depth_m, rng=state["rng"],
                                max_new=max(self.max_gaussians - len(gaussians), 0))
        if res is None:
            return 0
        pts, cols, normal = res
        v = self.ground_voxel_m
        scales = np.tile([v * 0.6, v * 0.6, v * 0.1], (len(pts), 1))
        quats = _rotation_to(np.tile(normal, (len(pts), 1)))
        ops.append(gaussians, optimizers, state, new_gaussians(pts, cols, scales, sh_degree=gaussians.sh_degree,
                                                              quats=quats))
        return len(pts)

    def _complete_sky(self, gaussians, optimizers, state, ctx) -> int:
        from super4dr_core.mapping.growth import new_gaussians  # deferred: torch

        state["sky_done"].add(ctx.index)
        room = self.max_gaussians - len(gaussians)
        cam, k = ctx.keyframe.camera, max(1, self.sky_stride_px)
        grid = np.zeros_like(ctx.sky)
        grid[k // 2::k, k // 2::k] = True
        v, u = np.nonzero(grid & ctx.sky)
        if not len(v) or room <= 0:
            return 0
        depth = self.sky_depth * state["scene_scale"]
        rays, origin = cam.rays()
        pts = origin + rays[v, u] * depth
        scale = 0.6 * k * depth / cam.K[0, 0]
        sky_now = self.sky_mask(state)
        if bool(sky_now.any()):  # overlapping views: where sky gaussians already are, add none
            dist, _ = cKDTree(gaussians.means.detach().numpy()[sky_now.numpy()]).query(pts, k=1)
            keep = dist > 1.5 * scale
            pts, v, u = pts[keep], v[keep], u[keep]
        pts, v, u = pts[:room], v[:room], u[:room]
        if not len(pts):
            return 0
        new = new_gaussians(pts, ctx.keyframe.image[v, u], np.full(len(pts), scale), sh_degree=gaussians.sh_degree,
                            opacity=0.5)
        ones = torch.ones(len(pts))
        ops.append(gaussians, optimizers, state, new, {"sky_seen": ones, "sky_hits": ones, "sky_fixed": ones})
        return len(pts)

    def _grow(self, gaussians, optimizers, state, step, ctx) -> dict[str, int]:
        report = super()._grow(gaussians, optimizers, state, step, ctx)
        if not self.ga_densification:
            return report
        from super4dr_core.mapping.growth import interpolate, new_gaussians, resplit  # deferred: torch

        # re-split: the children of this step's binary split (appended last) that are still large become M
        # smaller ones around them
        n = len(gaussians)
        children = torch.zeros(n, dtype=torch.bool)
        children[n - 2 * report.get("split", 0):] = True
        large = children & (gaussians.scales().max(dim=1).values > self.resplit_scale * state["scene_scale"])
        large &= self._not_sky(state, n)
        idx = torch.nonzero(large).squeeze(1)
        room = self.max_gaussians - len(gaussians)
        if len(idx) and room > len(idx) * (self.resplit_copies - 1):
            means, scales = resplit(gaussians.means, gaussians.params["quats"], gaussians.scales(), idx,
                                    copies=self.resplit_copies, decay=self.resplit_decay,
                                    generator=state["generator"])
            rep = idx.repeat(self.resplit_copies)
            new = {k: gaussians.params[k].data[rep].clone() for k in gaussians.params}
            new["means"], new["scales"] = means, torch.log(scales.clamp_min(1e-5))
            ops.replace(gaussians, optimizers, state, large, new, ops.state_rows(state, len(gaussians), rep))
            report["resplit"] = len(idx)
        # interpolation among opaque, non-sky gaussians
        sel = (gaussians.opacities() > self.interp_min_opacity) & self._not_sky(state, len(gaussians))
        room = self.max_gaussians - len(gaussians)
        if int(sel.sum()) >= 2 and room > 0:
            means = gaussians.means.detach().numpy()[sel.numpy()]
            cols = gaussians.colors().detach().numpy()[sel.numpy()]
            centres, colors, scales = interpolate(means, cols, k=self.interp_k, d_max=self.interp_d_max_m,
                                                  max_new=min(self.interp_max_new, room), rng=state["rng"])
            if len(centres):
                ops.append(gaussians, optimizers, state,
                           new_gaussians(centres, colors, scales, sh_degree=gaussians.sh_degree))
            report["interpolated"] = len(centres)
        return report

    def _prunes_large(self, step: int) -> bool:
        return step > self.nb_after if self.nb_pruning else super()._prunes_large(step)

    def _prune_large(self, gaussians, state, step) -> torch.Tensor:
        if not self.nb_pruning:
            big = super()._prune_large(gaussians, state, step)
        else:
            from super4dr_core.mapping.separation import neighbourhood_prune_mask  # deferred: torch

            s = state["scene_scale"]
            big = neighbourhood_prune_mask(gaussians.means, gaussians.scales().max(dim=1).values, state["radii"],
                                           k=self.nb_k, tau_d=self.nb_tau_d * s, tau_s=self.prune_scale3d * s,
                                           tau_r=self._tau_r(step))
        # far sky gaussians are large by design (and never in the map): only the opacity prunes them
        return big & ~self.sky_mask(state) if self.sky_decoupling and self.sky_completion else big


def make_strategy(name: str, **kwargs: Any) -> Vanilla3DGS:
    """`radar` (RadarGrowth) or `vanilla` (Vanilla3DGS) built with `kwargs` (their dataclass fields): the one
    strategy factory (MapOptimizer.strategy() gives it the schedule and the config's `densify` overrides)."""
    classes: dict[str, type[Vanilla3DGS]] = {"radar": RadarGrowth, "vanilla": Vanilla3DGS}
    if name not in classes:
        raise ConfigError(f"unknown strategy '{name}' (radar or vanilla)")
    cls = classes[name]
    unknown = sorted(set(kwargs) - {f.name for f in fields(cls)})
    if unknown:
        raise ConfigError(f"unknown densify option(s) {unknown} for {cls.__name__}")
    return cls(**kwargs)
