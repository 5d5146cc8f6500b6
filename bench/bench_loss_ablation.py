"""Benchmark: the paper's loss ablation ("The effects of different self-supervised loss terms") on a
leave-one-out split of the VoD bags: train one network per set of terms on all bags but the held-out one, with the
same seed, schedule and epochs, then t_rel / r_rel of the network alone and refined by the registration on the
held-out bag, and the untrained network (its soft-ICP start) for reference. The schedule is the shipped
checkpoint's (train_vod_xyz.yaml: one epoch) unless --epochs says otherwise. Slow: about (variants x epochs x
4.5 min) on two cores.

    python bench/bench_loss_ablation.py [--data ../shared/data/vod_radar_xyz] [--holdout vod_delft_23]
                                        [--epochs E] [--out out/bench/loss_ablation.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from super4dr_core.config import from_dict, load_yaml, to_dict  # noqa: E402
from super4dr_core.odometry.train import (  # noqa: E402
    TrainConfig,
    load_sequence,
    save_untrained,
    teacher_of,
    train,
)

CONFIG = Path(__file__).resolve().parents[1] / "super4dr_core" / "odometry" / "models" / "train_vod_xyz.yaml"
TERMS = ("cd", "co", "tg", "ga", "fc", "cm")
VARIANTS = {  # cumulative, as in the paper's table, plus the cluster cues switched off
    "L_cd": {"cd"},
    "+L_co": {"cd", "co"},
    "+L_tg": {"cd", "co", "tg"},
    "+L_ga": {"cd", "co", "tg", "ga"},
    "+L_fc": {"cd", "co", "tg", "ga", "fc"},
    "+L_cm (all)": set(TERMS),
    "all, no cluster cues": set(TERMS) | {"no_clusters"},
}


def evaluate(ckpt: Path, bag: Path) -> dict[str, float]:
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry import OdometryConfig, RadarOdometry
    from super4dr_core.types import Trajectory

    with BagReader(bag) as reader:
        scans = list(reader.radar_scans("/radar/points"))
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))
    out = {}
    for name, refine in (("network", False), ("refined", True)):
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(ckpt), "refine": refine}}))
        poses = [odo.register_scan(s) for s in scans]
        m = evaluate_odometry(gt, Trajectory([s.stamp_ns for s in scans], np.asarray(poses)))
        out[f"{name}_t_rel"], out[f"{name}_r_rel"] = m.t_rel, m.r_rel
    return out


def report(row: dict) -> None:
    print(f"{row['variant']:24s} network t_rel {row['network_t_rel']:.4f} r_rel {row['network_r_rel']:.4f} | "
          f"refined t_rel {row['refined_t_rel']:.4f} r_rel {row['refined_r_rel']:.4f}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/vod_radar_xyz"))
    ap.add_argument("--holdout", default="vod_delft_23")
    ap.add_argument("--epochs", type=int, default=None, help="default: the shipped training config's")
    ap.add_argument("--out", type=Path, default=Path("out/bench/loss_ablation.json"))
    args = ap.parse_args()
    bags = sorted(p.parent for p in args.data.glob("*/metadata.yaml"))
    held = [b for b in bags if b.name == args.holdout]
    if not held:
        print(f"no {args.holdout} under {args.data}: nothing to benchmark", file=sys.stderr)
        return 0
    base = to_dict(load_yaml(TrainConfig, CONFIG))
    if args.epochs is not None:
        base["epochs"] = args.epochs
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        untrained = Path(tmp) / "untrained.pt"
        save_untrained(from_dict(TrainConfig, base), untrained)
        rows.append({"variant": "untrained (soft ICP)", **evaluate(untrained, held[0])})
        report(rows[-1])
        for name, terms in VARIANTS.items():
            data = json.loads(json.dumps(base))
            for term in TERMS:
                data["losses"][term] = term in terms
            data["losses"]["clusters"] = "no_clusters" not in terms
            cfg = from_dict(TrainConfig, data)
            seqs = [load_sequence(b, cfg.network, gt_topic=None, teacher=teacher_of(cfg))
                    for b in bags if b.name != args.holdout]
            ckpt = Path(tmp) / "ckpt.pt"
            ckpt.unlink(missing_ok=True)
            train(seqs, cfg, ckpt)
            rows.append({"variant": name, **evaluate(ckpt, held[0])})
            report(rows[-1])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"holdout": args.holdout, "epochs": base["epochs"], "rows": rows}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
