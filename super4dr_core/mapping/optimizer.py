"""MapOptimizer: a sparse radar map plus posed images in, dense gaussians and a dense map out (Sec. IV)."""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import torch

from super4dr_core.camera import Camera
from super4dr_core.errors import Super4DRError
from super4dr_core.eval.images import psnr
from super4dr_core.mapping import ops
from super4dr_core.mapping.config import MapOptimizerConfig
from super4dr_core.mapping.gaussians import Gaussians, Keyframe, init_gaussians
from super4dr_core.mapping.losses import depth_loss, normal_loss, photometric_loss
from super4dr_core.mapping.poses import PoseCorrections, align_view, view_loss
from super4dr_core.mapping.priors import PriorSet, ViewPriors, build_priors
from super4dr_core.mapping.strategy import (
    RadarGrowth,
    RefineContext,
    Vanilla3DGS,
    make_strategy,
)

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


@dataclass(kw_only=True)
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
    viewmats: np.ndarray | None = None  # (K, 4, 4) refined T_camera_world of every keyframe (pose refinement on)
    scene_scale: float = 1.0  # the length unit of the relative thresholds and of the pose corrections


@dataclass(kw_only=True)
class _Run:
    """One optimization run's state: set up by `_setup`, advanced by `_step`, read by `_result`."""

    kfs: list[Keyframe]  # resized to the config's width
    train: list[int]
    test: list[int]
    targets: list[torch.Tensor]
    coarse_kfs: list[Keyframe]  # resized to the coarse-to-fine schedule's width (the same as kfs when it is off)
    coarse_targets: list[torch.Tensor]
    coarse_until: int  # the last iteration at the coarse width (0: none)
    priors: PriorSet
    uses_priors: bool  # whether any module asks them
    up: np.ndarray
    gs: Gaussians
    opts: dict[str, torch.optim.Optimizer]  # per gaussian parameter (the strategy prunes and grows them)
    background: torch.Tensor
    bg_opt: torch.optim.Optimizer | None  # the learned background's
    strategy: Vanilla3DGS
    state: dict
    poses: PoseCorrections | None  # the keyframes' pose corrections (None: off)
    rng: np.random.Generator
    scale: float  # scene scale
    decay: float  # of the means' learning rate per iteration
    t_start: float
    t_loop: float
    t_last: float
    it_last: int = 0
    step: int = 0
    cancelled: bool = False
    order: list[int] = field(default_factory=list)
    history: list[dict[str, float]] = field(default_factory=list)
    evaluations: list[dict[str, float]] = field(default_factory=list)
    events: dict[str, int] = field(default_factory=dict)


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

    def coarse_until(self) -> int:
        """The last iteration of the coarse-to-fine schedule's coarse width (0: the schedule is off)."""
        c = self.config.coarse_to_fine
        if not 0 < c.width < self.config.width:
            return 0
        return int(round(c.fraction * self.config.iterations))

    def split(self, n: int) -> tuple[list[int], list[int]]:
        h = self.config.holdout_every
        test = [i for i in range(n) if h and i % h == h - 1]
        train = [i for i in range(n) if i not in set(test)]
        return train, test

    def run(self, points: np.ndarray, keyframes: list[Keyframe], *, priors: PriorSet | None = None,
            progress: Callable[[Progress], None] | None = None, should_stop: Callable[[], bool] | None = None,
            progress_every: int = 10) -> OptimizedMap:
        """Optimize gaussians initialised from `points` (N, 3) against the keyframes' images; `priors`: built from
        the config (and the points) when None."""
        run = self._setup(points, keyframes, priors)
        for step in range(1, self.config.iterations + 1):
            run.step = step
            if should_stop is not None and should_stop():
                run.cancelled = True
                break
            self._step(run, step, progress, progress_every)
        return self._result(run)

    def _setup(self, points: np.ndarray, keyframes: list[Keyframe], priors: PriorSet | None) -> _Run:
        c = self.config
        if not keyframes:
            raise Super4DRError("map optimization needs at least one keyframe")
        if c.threads > 0:
            torch.set_num_threads(c.threads)
            numba.set_num_threads(min(c.threads, numba.config.NUMBA_NUM_THREADS))
        torch.manual_seed(c.seed)
        t_start = time.perf_counter()
        kfs = [kf.resized(c.width) for kf in keyframes]
        targets = [torch.from_numpy(kf.image) for kf in kfs]
        coarse_until = self.coarse_until()
        coarse_kfs = [kf.resized(c.coarse_to_fine.width) for kf in kfs] if coarse_until else kfs
        coarse_targets = [torch.from_numpy(kf.image) for kf in coarse_kfs] if coarse_until else targets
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
        lrs = {"means": c.lr_means * scale, "scales": c.lr_scales, "quats": c.lr_quats,
               "opacities": c.lr_opacities, "sh0": c.lr_sh, "shN": c.lr_sh / 20.0}
        opts = ops.make_optimizers(gs, lrs)
        background = torch.full((gs.channels,), 1.0 if c.background == "white" else 0.0)
        bg_opt = None
        if c.background == "learned":
            background = torch.nn.Parameter(torch.full((gs.channels,), 0.5))
            bg_opt = torch.optim.Adam([background], lr=1e-2)
        strategy = self.strategy()
        state = strategy.initialize_state(len(gs), scale)
        poses = PoseCorrections(len(kfs), train, scale, c.poses, c.iterations) if c.poses.enabled else None
        t_loop = time.perf_counter()
        return _Run(kfs=kfs, train=train, test=test, targets=targets, coarse_kfs=coarse_kfs,
                    coarse_targets=coarse_targets, coarse_until=coarse_until,
                    priors=priors, uses_priors=uses_priors, up=up, gs=gs, opts=opts, background=background,
                    bg_opt=bg_opt,
                    strategy=strategy, state=state, poses=poses, rng=np.random.default_rng(c.seed), scale=scale,
                    decay=0.01 ** (1.0 / max(c.iterations, 1)), t_start=t_start, t_loop=t_loop, t_last=t_loop)

    def _step(self, run: _Run, step: int, progress: Callable[[Progress], None] | None, progress_every: int) -> None:
        """One iteration: a training view's losses, the optimizers' step, the strategy's refinement, and the
        held-out evaluation / progress report when they are due."""
        c = self.config
        m = c.active_modules()
        gs = run.gs
        if not run.order:
            run.order = list(run.rng.permutation(len(run.train)))
        slot = run.order.pop()
        i = run.train[slot]
        kfs, targets = (run.coarse_kfs, run.coarse_targets) if step <= run.coarse_until else (run.kfs, run.targets)
        kf = kfs[i]
        sh_deg = min(c.sh_degree, step // 500)
        refine = run.poses is not None and run.poses.active(step)
        viewmat = run.poses.viewmat(i, kf.camera) if refine else None
        out = gs.render(kf.camera, backend=c.backend, sh_degree=sh_deg, background=run.background, viewmat=viewmat,
                        geometry=m.depth_normal_loss)
        loss = photometric_loss(out.rgb, targets[i], ssim_lambda=c.loss.ssim_lambda, gamma=c.loss.gamma)
        if refine:
            loss = loss + run.poses.regularization([i])
        # the sky's parallax test looks at the training views around this one (never at a held-out view)
        near = [kfs[run.train[s]] for s in (slot - 2, slot - 1, slot + 1, slot + 2) if 0 <= s < len(run.train)]
        view = run.priors.get(i, kf, near) if run.uses_priors else ViewPriors()
        if m.depth_normal_loss:
            not_sky = None if view.sky is None else torch.from_numpy(~view.sky)
            if view.depth is not None:
                loss = loss + c.loss.depth_weight * depth_loss(out.depth, out.alpha, torch.from_numpy(view.depth),
                                                               not_sky)
            if view.normals is not None:
                loss = loss + c.loss.normal_weight * normal_loss(out.normal, out.alpha,
                                                                 torch.from_numpy(view.normals), not_sky)
        run.strategy.step_pre_backward(out)
        loss.backward()
        if m.multiview:
            mv_kfs, mv_targets = ((run.coarse_kfs, run.coarse_targets) if c.loss.multiview_coarse and run.coarse_until
                                  else (kfs, targets))
            loss_mv = self._multiview(gs, mv_kfs, mv_targets, run.train, slot, run.rng, sh_deg, run.background,
                                      run.poses if refine else None)
            loss = loss + loss_mv.detach() if loss_mv is not None else loss
        if refine:  # the strategy's geometry (ground completion, sky votes) sees the view where it is rendered
            kf = copy.copy(kf)
            kf.camera = Camera(kf.camera.K, viewmat.detach().double().numpy(), kf.camera.width, kf.camera.height)
        ctx = RefineContext(kf, i, view.depth if m.ground_completion else None,
                            view.sky if m.sky_decoupling else None, run.up)
        with torch.no_grad():
            for o in [*run.opts.values(), *([run.bg_opt] if run.bg_opt is not None else [])]:
                o.step()
                o.zero_grad(set_to_none=True)
            if refine:
                run.poses.step()
        run.opts["means"].param_groups[0]["lr"] *= run.decay
        for k, v in run.strategy.step_post_backward(gs, run.opts, run.state, step, out, ctx).items():
            run.events[k] = run.events.get(k, 0) + v
        if c.eval_every and run.test and step % c.eval_every == 0:
            viewmats = None if run.poses is None else run.poses.refined_viewmats([k.camera for k in run.kfs])
            run.evaluations.append({"iteration": step, "test_psnr_db": self._heldout_psnr(
                gs, run.kfs, run.test, run.background, viewmats)})
            log.info("iteration %d: held-out PSNR %.2f dB", step, run.evaluations[-1]["test_psnr_db"])
        if step % progress_every == 0 or step == c.iterations:
            now = time.perf_counter()
            p = Progress(step, c.iterations, float(loss.detach()),
                         psnr(out.rgb.detach().clamp(0, 1).numpy(), kf.image), len(gs),
                         (step - run.it_last) / max(now - run.t_last, 1e-9))
            run.t_last, run.it_last = now, step
            run.history.append({"iteration": step, "loss": p.loss, "psnr": p.psnr, "gaussians": p.gaussians})
            if progress is not None:
                progress(p)

    def _result(self, run: _Run) -> OptimizedMap:
        """The dense map: centres and colours of the opaque gaussians that are not sky."""
        c = self.config
        t_end = time.perf_counter()
        gs = run.gs
        sky_mask = (RadarGrowth.sky_mask(run.state).numpy()
                    if isinstance(run.strategy, RadarGrowth) and c.active_modules().sky_decoupling
                    else np.zeros(len(gs), bool))
        keep = (~sky_mask) & (gs.opacities().detach().numpy() >= c.min_map_opacity)
        optimize_s = t_end - run.t_loop
        return OptimizedMap(
            gaussians=gs, sky=sky_mask, dense_points=gs.means.detach().numpy()[keep].astype(np.float64),
            dense_colors=gs.colors().detach().numpy()[keep], train_indices=run.train, test_indices=run.test,
            priors=run.priors.describe(),
            timings={"setup_s": run.t_loop - run.t_start, "optimize_s": optimize_s, "iterations": float(run.step),
                     "its_per_s": run.step / max(optimize_s, 1e-9)},
            history=run.history, cancelled=run.cancelled, background=run.background.detach().numpy().copy(),
            events=run.events, evaluations=run.evaluations,
            viewmats=None if run.poses is None else run.poses.refined_viewmats([k.camera for k in run.kfs]),
            scene_scale=run.scale)

    def _heldout_psnr(self, gs: Gaussians, kfs: list[Keyframe], test: list[int], background: torch.Tensor,
                      viewmats: np.ndarray | None = None) -> float:
        """The mean PSNR of the held-out views as the gaussians render them now (at `viewmats`, when given)."""
        with torch.no_grad():
            return float(np.mean([psnr(gs.render(
                kfs[i].camera, backend=self.config.backend, background=background.detach(), geometry=False,
                viewmat=None if viewmats is None else torch.from_numpy(viewmats[i]).float()).rgb.clamp(0, 1).numpy(),
                kfs[i].image) for i in test]))

    def _multiview(self, gs: Gaussians, kfs, targets, train: list[int], slot: int, rng, sh_deg: int,
                   background: torch.Tensor, poses: PoseCorrections | None = None) -> torch.Tensor | None:
        """Eq. 33's neighbour term: lambda_mvc / |W| sum_w L_c(view t + w), w in {-2L, -L, L, 2L} among the
        training views (a random `multiview_views` of them per iteration), backpropagated view by view (into the
        neighbours' pose corrections too, when `poses`)."""
        c = self.config
        L = c.loss.multiview_step
        cands = [slot + w for w in (-2 * L, -L, L, 2 * L) if 0 <= slot + w < len(train)]
        if not cands:
            return None
        pick = rng.choice(len(cands), min(c.loss.multiview_views, len(cands)), replace=False)
        total = None
        for p in pick:
            j = train[cands[p]]
            viewmat = None if poses is None else poses.viewmat(j, kfs[j].camera)
            out = gs.render(kfs[j].camera, backend=c.backend, sh_degree=sh_deg, background=background,
                            viewmat=viewmat, geometry=False)
            lv = c.loss.multiview_lambda / len(pick) * photometric_loss(
                out.rgb, targets[j], ssim_lambda=c.loss.ssim_lambda, gamma=c.loss.gamma)
            if poses is not None:
                lv = lv + poses.regularization([j])
            lv.backward()
            total = lv.detach() if total is None else total + lv.detach()
        return total

    def render_views(self, result: OptimizedMap, keyframes: list[Keyframe], indices: list[int],
                     viewmats: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """(rendered, real) image pairs at the render resolution for keyframes `indices`, at `viewmats` (one
        T_camera_world per index) when given, else at the refined poses when the run refined them, else at the
        keyframes' own."""
        pairs = []
        bg = self._background(result)
        with torch.no_grad():
            for j, i in enumerate(indices):
                kf = keyframes[i].resized(self.config.width)
                vm = viewmats[j] if viewmats is not None else self.viewmat(result, keyframes, i)
                out = result.gaussians.render(kf.camera, backend=self.config.backend, background=bg,
                                              viewmat=torch.from_numpy(vm).float(), geometry=False)
                pairs.append((out.rgb.clamp(0, 1).numpy(), kf.image))
        return pairs

    @staticmethod
    def _background(result: OptimizedMap) -> torch.Tensor | None:
        return None if result.background is None else torch.from_numpy(result.background)

    @staticmethod
    def viewmat(result: OptimizedMap, keyframes: list[Keyframe], i: int) -> np.ndarray:
        """Keyframe i's T_camera_world as the run left it (refined, when it refined the poses)."""
        return result.viewmats[i] if result.viewmats is not None else keyframes[i].camera.viewmat

    def align_views(self, result: OptimizedMap, keyframes: list[Keyframe], indices: list[int]) -> np.ndarray:
        """(len(indices), 4, 4) T_camera_world of keyframes `indices` aligned to their images with the map frozen
        (`config.heldout_align`, coarse to fine; see `poses.align_view`), each from its pose as the run left it and
        kept there when the aligned pose renders its image worse (the loss at the render width)."""
        c = self.config
        a = c.heldout_align
        fine = min(a.fine_iterations, a.iterations) if 0 < a.width < c.width else a.iterations
        stages = [(a.width, a.iterations - fine), (c.width, fine)]
        gs = result.gaussians
        bg = self._background(result)
        frozen = {"means": gs.means.detach(), "quats": gs.params["quats"].detach(), "scales": gs.scales().detach(),
                  "opacities": gs.opacities().detach()}
        kw = {"backend": c.backend, "background": bg, "ssim_lambda": c.loss.ssim_lambda, "gamma": c.loss.gamma}
        out = []
        for i in indices:
            frozen["colors"] = gs.colors(keyframes[i].camera.position).detach()
            given = vm = self.viewmat(result, keyframes, i)
            for width, steps in stages:
                if steps:
                    kf = keyframes[i].resized(width)
                    vm = align_view(frozen, kf.camera, kf.image, vm, result.scene_scale, a, iterations=steps, **kw)
            kf = keyframes[i].resized(c.width)
            target = torch.from_numpy(np.ascontiguousarray(kf.image, np.float32))
            with torch.no_grad():
                worse = (view_loss(frozen, kf.camera, target, torch.from_numpy(vm).float(), **kw)
                         >= view_loss(frozen, kf.camera, target, torch.from_numpy(given).float(), **kw))
            out.append(given if worse else vm)
        return np.stack(out) if out else np.zeros((0, 4, 4))
