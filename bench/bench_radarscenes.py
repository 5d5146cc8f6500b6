"""Learning from real Doppler and RCS: RadarScenes sequence 105 (four 2-D automotive radars on one car, DGPS poses,
per-point labels), split in time. The feature model (Doppler residual + RCS per point) and the xyz-only model are
trained self-supervised on the `--train` time range of the training radars, the best epoch picked on the `--val`
range, and measured on the `--test` ranges (never trained on, never used for selection), on the training radars
and on the radars no training saw: t_rel / r_rel of the network alone and refined by the
registration, against the geometric estimator, and how well the learned confidence separates static points
(label 11) from the annotated road users (labels 0-10) (AUROC; target >= 0.85). Ground truth is used for
validation and measurement only.

    python bench/bench_radarscenes.py [--models features xyz] [--train-radars 2 3] [--train 40 90] [--val 90 100]
                                      [--test 100 inf 0 40] [--epochs 1] [--geometric] [--out out/bench/radarscenes]

The annotated road users appear from 40 s on (before it: 28 labelled mover points in 1189 scans of radars 2 and
3), so the default training range starts there: a confidence cannot learn to reject movers it never sees.

Two processes with one model each (`--models features` and `--models xyz`, one thread each) share 2 cores well.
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
sys.path.insert(0, str(ROOT / "bench"))

from bench_features import CONFIG, confidence_auroc, odometry_metrics  # noqa: E402

SEQ = ROOT.parent / "shared" / "data" / "radarscenes" / "seq105"
STATIC_LABEL = 11


def load_radar(k: int):
    """Scans of radar_k, each point's 'not static' flag (labels 0-10), T_base_radar and the radar's ground truth."""
    import yaml

    from msg_adapters.pointcloud import pointcloud2_to_scan, read_points
    from super4dr_core.geometry import pose_from_xyz_quat
    from super4dr_core.io.bags import BagReader
    from super4dr_core.types import Trajectory

    ext = yaml.safe_load((SEQ / "extrinsics.yaml").read_text())["/**"]["ros__parameters"]["extrinsics"]
    v = np.asarray(ext[f"base_radar_{k}"], dtype=np.float64)
    T_base_radar = pose_from_xyz_quat(v[:3], v[3:])
    scans, moving = [], []
    with BagReader(SEQ / "radarscenes_seq105") as reader:
        for m in reader.messages(f"/radar_{k}/points"):
            scan = pointcloud2_to_scan(m.msg)
            if scan.dropped_invalid:
                raise RuntimeError("RadarScenes clouds are dense: labels would lose their alignment")
            scans.append(scan)
            moving.append((read_points(m.msg)["label"] != STATIC_LABEL).astype(np.int8))
        stamps, poses = reader.odometry("/ground_truth/odom")
    gt = Trajectory(stamps, np.stack([P @ T_base_radar for P in poses]))
    return scans, moving, T_base_radar, gt


def split(scans, moving, t0_s: float, t1_s: float):
    """The scans of [t0_s, t1_s) and their per-point mover flags."""
    keep = [i for i, s in enumerate(scans) if t0_s <= s.stamp_ns * 1e-9 < t1_s]
    return [scans[i] for i in keep], [moving[i] for i in keep]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", default=["features", "xyz"], choices=["features", "xyz"])
    ap.add_argument("--train-radars", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--test-radars", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--train", type=float, nargs=2, default=[40.0, 90.0], metavar=("T0", "T1"), help="seconds")
    ap.add_argument("--val", type=float, nargs=2, default=[90.0, 100.0], metavar=("T0", "T1"))
    ap.add_argument("--test", type=float, nargs="+", default=[100.0, np.inf, 0.0, 40.0],
                    help="held-out ranges, pairs of seconds (inf: the end)")
    ap.add_argument("--epochs", type=int, default=1)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--geometric", action="store_true", help="also measure the geometric estimator")
    ap.add_argument("--out", type=Path, default=Path("out/bench/radarscenes"))
    args = ap.parse_args()
    if not SEQ.exists():
        print(f"RadarScenes sequence not found at {SEQ}", file=sys.stderr)
        return 2

    import torch

    from super4dr_core.config import load_yaml
    from super4dr_core.odometry.checkpoint import load_checkpoint
    from super4dr_core.odometry.train import TrainConfig, best_checkpoint_path, prepare_sequence, save_untrained, train

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    tests = [(a, b) for a, b in zip(args.test[::2], args.test[1::2])]
    for a, b in tests:
        if max(a, args.train[0]) < min(b, args.train[1]) or max(a, args.val[0]) < min(b, args.val[1]):
            raise SystemExit(f"test range {a}-{b} s overlaps the training or validation range")
    radars = {k: load_radar(k) for k in sorted({*args.train_radars, *args.test_radars})}
    results: dict = {"config": vars(args) | {"out": str(args.out)}, "models": {}}
    out_json = args.out / f"radarscenes_{'_'.join(args.models)}.json"
    if args.geometric:
        geo = {}
        for k in args.test_radars:
            scans, moving, _, gt = radars[k]
            for a, b in tests:
                g = geo[f"radar_{k} {a:g}-{b:g}s"] = odometry_metrics("geometric", split(scans, moving, a, b)[0],
                                                                      gt, None, True)
                print(f"geometric radar_{k} {a:g}-{b:g} s: t_rel {g['t_rel']:.4f} r_rel {g['r_rel']:.4f}", flush=True)
        results["geometric"] = geo
    for name in args.models:
        config = load_yaml(TrainConfig, CONFIG)
        config.network.use_features = name == "features"
        config.epochs, config.lr, config.patience, config.threads = args.epochs, args.lr, 2, args.threads
        train_seqs, val_seqs = [], []
        for k in args.train_radars:
            scans, moving, _, gt = radars[k]
            train_seqs.append(prepare_sequence(f"radar_{k}_train", split(scans, moving, *args.train)[0],
                                               config.network, gt=gt, teacher=True))
            val_seqs.append(prepare_sequence(f"radar_{k}_val", split(scans, moving, *args.val)[0], config.network,
                                             gt=gt, teacher=True))
        out = args.out / f"{name}.pt"
        save_untrained(config, args.out / f"{name}_untrained.pt")
        t = time.perf_counter()
        history = train(train_seqs, config, out, val_seqs=val_seqs)
        row: dict = {"train_s": time.perf_counter() - t, "history": history}
        print(f"{name}: trained in {row['train_s']:.0f} s on {sum(len(q.scans) for q in train_seqs)} scans",
              flush=True)
        held_out = {}  # the held-out ranges, prepared once for both stages: key -> (scans, movers, sequence, gt)
        for k in args.test_radars:
            scans, moving, _, gt = radars[k]
            for a, b in tests:
                test_scans, test_moving = split(scans, moving, a, b)
                held_out[f"radar_{k} {a:g}-{b:g}s"] = (test_scans, test_moving,
                                                       prepare_sequence(f"radar_{k}_test", test_scans, config.network),
                                                       gt)
        for stage, path in (("untrained", args.out / f"{name}_untrained.pt"), ("trained", best_checkpoint_path(out))):
            net = load_checkpoint(path)[0]
            per_range = {}
            for key, (test_scans, test_moving, seq, gt) in held_out.items():
                r = per_range[key] = {"auroc": confidence_auroc(net, seq, test_moving),
                                      "movers": int(sum(m.sum() for m in test_moving)),
                                      "alone": odometry_metrics(name, test_scans, gt, path, refine=False),
                                      "refined": odometry_metrics(name, test_scans, gt, path, refine=True)}
                print(f"{name:8s} {stage:9s} {key:16s} AUROC {r['auroc']:.3f} ({r['movers']} mover points)  "
                      f"alone {r['alone']['t_rel']:.4f} / {r['alone']['r_rel']:.4f}  refined "
                      f"{r['refined']['t_rel']:.4f} / {r['refined']['r_rel']:.4f}", flush=True)
            row[stage] = per_range
        results["models"][name] = row
        out_json.write_text(json.dumps(results, indent=1, default=float))  # after each model: a long run's partial
    return 0


if __name__ == "__main__":
    sys.exit(main())
