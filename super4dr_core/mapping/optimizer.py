"""MapOptimizer: a sparse radar map plus posed images in, dense gaussians and a dense map out (Sec. IV)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from super4dr_core.errors import Super4DRError
from super4dr_core.eval.images import psnr
from super4dr_core.mapping.config import MapOptimizerConfig
from super4dr_core.mapping.gaussians import Gaussians, Keyframe, init_gaussians
from super4dr_core.mapping.losses import depth_loss, normal_loss, photometric_loss
from super4dr_core.mapping.strategy import RadarGrowth, RefineContext, Vanilla3DGS, make_strategy

__all__ = ["MapOptimizer", "OptimizedMap", "Progress", "scene_scale"]

log = logging.getLogger(__name__)


@dataclass
class Progress:
    iteration: int
    iterations: int
    loss: float
    psnr: float
    gaussians: int
    its_per_s: float

    @property
    def eta_s(self) -> float:
        return (self.iterations - self.iteration) / max(self.its_per_s, 1e-9)


@dataclass
class OptimizedMap:
    gaussians: Gaussians
    sky: np.ndarray  # (N,) bool: sky gaussians (rendered, left out of the map)
    dense_points: np.ndarray  # (M, 3) centres of the opaque non-sky gaussians
    dense_colors: np.ndarray  # (M, C)
    train_indices: list[int]
    test_indices: list[int]
    priors: dict[str, str]
    timings: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)
    cancelled: bool = False
    background: np.ndarray | None = None  # (C,) the colour behind the gaussians
    events: dict[str, int] = field(default_factory=dict)  # what the strategy did: cloned, split, pruned, ground...
    evaluations: list[dict[str, float]] = field(default_factory=list)  # held-out PSNR every `eval_every` steps


def scene_scale(points: np.ndarray, keyframes: list[Keyframe]) -> float:
    """Median depth of the map points inside the views (the length unit of the relative thresholds)."""
    depths = []
    for kf in keyframes:
        _, z, ok = kf.camera.in_view(points)
        depths.append(z[ok])
    d = np.concatenate(depths) if depths else np.zeros(0)
    return float(np.median(d)) if len(d) else 1.0


class MapOptimizer:
    """`MapOptimizer(config).run(points, keyframes)`; `progress` gets a `Progress` every few iterations and
    `should_stop()` is polled each iteration (a cancelled run returns what it has)."""

    def __init__(self, config: MapOptimizerConfig | None = None) -> None:
        self.config = config or MapOptimizerConfig()
        self.config.validate()

    def strategy(self) -> Vanilla3DGS:
        c = self.config
        m = c.active_modules()
        n = c.iterations
        # 3DGS's schedule (refine every 100 from 500 to 15k of 30k, reset every 3k) compressed to short runs
        every = max(1, min(100, n // 15))
        kwargs: dict[str, Any] = {"refine_start_iter": max(1, min(100, n // 10)), "refine_every": every,
                                  "refine_stop_iter": int(n * 0.75),
                                  "reset_every": n // 2 if n >= 2000 else n + 1,  # short runs cannot recover
                                  "seed": c.seed, "max_gaussians": c.max_gaussians}
        if c.strategy == "radar":
            kwargs.update(ground_completion=m.ground_completion, ga_densification=m.ga_densification,
                          sky_decoupling=m.sky_decoupling, nb_pruning=m.nb_pruning,
                          ground_stop_iter=n // 2,
                          # Eq. 31 after the first reset, or from a quarter of a run too short for one (it waited
                          # for a reset there, as 3DGS's size pruning does, and never ran)
                          nb_after=n // 2 if n >= 2000 else n // 4)
        kwargs.update(c.densify)
        return make_strategy(c.strategy, **kwargs)

    def split(self, n: int) -> tuple[list[int], list[int]]:
        h = self.config.holdout_every
        test = [i for i in range(n) if h and i % h == h - 1]
        train = [i for i in range(n) if i not in set(test)]
        return train, test

    def run(self, points: np.ndarray, keyframes: list[Keyframe], *, priors=None,
            progress: Callable[[Progress], None] | None = None, should_stop: Callable[[], bool] | None = None,
            progress_every: int = 10) -> OptimizedMap:
        from super4dr_core.mapping.priors import PriorSet, build_priors

        c = self.config
        if not keyframes:
            raise Super4DRError("map optimization needs at least one keyframe")
        if c.threads > 0:
            torch.set_num_threads(c.threads)
            import numba

            numba.set_num_threads(min(c.threads, numba.config.NUMBA_NUM_THREADS))
        torch.manual_seed(c.seed)
        t_start = time.perf_counter()
        kfs = [kf.resized(c.width) for kf in keyframes]
        train, test = self.split(len(kfs))
        if not train:
            raise Super4DRError("no training keyframes left after the hold-out")
        train_kfs = [kfs[i] for i in train]
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        scale = c.scene_scale_m or scene_scale(pts, train_kfs)
        m = c.active_modules()
        up = np.asarray(c.up, np.float64)
        uses_priors = m.ground_completion or m.depth_normal_loss or m.sky_decoupling
        if priors is None:
            priors = build_priors(pts, up, **vars(c.priors)) if uses_priors else PriorSet()
        log.info("priors: %s", priors.describe())
        gs = init_gaussians(pts, train_kfs, sh_degree=c.sh_degree)
        from super4dr_core.mapping import ops

        lrs = {"means": c.lr_means * scale, "scales": c.lr_scales, "quats": c.lr_quats,
               "opacities": c.lr_opacities, "sh0": c.lr_sh, "shN": c.lr_sh / 20.0}
        opts = ops.make_optimizers(gs, lrs)
        C = gs.channels
        background = torch.full((C,), 1.0 if c.background == "white" else 0.0)
        if c.background == "learned":
            background = torch.nn.Parameter(torch.full((C,), 0.5))
            bg_opt = torch.optim.Adam([background], lr=1e-2)
        strategy = self.strategy()
        state = strategy.initialize_state(len(gs), scale)
        rng = np.random.default_rng(c.seed)
        targets = [torch.from_numpy(kf.image) for kf in kfs]
        order: list[int] = []
        history: list[dict[str, float]] = []
        evaluations: list[dict[str, float]] = []
        events: dict[str, int] = {}
        t_loop = time.perf_counter()
        t_last, it_last = t_loop, 0
        cancelled = False
        decay = 0.01 ** (1.0 / max(c.iterations, 1))
        for step in range(1, c.iterations + 1):
            if should_stop is not None and should_stop():
                cancelled = True
                break
            if not order:
                order = list(rng.permutation(len(train)))
            slot = order.pop()
            i = train[slot]
            kf = kfs[i]
            sh_deg = min(c.sh_degree, step // 500)
            out = gs.render(kf.camera, backend=c.backend, sh_degree=sh_deg, background=background)
            loss = photometric_loss(out.rgb, targets[i], ssim_lambda=c.loss.ssim_lambda, gamma=c.loss.gamma)
            depth, normals, sky = priors.get(i, kf) if uses_priors else (None, None, None)
            if m.depth_normal_loss:
                not_sky = None if sky is None else torch.from_numpy(~sky)
                if depth is not None:
                    loss = loss + c.loss.depth_weight * depth_loss(out.depth, out.alpha, torch.from_numpy(depth),
                                                                   not_sky)
                if normals is not None:
                    loss = loss + c.loss.normal_weight * normal_loss(out.normal, out.alpha,
                                                                     torch.from_numpy(normals), not_sky)
            strategy.step_pre_backward(out)
            loss.backward()
            if m.multiview:
                loss_mv = self._multiview(gs, kfs, targets, train, slot, rng, sh_deg, background)
                loss = loss + loss_mv.detach() if loss_mv is not None else loss
            ctx = RefineContext(kf, i, depth if m.ground_completion else None,
                                sky if m.sky_decoupling else None, up)
            with torch.no_grad():
                for o in [*opts.values(), *([bg_opt] if c.background == "learned" else [])]:
                    o.step()
                    o.zero_grad(set_to_none=True)
            opts["means"].param_groups[0]["lr"] *= decay
            for k, v in strategy.step_post_backward(gs, opts, state, step, out, ctx).items():
                events[k] = events.get(k, 0) + v
            if c.eval_every and test and step % c.eval_every == 0:
                evaluations.append({"iteration": step, "test_psnr_db": self._heldout_psnr(gs, kfs, test, background)})
                log.info("iteration %d: held-out PSNR %.2f dB", step, evaluations[-1]["test_psnr_db"])
            if step % progress_every == 0 or step == c.iterations:
                now = time.perf_counter()
                p = Progress(step, c.iterations, float(loss.detach()),
                             psnr(out.rgb.detach().clamp(0, 1).numpy(), kf.image), len(gs),
                             (step - it_last) / max(now - t_last, 1e-9))
                t_last, it_last = now, step
                history.append({"iteration": step, "loss": p.loss, "psnr": p.psnr, "gaussians": p.gaussians})
                if progress is not None:
                    progress(p)
        t_end = time.perf_counter()
        sky_mask = (RadarGrowth.sky_mask(state).numpy() if isinstance(strategy, RadarGrowth) and m.sky_decoupling
                    else np.zeros(len(gs), bool))
        opac = gs.opacities().detach().numpy()
        keep = (~sky_mask) & (opac >= c.min_map_opacity)
        means = gs.means.detach().numpy()
        colors = gs.colors().detach().numpy()
        return OptimizedMap(gs, sky_mask, means[keep].astype(np.float64), colors[keep], train, test,
                            priors.describe(), {"setup_s": t_loop - t_start, "optimize_s": t_end - t_loop,
                                                "iterations": float(step), "its_per_s": step / max(t_end - t_loop,
                                                                                                   1e-9)},
                            history, cancelled, background.detach().numpy().copy(), events, evaluations)

    def _heldout_psnr(self, gs: Gaussians, kfs: list[Keyframe], test: list[int], background: torch.Tensor) -> float:
        """The mean PSNR of the held-out views as the gaussians render them now."""
        with torch.no_grad():
            return float(np.mean([psnr(gs.render(kfs[i].camera, backend=self.config.backend,
                                                 background=background.detach()).rgb.clamp(0, 1).numpy(), kfs[i].image)
                                  for i in test]))

    def _multiview(self, gs: Gaussians, kfs, targets, train: list[int], slot: int, rng, sh_deg: int,
                   background: torch.Tensor) -> torch.Tensor | None:
        """Eq. 33's neighbour term: lambda_mvc / |W| sum_w L_c(view t + w), w in {-2L, -L, L, 2L} among the
        training views (a random `multiview_views` of them per iteration), backpropagated view by view."""
        c = self.config
        L = c.loss.multiview_step
        cands = [slot + w for w in (-2 * L, -L, L, 2 * L) if 0 <= slot + w < len(train)]
        if not cands:
            return None
        pick = rng.choice(len(cands), min(c.loss.multiview_views, len(cands)), replace=False)
        total = None
        for p in pick:
            j = train[cands[p]]
            out = gs.render(kfs[j].camera, backend=c.backend, sh_degree=sh_deg, background=background)
            lv = c.loss.multiview_lambda / len(pick) * photometric_loss(
                out.rgb, targets[j], ssim_lambda=c.loss.ssim_lambda, gamma=c.loss.gamma)
            lv.backward()
            total = lv.detach() if total is None else total + lv.detach()
        return total

    def render_views(self, result: OptimizedMap, keyframes: list[Keyframe], indices: list[int]
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(rendered, real) image pairs at the render resolution for keyframes `indices`."""
        pairs = []
        with torch.no_grad():
            for i in indices:
                kf = keyframes[i].resized(self.config.width)
                bg = None if result.background is None else torch.from_numpy(result.background)
                out = result.gaussians.render(kf.camera, backend=self.config.backend, background=bg)
                pairs.append((out.rgb.clamp(0, 1).numpy(), kf.image))
        return pairs
