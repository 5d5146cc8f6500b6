"""Dense 4D radar scans in the core estimator (no ROS): time per scan and accuracy on the simulated street with
5,000 and 20,000 points per scan (x y z v_r rcs, 15 Hz), with the default point budget and without it.

    python bench/bench_dense.py [--points 5000 20000] [--seeds 0 1 2] [--seconds 15] [--out out/bench/dense.json]

The node's latency adds decoding and publishing to these numbers (bench_node_latency.py); the targets of issue 19
are node-level (5,000 points at 15 Hz: p99 <= 50 ms; 20,000 at 10 Hz: p99 <= 90 ms).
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


def simulate(points: int, seed: int, seconds: float):
    from super4dr_core.config import from_dict
    from super4dr_core.geometry import invert
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator
    from super4dr_core.types import Trajectory

    sim = Simulator(from_dict(SimConfig, {"scene": "street", "seconds": seconds, "seed": seed,
                                          "radar": {"points_per_scan": points}}))
    scans = [sim.radar_scan(k).scan for k in range(len(sim.radar_times))]
    T = [sim.T_world_base(t) @ sim.T_base_radar for t in sim.radar_times]
    return scans, Trajectory(sim.radar_stamps_ns, np.stack([invert(T[0]) @ p for p in T]))


def run(scans, gt, max_points: int) -> dict:
    from super4dr_core.config import from_dict
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.odometry import OdometryConfig, RadarOdometry
    from super4dr_core.types import Trajectory
    from super4dr_core.warmup import warm_up

    warm_up(["odometry"])
    odo = RadarOdometry(from_dict(OdometryConfig, {"preprocess": {"max_points": max_points}}))
    poses, ms = [], []
    for s in scans:
        t0 = time.perf_counter()
        poses.append(odo.register_scan(s))
        ms.append((time.perf_counter() - t0) * 1e3)
    m = evaluate_odometry(gt, Trajectory(gt.stamps_ns, np.stack(poses)))
    p50, p99, mx = np.percentile(ms[5:], [50, 99, 100])
    return {"t_rel": m.t_rel, "r_rel": m.r_rel, "ms_p50": p50, "ms_p99": p99, "ms_max": mx}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, nargs="+", default=[5000, 20000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench/dense.json"))
    args = ap.parse_args()
    from super4dr_core.odometry.config import PreprocessConfig

    budget = PreprocessConfig().max_points
    rows = []
    for points in args.points:
        for seed in args.seeds:
            scans, gt = simulate(points, seed, args.seconds)
            for max_points in (budget, 0):
                r = run(scans, gt, max_points) | {"points": points, "seed": seed, "max_points": max_points}
                rows.append(r)
                print(f"{points:6d} points seed {seed} max_points {max_points:5d}: {r['ms_p50']:.1f} / "
                      f"{r['ms_p99']:.1f} / {r['ms_max']:.1f} ms (p50 / p99 / max), t_rel {r['t_rel']:.4f} "
                      f"r_rel {r['r_rel']:.4f}", flush=True)
    for points in args.points:
        for max_points in (budget, 0):
            sel = [r for r in rows if r["points"] == points and r["max_points"] == max_points]
            mean = {k: float(np.mean([r[k] for r in sel])) for k in ("ms_p50", "ms_p99", "t_rel", "r_rel")}
            print(f"MEAN {points:6d} points max_points {max_points:5d}: {mean['ms_p50']:.1f} / {mean['ms_p99']:.1f} "
                  f"ms, t_rel {mean['t_rel']:.4f} r_rel {mean['r_rel']:.4f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
