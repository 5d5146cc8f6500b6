"""Benchmark: leave-one-out estimate of the shipped training recipe on held-out data. For each VoD bag, a network
is trained with the shipped checkpoint's config (train_vod_xyz.yaml, self-supervised, no labels) on the other
bags and evaluated on the held-out one: t_rel / r_rel of the network alone and refined by the registration (the
default mode), and their means over the folds. The shipped checkpoint itself saw all five bags; this is the
number to compare with the issue's held-out target (0.035 m/m, 0.05 deg/m). Slow: about 5 x 4.5 min on two cores.

    python bench/bench_odometry_loo.py [--data ../shared/data/vod_radar_xyz] [--out out/bench/odometry_loo.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_loss_ablation import CONFIG, evaluate, report  # noqa: E402

from super4dr_core.config import load_yaml  # noqa: E402
from super4dr_core.odometry.train import TrainConfig, load_sequence, needs_teacher_poses, train  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/vod_radar_xyz"))
    ap.add_argument("--out", type=Path, default=Path("out/bench/odometry_loo.json"))
    args = ap.parse_args()
    bags = sorted(p.parent for p in args.data.glob("*/metadata.yaml"))
    if len(bags) < 2:
        print(f"fewer than two rosbag2 recordings under {args.data}: nothing to benchmark", file=sys.stderr)
        return 0
    cfg = load_yaml(TrainConfig, CONFIG)
    seqs = {b.name: load_sequence(b, cfg.network, gt_topic=None, teacher=needs_teacher_poses(cfg)) for b in bags}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for held in bags:
            ckpt = Path(tmp) / f"without_{held.name}.pt"
            train([s for name, s in seqs.items() if name != held.name], load_yaml(TrainConfig, CONFIG), ckpt)
            metrics = evaluate(ckpt, held)
            rows.append({"held_out": held.name, **metrics})
            report({"variant": held.name, **metrics})
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "held_out"}
    report({"variant": "MEAN", **mean})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"config": str(CONFIG), "folds": rows, "mean": mean}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
