"""How good is each training teacher? The geometric odometry's poses of every scan of the shared VoD bags, as
training makes them (`odometry/teacher.py`: causal or forward-backward, full or planar steps, with the 6-DoF or
the planar registration), scored against the ground truth (mean per-step error, t_rel / r_rel; the ground truth
only scores here, the teacher never sees it). A teacher can only help a student it is better than: compare with
the network's rows in docs/odometry.md. About 1 min.

    python bench/bench_teacher.py [--data ../shared/data/vod_radar_xyz] [--out out/bench/teacher.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from super4dr_core.config import from_dict  # noqa: E402
from super4dr_core.eval.trajectory import associate, evaluate_odometry  # noqa: E402
from super4dr_core.geometry import invert, rotation_angle_rad  # noqa: E402
from super4dr_core.io.bags import BagReader  # noqa: E402
from super4dr_core.odometry import OdometryConfig  # noqa: E402
from super4dr_core.odometry.teacher import TeacherConfig, teacher_poses  # noqa: E402
from super4dr_core.types import Trajectory  # noqa: E402

# name: (teacher config, registration.planar inside the odometry)
TEACHERS = {
    "causal (shipped recipe)": (TeacherConfig(), False),
    "forward-backward": (TeacherConfig(smoothing="forward_backward"), False),
    "causal, planar steps": (TeacherConfig(planar=True), False),
    "forward-backward, planar steps": (TeacherConfig(smoothing="forward_backward", planar=True), False),
    "forward-backward, planar registration": (TeacherConfig(smoothing="forward_backward", planar=True), True),
}


def step_errors(gt: Trajectory, est: Trajectory) -> tuple[float, float]:
    """Mean error of the scan-to-scan steps against the ground truth's: metres, degrees."""
    g, e = associate(gt, est)
    errs = [invert(invert(g0) @ g1) @ (invert(e0) @ e1) for g0, g1, e0, e1 in zip(g[:-1], g[1:], e[:-1], e[1:])]
    return (float(np.mean([np.linalg.norm(E[:3, 3]) for E in errs])),
            float(np.mean([np.degrees(rotation_angle_rad(E[:3, :3])) for E in errs])))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "vod_radar_xyz")
    ap.add_argument("--out", type=Path, default=Path("out/bench/teacher.json"))
    args = ap.parse_args()
    bags = sorted(p.parent for p in args.data.glob("*/metadata.yaml"))
    if not bags:
        print(f"bench_teacher: no rosbag2 recordings under {args.data} (../shared/data absent)", file=sys.stderr)
        return 0
    rows: dict[str, dict[str, dict[str, float]]] = {name: {} for name in TEACHERS}
    for bag in bags:
        with BagReader(bag) as reader:
            scans = list(reader.radar_scans("/radar/points"))
            gt = Trajectory(*reader.odometry("/ground_truth/odom"))
        stamps = [s.stamp_ns for s in scans]
        for name, (teacher, planar) in TEACHERS.items():
            odometry = from_dict(OdometryConfig, {"registration": {"planar": planar}})
            est = Trajectory(stamps, teacher_poses(scans, teacher, odometry))
            m = evaluate_odometry(gt, est)
            step_m, step_deg = step_errors(gt, est)
            rows[name][bag.name] = {"t_rel": m.t_rel, "r_rel": m.r_rel, "step_m": step_m, "step_deg": step_deg}
        print(f"{bag.name}: " + ", ".join(f"{n} {r[bag.name]['t_rel']:.4f}/{r[bag.name]['r_rel']:.4f}"
                                          for n, r in rows.items()), flush=True)
    print("| teacher | " + " | ".join(b.name for b in bags) + " | mean t_rel / r_rel | mean step error m / deg |")
    print("|---|" + "---|" * (len(bags) + 2))
    summary = {}
    for name, per_bag in rows.items():
        mean = {k: float(np.mean([v[k] for v in per_bag.values()])) for k in ("t_rel", "r_rel", "step_m", "step_deg")}
        summary[name] = {"bags": per_bag, "mean": mean}
        print(f"| {name} | " + " | ".join(f"{v['t_rel']:.4f} / {v['r_rel']:.4f}" for v in per_bag.values())
              + f" | **{mean['t_rel']:.4f} / {mean['r_rel']:.4f}** | {mean['step_m']:.3f} / {mean['step_deg']:.3f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
