"""How good a teacher is the geometric odometry, causal (forward) or non-causal (forward and backward over the
whole sequence, each step the mean of the two runs' steps)? Per-step error against the ground truth and
t_rel / r_rel on the shared VoD bags (ground truth for this measurement only).

    python bench/bench_teacher.py [--data ../shared/data/vod_radar_xyz]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def forward_backward_poses(scans) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Poses of the geometric odometry run forward, and of the forward-backward fusion (the backward run sees the
    scans in reverse, with mirrored stamps and negated radial velocities)."""
    from super4dr_core.geometry import invert, se3_exp, se3_log
    from super4dr_core.odometry import RadarOdometry

    def run(seq):
        odo = RadarOdometry()
        return [odo.register_scan(s) for s in seq]

    fwd = run(scans)
    t0, t1 = scans[0].stamp_ns, scans[-1].stamp_ns
    bwd = run([replace(s, stamp_ns=t0 + t1 - s.stamp_ns, rrv=None if s.rrv is None else -s.rrv)
               for s in scans[::-1]])[::-1]
    fused = [np.eye(4)]
    for k in range(1, len(scans)):
        f, b = invert(fwd[k - 1]) @ fwd[k], invert(bwd[k - 1]) @ bwd[k]
        fused.append(fused[-1] @ se3_exp(0.5 * (se3_log(f) + se3_log(b))))
    return fwd, fused


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "vod_radar_xyz")
    args = ap.parse_args()
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.geometry import invert, rotation_angle_rad
    from super4dr_core.io.bags import BagReader
    from super4dr_core.types import Trajectory

    rows = {"forward": [], "forward-backward": []}
    for bag in sorted(p for p in args.data.iterdir() if p.is_dir()):
        with BagReader(bag) as r:
            scans = list(r.radar_scans("/radar/points"))
            gt = Trajectory(*r.odometry("/ground_truth/odom"))
        g = {int(s): p for s, p in zip(gt.stamps_ns, gt.poses)}
        stamps = np.array([s.stamp_ns for s in scans])
        for name, poses in zip(rows, forward_backward_poses(scans)):
            err = [invert(invert(g[a]) @ g[b]) @ (invert(pa) @ pb)
                   for a, b, pa, pb in zip(stamps[:-1], stamps[1:], poses[:-1], poses[1:])]
            m = evaluate_odometry(gt, Trajectory(stamps, np.stack(poses)))
            rows[name].append((np.mean([np.linalg.norm(E[:3, 3]) for E in err]),
                               np.mean([np.degrees(rotation_angle_rad(E[:3, :3])) for E in err]), m.t_rel, m.r_rel))
            print(f"{bag.name:14s} {name:16s} step error {rows[name][-1][0]:.4f} m / {rows[name][-1][1]:.4f} deg, "
                  f"t_rel {m.t_rel:.4f}, r_rel {m.r_rel:.4f}", flush=True)
    for name, v in rows.items():
        e = np.mean(v, 0)
        print(f"{'MEAN':14s} {name:16s} step error {e[0]:.4f} m / {e[1]:.4f} deg, t_rel {e[2]:.4f}, r_rel {e[3]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
