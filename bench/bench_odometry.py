"""Benchmark: our geometric odometry (6-DoF, and `registration.planar`: yaw and x, y steps, `geometric_planar`),
the learned estimator (network step refined by the registration, keeping the network's roll, pitch and height under
the registration's heading and x, y (`learned`, the default, `model.yaw: registration`), the network's whole rotation
(`learned_net_yaw`, `model.yaw: network`, the default before 2026-12-25) or the registration's (`learned_reg`;
`learned_reg_planar` with the planar registration), and the network alone) and KISS-ICP (Python API,
frame-to-map, voxel 0.5 m, max range 100 m) on the same frames of every bag in a data folder, in one process.
Prints a table and writes JSON.

    python bench/bench_odometry.py --data ../shared/data/vod_radar_xyz [--model CKPT] [--out out/bench/odometry.json]

--model defaults to the shipped checkpoint (super4dr_core/odometry/models/vod_xyz.pt) when it exists. Note: that
checkpoint was trained (self-supervised, no labels) on these five bags, so its numbers here are in-sample.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from super4dr_core.eval.trajectory import evaluate_odometry  # noqa: E402
from super4dr_core.io.bags import BagReader  # noqa: E402
from super4dr_core.odometry import RadarOdometry  # noqa: E402
from super4dr_core.types import Trajectory  # noqa: E402


SHIPPED = Path(__file__).resolve().parents[1] / "super4dr_core" / "odometry" / "models" / "vod_xyz.pt"


def find_bags(data: Path) -> list[Path]:
    return sorted(p.parent for p in data.glob("*/metadata.yaml"))


def run_ours(scans, model: str = "", refine: bool = True, rotation: str = "network", planar: bool = False,
             yaw: str | None = None) -> tuple[np.ndarray, list[float]]:
    """Poses and per-scan times of our estimator; yaw None: the config's default (`model.yaw`)."""
    from super4dr_core.config import from_dict
    from super4dr_core.odometry import OdometryConfig
    from super4dr_core.warmup import warm_up

    warm_up(["odometry"])
    model_cfg = {"path": model, "refine": refine, "rotation": rotation} | ({} if yaw is None else {"yaw": yaw})
    odo = RadarOdometry(from_dict(OdometryConfig, {"model": model_cfg, "registration": {"planar": planar}}))
    poses, times = [], []
    for s in scans:
        t0 = time.perf_counter()
        poses.append(odo.register_scan(s))
        times.append(time.perf_counter() - t0)
    return np.asarray(poses), times


def run_kiss(scans) -> tuple[np.ndarray, list[float]]:
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = 0.5
    cfg.data.max_range = 100.0
    cfg.data.deskew = False
    kiss = KissICP(cfg)
    poses, times = [], []
    for s in scans:
        t0 = time.perf_counter()
        kiss.register_frame(s.xyz.astype(np.float64), np.zeros(len(s)))
        times.append(time.perf_counter() - t0)
        poses.append(kiss.last_pose.copy())
    return np.asarray(poses), times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/vod_radar_xyz"))
    ap.add_argument("--topic", default="/radar/points")
    ap.add_argument("--gt-topic", default="/ground_truth/odom")
    ap.add_argument("--out", type=Path, default=Path("out/bench/odometry.json"))
    ap.add_argument("--model", default="", help="checkpoint for the learned estimator (default: the shipped one)")
    args = ap.parse_args()
    bags = find_bags(args.data)
    if not bags:
        print(f"no rosbag2 recordings under {args.data}: nothing to benchmark", file=sys.stderr)
        return 0
    recordings = []
    for bag_path in bags:
        with BagReader(bag_path) as bag:
            recordings.append((bag_path.name, list(bag.radar_scans(args.topic)),
                               Trajectory(*bag.odometry(args.gt_topic))))
    methods = {"geometric": run_ours, "geometric_planar": lambda scans: run_ours(scans, planar=True)}
    model = args.model or (str(SHIPPED) if SHIPPED.exists() else "")
    if model:
        methods["learned"] = lambda scans: run_ours(scans, model, refine=True)
        methods["learned_reg"] = lambda scans: run_ours(scans, model, refine=True, rotation="registration")
        methods["learned_reg_planar"] = lambda scans: run_ours(scans, model, refine=True, rotation="registration",
                                                               planar=True)
        methods["learned_net_yaw"] = lambda scans: run_ours(scans, model, refine=True, yaw="network")
        methods["network"] = lambda scans: run_ours(scans, model, refine=False)
    methods["kiss"] = run_kiss  # last: its TBB worker threads outlive each call and would compete
    rows = [{"bag": name, "frames": len(scans)} for name, scans, _ in recordings]
    for name, fn in methods.items():
        for row, (_, scans, gt) in zip(rows, recordings):
            poses, times = fn(scans)
            m = evaluate_odometry(gt, Trajectory([s.stamp_ns for s in scans], poses))
            row[name] = {"t_rel": m.t_rel, "r_rel": m.r_rel, "ate_m": m.ate_rmse_m,
                         "ms_median": 1000 * float(np.median(times)), "ms_p99": 1000 * float(np.percentile(times, 99))}
    keys = ("t_rel", "r_rel", "ate_m", "ms_median", "ms_p99")
    mean = {n: {k: float(np.mean([r[n][k] for r in rows])) for k in keys} for n in methods}
    hdr = f"{'bag':14s} {'frames':>6s} {'method':>18s} | " + " ".join(f"{k:>10s}" for k in keys)
    print(hdr)
    print("-" * len(hdr))
    for r in rows + [{"bag": "MEAN", "frames": sum(r["frames"] for r in rows), **mean}]:
        for n in methods:
            print(f"{r['bag']:14s} {r['frames']:6d} {n:>18s} | " + " ".join(f"{r[n][k]:10.4f}" for k in keys))
    ratios = {n: {k: mean[n][k] / mean["kiss"][k] for k in keys} for n in methods if n != "kiss"}
    for n, rs in ratios.items():
        print(f"ratio {n}/KISS: " + ", ".join(f"{k} {v:.2f}x" for k, v in rs.items()))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"model": model, "bags": rows, "mean": mean, "ratio_over_kiss": ratios},
                                   indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
