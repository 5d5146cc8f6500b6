"""Benchmark of the map optimizer: RadarGrowth vs Vanilla3DGS, speed, convergence.

    python bench/bench_mapping.py [--iterations 1000] [--quality] [--speed] [--convergence] [--out out/bench]

--quality      RadarGrowth vs Vanilla3DGS with equal iterations, initialization and seed, on the simulated street
               (the demo recording: 30 s, every 3rd image, ground-truth poses, every 8th keyframe held out) and on
               LLFF fern (the SfM cloud thinned to 3% + noise as the initial map, the full cloud as reference).
               Targets: F-score >= 1.5x, Chamfer <= 0.75x, held-out PSNR >= +2 dB.
--speed        iterations/s of the optimizer loop (numba) at 50k gaussians x 160x120 and 100k x 320x240 (issue
               22's target: >= 4 it/s with the 3DGS loss, >= 1.5 with RadarGrowth's), peak memory (<= 2 GB).
--ablation     the paper's module table (baseline, then each module added in turn) on --scene street (default) or
               fern.
--ceiling      fern initialized from its reference (the full SfM cloud): the F-score, Chamfer and PSNR a map reaches
               from a perfect initialization, as ratios to Vanilla3DGS from the thinned map (what the targets compare).
--convergence  a 50k-gaussian, 50-view optimization (time; target <= 10 min) and a 4x longer one (PSNR within 1 dB);
               --multipliers 1 runs the first only (make bench-mapping-convergence: --iterations 1500, the default).
               Held-out PSNR every --eval-every iterations: the gap is given to the long run's end and to its best
               point.
--odometry-poses  issue 22's targets: the demo's job (the node's keyframe spacing, 60 keyframes, 400 iterations, 120k
               gaussians, RadarGrowth at the node's 320x240 with its coarse-to-fine schedule) on the demo recording and
               a second seed (--seeds), from the odometry's poses (--registration: planar, as the demo's odom_node;
               6dof, the node's default) and from the ground truth; maps compared with the reference after the
               trajectory's rigid alignment, as in the demo. Targets: F >= 1.5x the radar map's and >= 0.9x the
               ground-truth-pose run's, held-out PSNR within 1 dB of it (given both at the held-out views' given poses
               and with each aligned to its image, the map frozen: `heldout_align`).
With no selection, --quality and --speed run. Results: out/bench/mapping_*.json.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from super4dr_core.config import from_dict
from super4dr_core.mapping.config import MapOptimizerConfig
from super4dr_core.mapping.inputs import load_llff, load_recording
from super4dr_core.mapping.optimizer import MapOptimizer
from super4dr_core.mapping.priors import build_priors
from super4dr_core.mapping.run import evaluate

FERN = Path(__file__).resolve().parents[2] / "shared" / "data" / "llff_fern" / "data" / "nerf_llff_data" / "fern"


def street_input():
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.record import cached_recording

    rec, _ = cached_recording("out/demo/cache", from_dict(SimConfig, {}), progress=True)
    return load_recording(rec, poses="ground_truth", every=3)


# --quality, --convergence, --ablation and --ceiling render at 160 px (their recorded results, docs/mapping.md); the
# node's default (--odometry-poses, the demo's job) is 320 with the coarse-to-fine schedule
FIXED_WIDTH = {"width": 160}


def run(inp, overrides: dict) -> dict:
    cfg = from_dict(MapOptimizerConfig, {**FIXED_WIDTH, **overrides})
    opt = MapOptimizer(cfg)
    res = opt.run(inp.points, inp.keyframes)
    m = evaluate(res, inp, opt)
    print(f"  {overrides.get('strategy', 'radar'):8s} F {m.get('map_optimized', {}).get('fscore', float('nan')):.3f} "
          f"CD {m.get('map_optimized', {}).get('chamfer_m', float('nan')):.3f} PSNR {m.get('test_psnr_db', 0):.2f} "
          f"gaussians {m['gaussians']} {m['timings']['its_per_s']:.2f} it/s", flush=True)
    return m


def versus(m: dict, base: dict) -> dict:
    """What the targets compare: the F-score and Chamfer ratios and the held-out PSNR gain of `m` over `base`."""
    a, b = m["map_optimized"], base["map_optimized"]
    return {"fscore_ratio": a["fscore"] / max(b["fscore"], 1e-9),
            "chamfer_ratio": a["chamfer_m"] / max(b["chamfer_m"], 1e-9),
            "psnr_gain_db": m["test_psnr_db"] - base["test_psnr_db"]}


# each scene's input and the options it needs (fern's up is -y: LLFF's camera convention)
SCENES = {"street": (street_input, {}), "fern": (lambda: load_llff(FERN), {"up": [0.0, -1.0, 0.0]})}


def quality(iterations: int) -> dict:
    out = {}
    for name, (load, extra) in SCENES.items():
        if name == "fern" and not FERN.exists():
            print("fern: skipped (../shared/data/llff_fern absent)")
            continue
        inp = load()
        print(f"{name}: {len(inp.points)} map points, {len(inp.keyframes)} keyframes", flush=True)
        rows = {s: run(inp, {"iterations": iterations, "strategy": s, **extra}) for s in ("vanilla", "radar")}
        v, r = rows["vanilla"], rows["radar"]
        out[name] = {"vanilla": v, "radar": r, "raw": v.get("map_raw"), **versus(r, v)}
        print(f"{name}: F-score x{out[name]['fscore_ratio']:.2f} (>= 1.5), Chamfer x{out[name]['chamfer_ratio']:.2f} "
              f"(<= 0.75), PSNR {out[name]['psnr_gain_db']:+.2f} dB (>= +2)", flush=True)
    return out


def demo_job(seed: int, poses: str, registration: str, refine_poses: bool = True) -> dict:
    """The demo's map job offline (map_optimizer_node's optimizer defaults and the demo's job) on the street of `seed`
    (30 s): odometry ("planar" or "6dof" registration) or ground-truth poses; the raw and optimized maps against the
    reference moved into the odometry frame. `refine_poses`: with the node's keyframe pose refinement
    (`poses.enabled`, rotation only)."""
    from super4dr_core.eval.maps import evaluate_maps_in_views
    from super4dr_core.eval.trajectory import world_in_odom
    from super4dr_core.geometry import transform_points
    from super4dr_core.io.trajectory_files import read_tum
    from super4dr_core.mapping.config import GatherConfig
    from super4dr_core.mapping.inputs import recording_config
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.record import cached_recording
    from super4dr_ros.config import node_optimizer_config
    from super4dr_ros.demo import DEMO_JOB

    rec, _ = cached_recording("out/demo/cache", from_dict(SimConfig, {"seed": seed}), progress=True)
    config = recording_config(rec, planar=registration == "planar")
    inp = load_recording(rec, poses=poses, config=config, keyframes=GatherConfig(),
                         max_keyframes=DEMO_JOB["max_keyframes"])
    cfg = from_dict(MapOptimizerConfig, {"iterations": DEMO_JOB["iterations"],
                                         "max_gaussians": DEMO_JOB["max_gaussians"],
                                         "poses": {"enabled": refine_poses}}, base=node_optimizer_config())
    opt = MapOptimizer(cfg)
    res = opt.run(inp.points, inp.keyframes)
    m = evaluate(res, inp, opt)
    T = world_in_odom(read_tum(Path(rec) / "ground_truth.tum"), inp.trajectory)
    maps = evaluate_maps_in_views({"raw": inp.points, "optimized": res.dense_points},
                                  transform_points(T, inp.reference), [k.camera for k in inp.keyframes],
                                  max_depth_m=inp.eval_depth_m, threshold_m=inp.fscore_threshold_m)
    out = {"fscore_raw": maps["raw"].fscore, "fscore": maps["optimized"].fscore,
           "chamfer_m": maps["optimized"].chamfer_m, "test_psnr_db": m["test_psnr_db"],
           "test_psnr_aligned_db": m["test_psnr_aligned_db"], "heldout_alignment": m["heldout_alignment"],
           "its_per_s": m["timings"]["its_per_s"], "gaussians": m["gaussians"]}
    print(f"  seed {seed} {poses if poses == 'ground_truth' else registration + ' odometry'}: radar map F "
          f"{out['fscore_raw']:.3f}, optimized F {out['fscore']:.3f} (Chamfer {out['chamfer_m']:.3f} m), PSNR "
          f"{out['test_psnr_db']:.2f} dB at the given poses, {out['test_psnr_aligned_db']:.2f} dB aligned, "
          f"{out['its_per_s']:.2f} it/s", flush=True)
    return out


def odometry_poses(seeds: list[int], registrations: list[str], refine_poses: bool = True) -> dict:
    """The demo's job from ground-truth poses and from each registration's odometry (`refine_poses`: the odometry
    runs with the keyframe pose refinement, as map_optimizer_node's default; the ground-truth-pose run, the
    reference, without it) on each street seed, against issue 22's targets."""
    out = {}
    for seed in seeds:
        gt = demo_job(seed, "ground_truth", "6dof", refine_poses=False)
        row = {"ground_truth": gt}
        for reg in registrations:
            o = demo_job(seed, "odometry", reg, refine_poses=refine_poses)
            o.update({"vs_radar_map": o["fscore"] / max(o["fscore_raw"], 1e-9),
                      "vs_ground_truth_poses": o["fscore"] / max(gt["fscore"], 1e-9),
                      "psnr_gap_db": gt["test_psnr_db"] - o["test_psnr_db"],
                      "psnr_gap_aligned_db": gt["test_psnr_aligned_db"] - o["test_psnr_aligned_db"]})
            row[reg] = o
            print(f"seed {seed}, {reg} odometry: F x{o['vs_radar_map']:.2f} the radar map's (>= 1.5), "
                  f"x{o['vs_ground_truth_poses']:.2f} the ground-truth-pose run's (>= 0.9), PSNR "
                  f"{o['psnr_gap_db']:.2f} dB below it at the given poses, {o['psnr_gap_aligned_db']:.2f} dB with "
                  "the held-out poses aligned (<= 1)", flush=True)
        out[f"seed_{seed}"] = row
    return out


def fifty_k(inp, n: int = 50_000, seed: int = 0) -> np.ndarray:
    """The map's points, jittered copies up to n (a map the size of a densified one)."""
    rng = np.random.default_rng(seed)
    pts = inp.points
    extra = pts[rng.integers(0, len(pts), n - len(pts))] + rng.normal(0, 0.1, (n - len(pts), 3))
    return np.vstack([pts, extra])[:n]


def speed(iterations: int = 60) -> dict:
    """it/s of the optimizer loop (refinement off) with the 3DGS loss and with RadarGrowth's, at 50k gaussians x
    160x120 and at issue 22's target size, 100k x 320x240."""
    inp = street_input()
    out = {}
    for n, width in ((50_000, 160), (100_000, 320)):
        pts = fifty_k(inp, n)
        # at `width` throughout (no coarse-to-fine schedule): the speed of one resolution
        base = {"iterations": iterations, "width": width, "coarse_to_fine": {"fraction": 0.0},
                "densify": {"refine_start_iter": 10**9}}
        opt = MapOptimizer(from_dict(MapOptimizerConfig, {**base, "strategy": "vanilla"}))
        opt.run(pts, inp.keyframes[:10])  # warm-up: numba compiles or loads its cache
        its = opt.run(pts, inp.keyframes).timings["its_per_s"]
        its_r = MapOptimizer(from_dict(MapOptimizerConfig, base)).run(pts, inp.keyframes).timings["its_per_s"]
        # steady state: every view's priors already built (a run visits each view's first time once), the
        # ground and sky completion (growth at a view's first visit) off, so the map stays at n gaussians
        steady = {**base, "densify": {**base["densify"], "ground_stop_iter": 0}}
        train = MapOptimizer(from_dict(MapOptimizerConfig, base)).split(len(inp.keyframes))[0]
        priors = build_priors(pts, np.array([0.0, 0.0, 1.0]))
        MapOptimizer(from_dict(MapOptimizerConfig, {**steady, "iterations": len(train)})).run(
            pts, inp.keyframes, priors=priors)  # one epoch: fills the priors' per-view cache
        its_s = MapOptimizer(from_dict(MapOptimizerConfig, steady)).run(pts, inp.keyframes, priors=priors
                                                                         ).timings["its_per_s"]
        peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        height = width * 3 // 4
        out[f"{n // 1000}k_{width}x{height}"] = {
            "gaussians": n, "width": width, "height": height, "vanilla_its_per_s": its,
            "radar_its_per_s_with_multiview": its_r, "radar_its_per_s_steady": its_s, "peak_rss_gb": peak_gb}
        print(f"speed: {its:.2f} it/s (3DGS loss), {its_r:.2f} it/s (RadarGrowth losses: + one multi-view render, "
              f"depth, normals; each view's priors and ground completion at its first visit), {its_s:.2f} it/s "
              f"(the same losses in steady state: priors built, no growth) at {n // 1000}k gaussians "
              f"{width}x{height}; peak RSS {peak_gb:.2f} GB", flush=True)
    return out


def convergence(iterations: int, multipliers: tuple[int, ...] = (1, 4), eval_every: int = 250) -> dict:
    inp = street_input()
    kfs = inp.keyframes[:: max(1, len(inp.keyframes) // 50)][:50]
    inp.keyframes = kfs
    inp.points = fifty_k(inp)
    out = {}
    for mult in multipliers:
        t0 = time.perf_counter()
        m = run(inp, {"iterations": iterations * mult, "densify": {"max_gaussians": 60_000}, "eval_every": eval_every})
        curve = m.get("evaluations", [])
        out[f"x{mult}"] = {"seconds": time.perf_counter() - t0, "test_psnr_db": m["test_psnr_db"],
                           "train_psnr_db": m["train_psnr_db"], "gaussians": m["gaussians"], "curve": curve,
                           "best_test_psnr_db": max([e["test_psnr_db"] for e in curve], default=m["test_psnr_db"])}
    if "x1" in out and "x4" in out:
        out["psnr_gap_db"] = out["x4"]["test_psnr_db"] - out["x1"]["test_psnr_db"]
        # the long run's held-out PSNR is not monotonic (opacity reset, view-by-view updates): its best point too
        out["psnr_gap_to_best_db"] = out["x4"]["best_test_psnr_db"] - out["x1"]["test_psnr_db"]
    for k, v in out.items():
        if k.startswith("x"):
            pts = " ".join(f"{e['iteration']}:{e['test_psnr_db']:.2f}" for e in v["curve"])
            print(f"convergence {k}: {v['seconds'] / 60:.1f} min, held-out PSNR {v['test_psnr_db']:.2f} dB (best along "
                  f"the run {v['best_test_psnr_db']:.2f}), training views {v['train_psnr_db']:.2f} dB; curve {pts}",
                  flush=True)
    if "psnr_gap_db" in out:
        print(f"convergence: PSNR gap of {iterations} iterations to 4x: {out['psnr_gap_db']:.2f} dB at its end, "
              f"{out['psnr_gap_to_best_db']:.2f} dB to its best point (target: within 1 dB)", flush=True)
    return out


def ceiling(iterations: int) -> dict:
    """Fern with the reference itself (the full SfM cloud, no noise) as the initial map: the map metrics a
    gaussian-centre map reaches from a perfect initialization, against the thinned map's Vanilla3DGS."""
    load, extra = SCENES["fern"]
    inp = load()
    out = {"vanilla_thinned": run(inp, {"iterations": iterations, "strategy": "vanilla", **extra})}
    inp.points = inp.reference.copy()
    for s in ("vanilla", "radar"):
        out[f"{s}_reference_init"] = run(inp, {"iterations": iterations, "strategy": s, **extra})
    for k, m in out.items():
        mo, vs = m["map_optimized"], versus(m, out["vanilla_thinned"])
        print(f"ceiling {k}: F {mo['fscore']:.3f} (precision {mo['precision']:.3f}, recall {mo['recall']:.3f}) "
              f"Chamfer {mo['chamfer_m']:.3f} PSNR {m['test_psnr_db']:.2f}; vs vanilla_thinned F "
              f"x{vs['fscore_ratio']:.2f} Chamfer x{vs['chamfer_ratio']:.2f} PSNR {vs['psnr_gain_db']:+.2f} dB",
              flush=True)
    return out


def module_ablation(iterations: int, out: Path, scene: str = "street") -> list:
    from super4dr_core.mapping.run import ablation, format_ablation

    load, extra = SCENES[scene]
    inp = load()
    name = "mapping_ablation" if scene == "street" else f"mapping_ablation_{scene}"
    rows = ablation(inp, from_dict(MapOptimizerConfig, {**FIXED_WIDTH, "iterations": iterations, **extra}), out / name)
    table = format_ablation(rows)
    (out / f"{name}.md").write_text(f"# Module ablation, {scene}, {iterations} iterations\n\n{table}\n")
    print(table, flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--quality", action="store_true")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--ceiling", action="store_true")
    ap.add_argument("--odometry-poses", dest="odometry_poses", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="--odometry-poses: street seeds")
    ap.add_argument("--registration", nargs="+", choices=("planar", "6dof"), default=["planar"],
                    help="--odometry-poses: the odometry's registration")
    ap.add_argument("--no-refine-poses", dest="refine_poses", action="store_false",
                    help="--odometry-poses: the odometry runs without the keyframe pose refinement (map_optimizer_node "
                         "refines them by default)")
    ap.add_argument("--scene", choices=sorted(SCENES), default="street", help="--ablation: the scene")
    ap.add_argument("--multipliers", default="1,4", help="--convergence: the run lengths, in --iterations")
    ap.add_argument("--eval-every", dest="eval_every", type=int, default=250,
                    help="--convergence: held-out PSNR every n iterations of each run")
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    args = ap.parse_args()
    if (args.ceiling or args.scene == "fern") and not FERN.exists():
        ap.error("--ceiling and --scene fern need ../shared/data/llff_fern")
    if not (args.quality or args.speed or args.convergence or args.ablation or args.ceiling or args.odometry_poses):
        args.quality = args.speed = True
    args.out.mkdir(parents=True, exist_ok=True)
    mults = tuple(int(m) for m in args.multipliers.split(","))
    for flag, fn in (("speed", lambda: speed()), ("quality", lambda: quality(args.iterations)),
                     ("convergence", lambda: convergence(args.iterations, mults, args.eval_every)),
                     ("ablation", lambda: module_ablation(args.iterations, args.out, args.scene)),
                     ("ceiling", lambda: ceiling(args.iterations)),
                     ("odometry_poses", lambda: odometry_poses(args.seeds, args.registration, args.refine_poses))):
        if getattr(args, flag):
            result = fn()
            name = f"{flag}_{args.scene}" if flag == "ablation" and args.scene != "street" else flag
            (args.out / f"mapping_{name}.json").write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
