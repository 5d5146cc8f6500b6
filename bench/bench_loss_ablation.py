"""Benchmark: the paper's loss ablation ("The effects of different self-supervised loss terms") on a
leave-one-out split of the VoD bags: train one network per set of terms on all bags but the held-out one, with the
same seed, schedule and epochs, then t_rel / r_rel of the network alone and refined by the registration on the
held-out bag, and the untrained network (its soft-ICP start) for reference. The schedule is the shipped
checkpoint's (train_vod_xyz.yaml: one epoch) unless --epochs says otherwise. Slow: about (variants x epochs x
4.5 min) on two cores.

    python bench/bench_loss_ablation.py [--data ../shared/data/vod_radar_xyz] [--holdout vod_delft_23]
                                        [--epochs E] [--seeds 0 1 2] [--out out/bench/loss_ablation.json]

With several --seeds the whole table is trained once per seed (initialisation, batch order, augmentation), and
each row's mean +- sample std over the seeds is reported with each term's effect: the row minus the row above it,
paired per seed (negative: the term lowered the error), against its own spread over seeds.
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


def evaluate(ckpt: Path, bag: Path, planar: bool = False, yaw: bool = False) -> dict[str, float]:
    """t_rel / r_rel on `bag` of the network alone ("network") and refined by the registration keeping the
    network's rotation ("refined", `model.yaw: network`: the default mode before 2026-12-25, and the mode of the
    ablation tables); with `planar`, also refined by the planar registration ("planar": the step's yaw from the
    network, x, y from the registration, roll, pitch and height kept; `registration.planar`); with `yaw`, also
    refined with the registration's heading under the network's tilt ("yaw": `model.yaw: registration`, the
    default mode); with both, also by the planar registration with the registration's heading ("planar_yaw")."""
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.io.bags import BagReader
    from super4dr_core.odometry import OdometryConfig, RadarOdometry
    from super4dr_core.types import Trajectory

    with BagReader(bag) as reader:
        scans = list(reader.radar_scans("/radar/points"))
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))
    out = {}
    modes = [("network", False, False, "network"), ("refined", True, False, "network")]
    if planar:
        modes.append(("planar", True, True, "network"))
    if yaw:
        modes.append(("yaw", True, False, "registration"))
    if planar and yaw:
        modes.append(("planar_yaw", True, True, "registration"))
    for name, refine, flat, heading in modes:
        odo = RadarOdometry(from_dict(OdometryConfig, {"model": {"path": str(ckpt), "refine": refine, "yaw": heading},
                                                       "registration": {"planar": flat}}))
        poses = [odo.register_scan(s) for s in scans]
        m = evaluate_odometry(gt, Trajectory([s.stamp_ns for s in scans], np.asarray(poses)))
        out[f"{name}_t_rel"], out[f"{name}_r_rel"] = m.t_rel, m.r_rel
    return out


def report(row: dict) -> None:
    print(f"{row['variant']:24s} network t_rel {row['network_t_rel']:.4f} r_rel {row['network_r_rel']:.4f} | "
          f"refined t_rel {row['refined_t_rel']:.4f} r_rel {row['refined_r_rel']:.4f}"
          + "".join(f" | {mode} t_rel {row[f'{mode}_t_rel']:.4f} r_rel {row[f'{mode}_r_rel']:.4f}"
                    for mode in ("planar", "yaw", "planar_yaw") if f"{mode}_t_rel" in row), flush=True)


METRICS = ("network_t_rel", "network_r_rel", "refined_t_rel", "refined_r_rel")


def summarise(rows: list[dict]) -> list[dict]:
    """Per variant (in table order) the mean and sample std over seeds of each metric, and its effect: the
    per-seed difference to the row above, mean and std (the untrained row has none)."""
    names = list(dict.fromkeys(r["variant"] for r in rows))
    by = {(r["variant"], r["seed"]): r for r in rows}
    seeds = sorted({r["seed"] for r in rows})
    out = []
    for i, name in enumerate(names):
        row = {"variant": name}
        for k in METRICS:
            v = np.array([by[name, s][k] for s in seeds])
            row[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
            if i:
                d = v - np.array([by[names[i - 1], s][k] for s in seeds])
                row[k]["effect"] = float(d.mean())
                row[k]["effect_std"] = float(d.std(ddof=1)) if len(d) > 1 else 0.0
        out.append(row)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/vod_radar_xyz"))
    ap.add_argument("--holdout", default="vod_delft_23")
    ap.add_argument("--epochs", type=int, default=None, help="default: the shipped training config's")
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the shipped config's seed")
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
    seeds = args.seeds if args.seeds is not None else [base["seed"]]
    rows = []
    prepared: dict[str, list] = {}  # the training bags, prepared once per (teacher, network) config: every
    # variant and seed here shares one (the terms and the seed do not change the preparation)
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            untrained = Path(tmp) / "untrained.pt"
            untrained.unlink(missing_ok=True)
            save_untrained(from_dict(TrainConfig, {**base, "seed": seed}), untrained)
            rows.append({"variant": "untrained (soft ICP)", "seed": seed, **evaluate(untrained, held[0])})
            report({**rows[-1], "variant": f"seed {seed} {rows[-1]['variant']}"})
            for name, terms in VARIANTS.items():
                data = json.loads(json.dumps(base))
                data["seed"] = seed
                for term in TERMS:
                    data["losses"][term] = term in terms
                data["losses"]["clusters"] = "no_clusters" not in terms
                cfg = from_dict(TrainConfig, data)
                key = repr((teacher_of(cfg), cfg.network))
                if key not in prepared:
                    prepared[key] = [load_sequence(b, cfg.network, gt_topic=None, teacher=teacher_of(cfg))
                                     for b in bags if b.name != args.holdout]
                seqs = prepared[key]
                ckpt = Path(tmp) / "ckpt.pt"
                ckpt.unlink(missing_ok=True)
                train(seqs, cfg, ckpt)
                rows.append({"variant": name, "seed": seed, **evaluate(ckpt, held[0])})
                report({**rows[-1], "variant": f"seed {seed} {name}"})
            # after every seed, so that a long run that is stopped keeps what it measured
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"holdout": args.holdout, "epochs": base["epochs"], "seeds": seeds,
                                            "rows": rows, "summary": summarise(rows)}, indent=2))
    for row in summarise(rows):
        print(f"{row['variant']:24s} " + " | ".join(
            f"{k} {row[k]['mean']:.4f} +- {row[k]['std']:.4f}"
            + (f" (effect {row[k]['effect']:+.4f} +- {row[k]['effect_std']:.4f})" if "effect" in row[k] else "")
            for k in METRICS), flush=True)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
