"""Does the network learn from RRV and RCS? The feature model (Doppler residual + RCS per point) against the
xyz-only model and the geometric estimator, trained self-supervised on simulated 4D radar drives and measured on
held-out seeds (never trained on, never used for model selection): t_rel / r_rel of the network alone and refined
by the registration, and how well the learned confidence W separates static points from movers, ghosts and
clutter (AUROC against the simulator's per-point labels; target >= 0.85), for each model before and after training.

    python bench/bench_features.py [--train-seeds 0 1] [--val-seed 5] [--test-seeds 10 11] [--seconds 20]
                                   [--epochs 3] [--seeds 0 1 2] [--models features xyz] [--out out/bench/features]

--seeds runs each model's training once per training seed (initialisation, batch order, augmentation; the
simulated drives stay the same) and reports each stage's mean and sample std over them, and the gain of training
(untrained minus trained, paired per seed) against that spread.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIG = ROOT / "super4dr_core" / "odometry" / "models" / "train_vod_xyz.yaml"


def simulate(scene: str, seed: int, seconds: float):
    """Radar scans (no camera), their per-point kinds and the ground truth of the radar (first radar frame)."""
    from super4dr_core.geometry import invert
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator
    from super4dr_core.types import Trajectory

    sim = Simulator(SimConfig(scene=scene, seed=seed, seconds=seconds))
    scans, kinds = [], []
    for k in range(len(sim.radar_times)):
        s = sim.radar_scan(k)
        scans.append(s.scan)
        kinds.append(s.labels.kind)
    T = [sim.T_world_base(t) @ sim.T_base_radar for t in sim.radar_times]
    gt = Trajectory(sim.radar_stamps_ns, np.stack([invert(T[0]) @ p for p in T]))
    return scans, kinds, gt


def confidence_auroc(net, seq, kinds) -> float:
    """AUROC of W (scaled by N per scan) for static (positive) vs moving, ghost and clutter points, pooled over the
    held-out scans, as the learned estimator runs (its own submap targets)."""
    from sklearn.metrics import roc_auc_score

    from super4dr_core.odometry.learned import LearnedMotion

    net.eval()
    motion = LearnedMotion.from_network(net)
    scores, static = [], []
    for scan, kind in zip(seq.scans, kinds):
        motion.step_prepared(scan)
        if motion.last_confidence is None:
            continue
        scores.append(motion.last_confidence * len(scan.xyz))
        static.append(kind[scan.index] == 0)
    y = np.concatenate(static)
    return float(roc_auc_score(y, np.concatenate(scores))) if 0 < y.sum() < len(y) else float("nan")


def odometry_metrics(name: str, scans, gt, model_path: Path | None, refine: bool) -> dict[str, float]:
    from super4dr_core.config import from_dict
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.odometry import OdometryConfig, RadarOdometry
    from super4dr_core.types import Trajectory

    cfg = {} if model_path is None else {"model": {"path": str(model_path), "refine": refine}}
    odo = RadarOdometry(from_dict(OdometryConfig, cfg))
    poses = [odo.register_scan(s) for s in scans]
    m = evaluate_odometry(gt, Trajectory(np.array([s.stamp_ns for s in scans]), np.stack(poses)))
    return {"t_rel": m.t_rel, "r_rel": m.r_rel, "path_m": m.path_length_m}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="street")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--val-seed", type=int, default=5, help="early stopping and the best epoch (not a test seed)")
    ap.add_argument("--test-seeds", type=int, nargs="+", default=[10, 11])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="training seeds (default: the config's)")
    ap.add_argument("--models", nargs="+", choices=("features", "xyz"), default=["features", "xyz"])
    ap.add_argument("--out", type=Path, default=Path("out/bench/features"))
    args = ap.parse_args()

    import torch

    from super4dr_core.config import load_yaml
    from super4dr_core.odometry.train import TrainConfig, prepare_sequence

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = {seed: simulate(args.scene, seed, args.seconds) for seed in {*args.train_seeds, args.val_seed,
                                                                           *args.test_seeds}}
    print(f"simulated {len(data)} drives in {time.perf_counter() - t0:.0f} s", flush=True)
    results: dict = {"config": vars(args) | {"out": str(args.out)}, "models": {}}
    for name in args.models:
        config = load_yaml(TrainConfig, CONFIG)
        config.network.use_features = name == "features"
        config.epochs, config.lr, config.patience, config.threads = args.epochs, args.lr, 2, args.threads
        prep = {seed: prepare_sequence(f"{args.scene}_{seed}", scans, config.network, gt=gt, teacher=True)
                for seed, (scans, _, gt) in data.items()}
        if args.seeds is None:  # one run, with the config's seed
            results["models"][name] = train_and_measure(name, config, prep, data, args)
            continue
        runs = {}
        for train_seed in args.seeds:
            config.seed = train_seed
            runs[train_seed] = train_and_measure(f"{name}_seed{train_seed}", config, prep, data, args)
        results["models"][name] = runs
        results["models"][name + "_over_seeds"] = over_seeds(name, runs)
    geo = {seed: odometry_metrics("geometric", data[seed][0], data[seed][2], None, True) for seed in args.test_seeds}
    results["geometric"] = {"per_seed": geo, "t_rel": float(np.mean([g["t_rel"] for g in geo.values()])),
                            "r_rel": float(np.mean([g["r_rel"] for g in geo.values()]))}
    print(f"geometric          t_rel {results['geometric']['t_rel']:.4f} r_rel {results['geometric']['r_rel']:.4f}")
    (args.out / "features.json").write_text(json.dumps(results, indent=1, default=float))
    return 0


def train_and_measure(name: str, config, prep: dict, data: dict, args) -> dict:
    """Train one model (`config`, its seed) on the training drives and measure it and its untrained start on the
    held-out drives."""
    from super4dr_core.odometry.checkpoint import load_checkpoint
    from super4dr_core.odometry.train import best_checkpoint_path, save_untrained, train

    out = args.out / f"{name}.pt"
    save_untrained(config, args.out / f"{name}_untrained.pt")
    t = time.perf_counter()
    history = train([prep[s] for s in args.train_seeds], config, out, val_seqs=[prep[args.val_seed]])
    row: dict = {"train_s": time.perf_counter() - t, "history": history}
    for stage, path in (("untrained", args.out / f"{name}_untrained.pt"), ("trained", best_checkpoint_path(out))):
        net = load_checkpoint(path)[0]
        per_seed = {}
        for seed in args.test_seeds:
            scans, kinds, gt = data[seed]
            per_seed[seed] = {"auroc": confidence_auroc(net, prep[seed], kinds),
                              "alone": odometry_metrics(name, scans, gt, path, refine=False),
                              "refined": odometry_metrics(name, scans, gt, path, refine=True)}
        row[stage] = per_seed
        mean = {k: float(np.mean([v[k] for v in per_seed.values()])) for k in ("auroc",)}
        for mode in ("alone", "refined"):
            for m in ("t_rel", "r_rel"):
                mean[f"{mode}_{m}"] = float(np.mean([v[mode][m] for v in per_seed.values()]))
        row[f"{stage}_mean"] = mean
        print(f"{name:8s} {stage:9s} AUROC {mean['auroc']:.3f}  alone t_rel {mean['alone_t_rel']:.4f} r_rel "
              f"{mean['alone_r_rel']:.4f}  refined t_rel {mean['refined_t_rel']:.4f} r_rel "
              f"{mean['refined_r_rel']:.4f}", flush=True)
    return row


def over_seeds(name: str, runs: dict) -> dict:
    """Mean and sample std over the training seeds of each stage's held-out means, and of the gain of training
    (untrained minus trained, per seed; for the AUROC trained minus untrained: positive is better either way)."""
    out: dict = {}
    keys = runs[next(iter(runs))]["trained_mean"].keys()
    for part in ("untrained", "trained", "gain"):
        out[part] = {}
        for k in keys:
            if part == "gain":
                sign = -1.0 if k == "auroc" else 1.0
                v = np.array([sign * (r["untrained_mean"][k] - r["trained_mean"][k]) for r in runs.values()])
            else:
                v = np.array([r[f"{part}_mean"][k] for r in runs.values()])
            out[part][k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
        print(f"{name:8s} {part:9s} over seeds {sorted(runs)}: " + ", ".join(
            f"{k} {v['mean']:.4f} +- {v['std']:.4f}" for k, v in out[part].items()), flush=True)
    return out


if __name__ == "__main__":
    sys.exit(main())
