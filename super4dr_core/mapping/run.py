"""One map-optimization job: optimize, evaluate, export. Shared by `super4dr optimize` and the map-optimizer node.

The output folder holds gaussians.ply (3DGS layout), dense_map.ply (coloured centres of the non-sky gaussians),
radar_map.ply (the input), renders/ (held-out views: rendered | real), metrics.json and config.yaml; with pose
refinement, keyframe_poses_refined.tum and keyframe_poses_input.tum (T_world_camera of every keyframe, TUM).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from copy import deepcopy
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from super4dr_core.config import to_dict
from super4dr_core.eval.images import psnr, ssim
from super4dr_core.eval.maps import evaluate_maps_in_views
from super4dr_core.io.ply import write_points_colors_ply, write_points_ply
from super4dr_core.io.trajectory_files import write_tum
from super4dr_core.mapping.config import ABLATION_STEPS, MapOptimizerConfig
from super4dr_core.mapping.export import write_gaussians_ply, write_png
from super4dr_core.mapping.inputs import MappingInput
from super4dr_core.mapping.optimizer import MapOptimizer, OptimizedMap, Progress
from super4dr_core.mapping.poses import pose_errors
from super4dr_core.types import Trajectory

__all__ = ["ablation", "evaluate", "format_ablation", "optimize_and_export"]

log = logging.getLogger(__name__)


def evaluate(result: OptimizedMap, inp: MappingInput, optimizer: MapOptimizer) -> dict[str, Any]:
    """Map metrics of the raw and the optimized map against the reference, all three cropped alike to what the
    views show (inside a frustum, up to `inp.eval_depth_m`), rendering metrics on the held-out views."""
    out: dict[str, Any] = {"gaussians": len(result.gaussians), "sky_gaussians": int(result.sky.sum()),
                           "dense_points": len(result.dense_points), "radar_points": len(inp.points),
                           "keyframes": len(inp.keyframes), "train_views": len(result.train_indices),
                           "test_views": len(result.test_indices), "priors": result.priors,
                           "events": result.events, "timings": result.timings}
    if inp.reference is not None and len(result.dense_points):
        maps = evaluate_maps_in_views({"map_raw": inp.points, "map_optimized": result.dense_points}, inp.reference,
                                      [k.camera for k in inp.keyframes], max_depth_m=inp.eval_depth_m,
                                      threshold_m=inp.fscore_threshold_m)
        out.update({k: v.as_dict() for k, v in maps.items()})
    if result.test_indices:
        out["test_psnr_db"], out["test_ssim"] = _scores(optimizer.render_views(result, inp.keyframes,
                                                                               result.test_indices))
        if optimizer.config.heldout_align.iterations > 0 and not result.cancelled:  # a cancel returns promptly
            out.update(_aligned_metrics(result, inp, optimizer))
    if result.evaluations:
        out["evaluations"] = result.evaluations
    if inp.reference_poses is not None and len(inp.reference_poses) == len(inp.keyframes):
        out["keyframe_pose_error"] = {k: pose_errors(v, inp.reference_poses)
                                      for k, v in keyframe_poses(result, inp.keyframes).items()}
    train = optimizer.render_views(result, inp.keyframes, result.train_indices[:: max(1, len(result.train_indices)
                                                                                        // 10)])
    out["train_psnr_db"] = float(np.mean([psnr(a, b) for a, b in train]))
    return out


def _aligned_metrics(result: OptimizedMap, inp: MappingInput, optimizer: MapOptimizer) -> dict[str, Any]:
    """The held-out views' PSNR / SSIM after their test-time pose alignment (`config.heldout_align`), the
    corrections it made and, with a ground truth, the held-out poses' error before and after it (in the frame the
    keyframes are posed in, as `keyframe_pose_error`: with odometry poses the absolute error is unaligned)."""
    test = result.test_indices
    aligned = optimizer.align_views(result, inp.keyframes, test)
    psnr_db, ssim_v = _scores(optimizer.render_views(result, inp.keyframes, test, viewmats=aligned))
    given = np.stack([np.linalg.inv(optimizer.viewmat(result, inp.keyframes, i)) for i in test])
    aligned_wc = np.linalg.inv(aligned)  # T_world_camera, as `given`
    moved = pose_errors(aligned_wc, given)
    out: dict[str, Any] = {"test_psnr_aligned_db": psnr_db, "test_ssim_aligned": ssim_v,
                           "heldout_alignment": {"iterations": optimizer.config.heldout_align.iterations,
                                                 "translation_rmse_m": moved["translation_rmse_m"],
                                                 "rotation_mean_deg": moved["rotation_mean_deg"]}}
    if inp.reference_poses is not None and len(inp.reference_poses) == len(inp.keyframes):
        ref = inp.reference_poses[test]
        out["heldout_alignment"]["pose_error"] = {"given": pose_errors(given, ref),
                                                  "aligned": pose_errors(aligned_wc, ref)}
    return out


def _scores(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """Mean PSNR (dB) and SSIM of (rendered, real) image pairs."""
    return float(np.mean([psnr(a, b) for a, b in pairs])), float(np.mean([ssim(a, b) for a, b in pairs]))


def keyframe_poses(result: OptimizedMap, keyframes: list) -> dict[str, np.ndarray]:
    """T_world_camera (K, 4, 4) of every keyframe as given ("input") and, after pose refinement, as refined."""
    poses = {"input": np.stack([k.camera.T_world_camera for k in keyframes])}
    if result.viewmats is not None:
        poses["refined"] = np.linalg.inv(result.viewmats)
    return poses


def optimize_and_export(inp: MappingInput, config: MapOptimizerConfig, out_dir: str | Path, *,
                        progress: Callable[[Progress], None] | None = None,
                        should_stop: Callable[[], bool] | None = None, renders: int = 8
                        ) -> tuple[dict[str, Any], OptimizedMap]:
    """Run one optimization of `inp`, write the output folder, return the metrics (also in metrics.json) and the
    optimized map."""
    out = Path(out_dir)
    (out / "renders").mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    optimizer = MapOptimizer(config)
    result = optimizer.run(inp.points, inp.keyframes, progress=progress, should_stop=should_stop)
    metrics = evaluate(result, inp, optimizer)
    metrics["cancelled"] = result.cancelled
    write_gaussians_ply(out / "gaussians.ply", result.gaussians.numpy())
    write_points_colors_ply(out / "dense_map.ply", result.dense_points, result.dense_colors)
    write_points_ply(out / "radar_map.ply", inp.points)
    if result.viewmats is not None:
        stamps = [k.stamp_ns for k in inp.keyframes]
        for name, poses in keyframe_poses(result, inp.keyframes).items():
            write_tum(Trajectory(stamps, poses), out / f"keyframe_poses_{name}.tum")
    views = result.test_indices or result.train_indices
    pick = views[:: max(1, len(views) // max(renders, 1))][:renders]
    for i, (rendered, real) in zip(pick, optimizer.render_views(result, inp.keyframes, pick), strict=True):
        write_png(out / "renders" / f"view_{i:04d}.png", np.concatenate([rendered, real], 1))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics, result


def ablation(inp: MappingInput, config: MapOptimizerConfig, out_dir: str | Path, *,
             progress_factory: Callable[[str], Callable[[Progress], None] | None] | None = None
             ) -> list[dict[str, Any]]:
    """The paper's module ablation: the baseline (Vanilla3DGS), then each module added in turn (equal iterations,
    initialization and seed). Each row's outputs go to out_dir/<row>/."""
    rows = []
    for step in ABLATION_STEPS:
        cfg = deepcopy(config)
        cfg.strategy = "vanilla" if step == "baseline" else "radar"
        cfg.modules = MapOptimizerConfig.ablation(step)
        m, _ = optimize_and_export(inp, cfg, Path(out_dir) / step,
                                   progress=progress_factory(step) if progress_factory else None)
        rows.append({"row": step, **m})
    return rows


_LABELS = {"baseline": "baseline (3DGS)", "ground_completion": "+ ground completion", "nb_pruning": "+ NB pruning",
           "ga_densification": "+ GA densification", "sky_decoupling": "+ sky decoupling",
           "depth_normal_loss": "+ depth & normal loss", "multiview": "+ multi-view"}


def format_ablation(rows: list[dict[str, Any]]) -> str:
    """A markdown table of the ablation rows."""
    head = "| modules | F-score | Chamfer (m) | MHD (m) | PSNR (dB) | SSIM | gaussians | map points | it/s |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        m = r.get("map_optimized", {})
        lines.append(f"| {_LABELS.get(r['row'], r['row'])} | {m.get('fscore', float('nan')):.3f} | "
                     f"{m.get('chamfer_m', float('nan')):.3f} | {m.get('mhd_m', float('nan')):.3f} | "
                     f"{r.get('test_psnr_db', float('nan')):.2f} | {r.get('test_ssim', float('nan')):.3f} | "
                     f"{r['gaussians']} | {r['dense_points']} | {r['timings']['its_per_s']:.2f} |")
    if rows and "map_raw" in rows[0]:
        raw = rows[0]["map_raw"]
        lines.append(f"| (radar map, input) | {raw['fscore']:.3f} | {raw['chamfer_m']:.3f} | {raw['mhd_m']:.3f} | "
                     f"| | | {rows[0]['radar_points']} | |")
    return "\n".join(lines)

