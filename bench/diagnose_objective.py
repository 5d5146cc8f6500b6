"""Is the self-supervised objective aligned with pose accuracy? Each term and the total, evaluated on the shared VoD
bags at the ground-truth steps, at the geometric teacher's steps, and at the steps of the untrained and the trained
network (ground truth is used here for the diagnosis only, never in training).

Every step is evaluated as training sees it (`train.run_segment_batch`): windows of `segment_length` steps, each
scan registered to the submap of the previous `target_scans` scans posed by the geometric odometry, the network's
prior its own previous step. At a fixed step (R, t) only the point features come from a network: L_fc uses the
evaluated network's own features, the ground truth and the teacher are scored with the untrained network's.
If the ground truth does not score lower than the estimates, minimising the objective cannot improve the poses.

    python bench/diagnose_objective.py [--model super4dr_core/odometry/models/vod_xyz.pt] [--out out/bench/...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_DATA = ROOT.parent / "shared" / "data" / "vod_radar_xyz"
DEFAULT_MODEL = ROOT / "super4dr_core" / "odometry" / "models" / "vod_xyz.pt"
DEFAULT_CONFIG = ROOT / "super4dr_core" / "odometry" / "models" / "train_vod_xyz.yaml"


def _step_error(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    from super4dr_core.geometry import invert, rotation_angle_rad

    E = invert(T_gt) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle_rad(E[:3, :3])))


def diagnose_sequence(seq, nets: dict, config, objective, rng, windows: int = 0, target_poses: str = "teacher"
                      ) -> list[dict]:
    """One row per (step, pose source): each term, the total and the step's error against the ground truth."""
    import torch

    from super4dr_core.geometry import invert
    from super4dr_core.odometry.network import batch_scans, gather_encodings
    from super4dr_core.odometry.scans import build_target

    M = config.network.target_scans
    W = config.segment_length + M - 1
    gt = {int(s): p for s, p in zip(seq.gt.stamps_ns, seq.gt.poses)}
    rows = []
    starts = list(range(0, len(seq.scans) - W + 1, config.segment_length))
    if windows and len(starts) > windows:  # evenly spread over the sequence
        starts = [starts[i] for i in np.linspace(0, len(starts) - 1, windows).round().astype(int)]
    for w0 in starts:
        window = seq.scans[w0:w0 + W]
        if any(s.stamp_ns not in gt for s in window):
            continue
        frames = [batch_scans([s]) for s in window]
        state = {name: {"hidden": None, "prior": None, "enc": [net.encode(*f) for f in frames]}
                 for name, net in nets.items()}
        for k in range(M, W):
            posed = [s.teacher_pose if target_poses == "teacher" else gt[s.stamp_ns] for s in window[k - M:k]]
            target, idx = build_target(window[k - M:k], posed, config.network, rng)
            tgt = batch_scans([target])
            idx_t = torch.as_tensor(idx)[None]
            src = frames[k]
            poses = {"ground truth": invert(gt[window[k - 1].stamp_ns]) @ gt[window[k].stamp_ns],
                     "teacher (geometric odometry)": invert(window[k - 1].teacher_pose) @ window[k].teacher_pose}
            feats = {}
            for name, net in nets.items():
                s = state[name]
                out = net(src, tgt, s["hidden"], s["prior"], gather_encodings([e[:2] for e in s["enc"][k - M:k]],
                                                                              idx_t), s["enc"][k])
                s["hidden"], s["prior"] = out.hidden, (out.R, out.t)
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = out.R[0].double().numpy(), out.t[0].double().numpy()
                poses[name] = T
                feats[name] = (out.features_source, out.features_target)
            teacher = (torch.as_tensor(poses["teacher (geometric odometry)"][None, :3, :3], dtype=torch.float32),
                       torch.as_tensor(poses["teacher (geometric odometry)"][None, :3, 3], dtype=torch.float32))
            for name, T in poses.items():
                f_s, f_t = feats.get(name, feats["untrained"])
                R = torch.as_tensor(T[None, :3, :3], dtype=torch.float32)
                t = torch.as_tensor(T[None, :3, 3], dtype=torch.float32)
                total, terms = objective.pair(R, t, src[0], tgt[0], f_s, f_t, src[2], tgt[2], teacher)
                e_t, e_r = _step_error(T, poses["ground truth"])
                rows.append({"sequence": seq.name, "step": w0 + k, "pose": name, "total": float(total), **terms,
                             "err_t_m": e_t, "err_r_deg": e_r})
    return rows


def summarize(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Mean of every column per pose source, and how often the ground truth scores lower than each source."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["pose"], []).append(r)
    keys = [k for k in rows[0] if k not in ("sequence", "step", "pose")]
    out = {name: {k: float(np.mean([r[k] for r in rs])) for k in keys} for name, rs in by.items()}
    gt = {(r["sequence"], r["step"]): r for r in by["ground truth"]}
    for name, rs in by.items():
        if name != "ground truth":
            out[name]["gt_lower_total"] = float(np.mean([gt[(r["sequence"], r["step"])]["total"] < r["total"]
                                                         for r in rs]))
            for k in keys:
                if k not in ("total", "err_t_m", "err_r_deg"):
                    out[name][f"gt_lower_{k}"] = float(np.mean([gt[(r["sequence"], r["step"])][k] < r[k]
                                                                for r in rs]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="the trained checkpoint")
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="its training config (the objective)")
    ap.add_argument("--windows", type=int, default=0, help="windows per bag, evenly spread (0: all)")
    ap.add_argument("--target-poses", choices=["teacher", "gt"], default="teacher",
                    help="what poses the submap target's scans: the geometric odometry (as training does) or the "
                         "ground truth (to tell the target's errors from the terms' own)")
    ap.add_argument("--out", type=Path, default=Path("out/bench/objective_diagnosis.json"))
    args = ap.parse_args()

    import torch

    from super4dr_core.config import load_yaml
    from super4dr_core.odometry.checkpoint import load_checkpoint
    from super4dr_core.odometry.losses import SelfSupervisedObjective
    from super4dr_core.odometry.network import RadarOdometryNet
    from super4dr_core.odometry.train import TrainConfig, load_sequence

    if not args.data.exists():
        print(f"diagnose_objective: {args.data} is absent (../shared/data): nothing to measure", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    config = load_yaml(TrainConfig, args.config)
    torch.manual_seed(config.seed)
    nets = {"untrained": RadarOdometryNet(config.network).eval(), "trained": load_checkpoint(args.model)[0]}
    objective = SelfSupervisedObjective(config.losses)
    rows = []
    with torch.no_grad():
        for bag in sorted(p for p in args.data.iterdir() if p.is_dir()):
            seq = load_sequence(bag, config.network, teacher=config.teacher)
            rows += diagnose_sequence(seq, nets, config, objective, np.random.default_rng(0), args.windows,
                                      args.target_poses)
            print(f"{bag.name}: {len(rows)} rows", flush=True)
    summary = summarize(rows)
    terms = [k for k in rows[0] if k not in ("sequence", "step", "pose", "err_t_m", "err_r_deg")]
    print(f"target posed by: {args.target_poses}")
    print("| pose | step error t (m) / r (deg) | " + " | ".join(terms) + " | GT lower (total) |")
    print("|---|---|" + "---|" * len(terms) + "---|")
    for name, s in summary.items():
        print(f"| {name} | {s['err_t_m']:.4f} / {s['err_r_deg']:.4f} | " + " | ".join(f"{s[k]:.5f}" for k in terms)
              + f" | {s.get('gt_lower_total', float('nan')):.2f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
