"""Benchmark: leave-one-out estimate of the shipped training recipe on held-out data. For each VoD bag, a network
is trained with the shipped checkpoint's config (train_vod_xyz.yaml, self-supervised, no labels) on the other
bags and evaluated on the held-out one: t_rel / r_rel of the network alone and refined by the registration with
the network's whole rotation (`model.yaw: network`, the default mode before 2026-12-25), and their means over the
folds. The shipped checkpoint itself saw all five bags; this is the
number to compare with the issue's held-out targets. With --seeds, the whole recipe (initialisation, batch order,
augmentation) is run once per seed, and each fold's untrained network of that seed (its soft-ICP start) is
evaluated too: the per-seed means, their spread over seeds, and the gain of training over its own start (trained
minus untrained, per seed) against that spread. Slow: about 5 x 4 min per seed on two cores.

    python bench/bench_odometry_loo.py [--data ../shared/data/vod_radar_xyz] [--seeds 0 1 2] [--config YAML]
                                       [--planar] [--out out/bench/odometry_loo.json]

--planar also evaluates every network (trained and untrained) refined by the planar registration
(`registration.planar`: the network's yaw, the registration's x, y), reported as planar_t_rel / planar_r_rel;
--yaw with the registration's heading under the network's tilt (`model.yaw: registration`, the default mode), as
yaw_t_rel / yaw_r_rel (`make bench-loo` passes it); both: also the planar registration with the registration's
heading, as planar_yaw_t_rel / planar_yaw_r_rel.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_loss_ablation import CONFIG, METRICS, evaluate, report  # noqa: E402

from super4dr_core.config import load_yaml  # noqa: E402
from super4dr_core.odometry.train import (  # noqa: E402
    TrainConfig,
    load_sequence,
    save_untrained,
    teacher_of,
    train,
)

EXTRA = ("planar_t_rel", "planar_r_rel", "yaw_t_rel", "yaw_r_rel", "planar_yaw_t_rel", "planar_yaw_r_rel")


def summarise(rows: list[dict]) -> dict:
    """Per seed the fold means of the trained and the untrained network and their difference; over seeds the
    mean and the spread (sample std and max - min) of each."""
    seeds = sorted({r["seed"] for r in rows})
    metrics = METRICS + tuple(k for k in EXTRA if all(k in r for r in rows))
    per_seed = {}
    for seed in seeds:
        mine = [r for r in rows if r["seed"] == seed]
        trained = {k: float(np.mean([r[k] for r in mine])) for k in metrics}
        untrained = {k: float(np.mean([r["untrained"][k] for r in mine])) for k in metrics}
        per_seed[seed] = {"trained": trained, "untrained": untrained,
                          "gain": {k: untrained[k] - trained[k] for k in metrics}}
    out = {"per_seed": per_seed}
    for part in ("trained", "untrained", "gain"):
        values = {k: [per_seed[s][part][k] for s in seeds] for k in metrics}
        out[part] = {k: {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                         "range": float(np.ptp(v))} for k, v in values.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/vod_radar_xyz"))
    ap.add_argument("--out", type=Path, default=Path("out/bench/odometry_loo.json"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (default: the recipe's 0)")
    ap.add_argument("--config", type=Path, default=CONFIG, help="training config (default: the shipped recipe's)")
    ap.add_argument("--planar", action="store_true", help="also evaluate with the planar registration")
    ap.add_argument("--yaw", action="store_true", help="also evaluate with the registration's heading")
    args = ap.parse_args()
    bags = sorted(p.parent for p in args.data.glob("*/metadata.yaml"))
    if len(bags) < 2:
        print(f"fewer than two rosbag2 recordings under {args.data}: nothing to benchmark", file=sys.stderr)
        return 0
    cfg = load_yaml(TrainConfig, args.config)
    seqs = {b.name: load_sequence(b, cfg.network, gt_topic=None, teacher=teacher_of(cfg)) for b in bags}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            for held in bags:
                cfg = load_yaml(TrainConfig, args.config)
                cfg.seed = seed
                start, ckpt = Path(tmp) / f"untrained_{seed}.pt", Path(tmp) / f"without_{held.name}_{seed}.pt"
                save_untrained(cfg, start)
                untrained = evaluate(start, held, planar=args.planar, yaw=args.yaw)
                train([s for name, s in seqs.items() if name != held.name], cfg, ckpt)
                metrics = evaluate(ckpt, held, planar=args.planar, yaw=args.yaw)
                rows.append({"seed": seed, "held_out": held.name, **metrics, "untrained": untrained})
                report({"variant": f"seed {seed} {held.name}", **metrics})
                report({"variant": "  its untrained start", **untrained})
    summary = summarise(rows)
    for seed, row in summary["per_seed"].items():
        report({"variant": f"seed {seed} MEAN trained", **row["trained"]})
        report({"variant": f"seed {seed} MEAN untrained", **row["untrained"]})
    for part in ("trained", "untrained", "gain"):
        print(f"{part:9s} over seeds: " + ", ".join(f"{k} {v['mean']:.4f} +- {v['std']:.4f} (range {v['range']:.4f})"
                                                    for k, v in summary[part].items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"config": str(args.config), "seeds": args.seeds, "folds": rows, **summary},
                                   indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
