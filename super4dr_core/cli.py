"""`super4dr` offline commands: odometry, eval, topics, simulate, train, optimize, warm-up (heavy imports
deferred). `replay` (ROS) is added by `super4dr_ros.cli`, the installed `super4dr`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from super4dr_core.errors import Super4DRError


def _cmd_odometry(args: argparse.Namespace) -> int:
    # deferred: each subcommand loads only its own stack (torch for train and optimize, rosbags for bags, numba
    # kernels): `super4dr --help` and a mistyped command answer at once
    from tqdm import tqdm

    from super4dr_core.config import from_dict, load_yaml
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.frames import radar_extrinsic_names
    from super4dr_core.io.bags import BagReader
    from super4dr_core.pipeline import OdometryPipeline, PipelineConfig
    from super4dr_core.types import Trajectory

    config = load_yaml(PipelineConfig, args.config) if args.config else from_dict(PipelineConfig, {})
    config.output.dir = str(args.out)
    if args.model:
        config.model.path = str(args.model)
    topics = list(args.topic)
    several = len(topics) > 1
    pipeline = OdometryPipeline(config, radars=radar_extrinsic_names(len(topics), args.extrinsics or ())
                                if several else None)
    out = Path(args.out)
    with BagReader(args.bag) as bag:
        total = sum(bag.count(t) for t in topics)
        statuses: dict[str, int] = {}
        for i, scan in tqdm(bag.radar_scans_of(topics, config.fields), total=total, unit="scan",
                            desc="odometry", disable=args.quiet):
            if not pipeline.accepts(scan):
                statuses["out_of_order"] = statuses.get("out_of_order", 0) + 1
                continue
            status = pipeline.process(scan, i + 1 if several else 0).status
            statuses[status] = statuses.get(status, 0) + 1
        gt = bag.odometry(args.gt_topic) if args.gt_topic else None
    paths = pipeline.save(out)
    summary = {"scans": len(pipeline.poses), "statuses": statuses, "files": paths}
    if gt is not None:
        metrics = evaluate_odometry(Trajectory(*gt), pipeline.trajectory())
        (out / "metrics.json").write_text(json.dumps(metrics.as_dict(), indent=2))
        summary["metrics"] = metrics.as_dict()
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.io.trajectory_files import read_trajectory

    metrics = evaluate_odometry(read_trajectory(args.gt), read_trajectory(args.est), max_diff_s=args.max_diff)
    print(json.dumps(metrics.as_dict(), indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(metrics.as_dict(), indent=2))
    return 0


def _cmd_topics(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.io.bags import BagReader

    with BagReader(args.bag) as bag:
        for t in bag.topics():
            print(f"{t.name:40s} {t.msgtype:40s} {t.count}")
    return 0


def _config_with(cls, path: str | None, overrides: dict):
    """Config `cls` from a YAML file (or defaults) with the given dotted keys replaced (None: keep)."""
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.config import flatten, from_dict, load_yaml, to_dict, unflatten

    data = flatten(to_dict(load_yaml(cls, path) if path else cls()))
    data.update({k: v for k, v in overrides.items() if v is not None})
    return from_dict(cls, unflatten(data))


def _sim_config(args: argparse.Namespace):
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.sim.config import SimConfig

    return _config_with(SimConfig, args.config, {
        "scene": args.scene, "seed": args.seed, "seconds": args.seconds,
        "radar.points_per_scan": args.radar_points, "camera.width": args.width, "camera.height": args.height,
        "camera.rate_hz": args.camera_rate, "camera.mode": args.camera_mode, "camera.fog_visibility_m": args.fog,
        "camera.night": True if args.night else None, "camera.enabled": False if args.no_camera else None,
        "trajectory.platform": args.platform})


def _cmd_simulate(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.sim.record import record

    rec = record(_sim_config(args), args.out, progress=not args.quiet)
    print(json.dumps({"recording": str(rec.path), "scans": rec.scans, "images": rec.images,
                      "reference_points": rec.reference_points, "simulated_s": rec.seconds,
                      "elapsed_s": round(rec.elapsed_s, 2)}, indent=2))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    import logging

    from super4dr_core.odometry.train import TrainConfig, load_sequence, teacher_of, train

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    config = _config_with(TrainConfig, args.config, {
        "epochs": args.epochs, "batch_size": args.batch_size, "seed": args.seed, "threads": args.threads,
        "network.n_points": args.points, "network.use_features": True if args.features else None})
    teacher = teacher_of(config)
    train_seqs = [load_sequence(b, config.network, topic=args.topic, gt_topic=None, teacher=teacher)
                  for b in args.bag]
    val_seqs = [load_sequence(b, config.network, topic=args.topic, gt_topic=args.gt_topic) for b in args.val_bag]
    history = train(train_seqs, config, args.out, val_seqs=val_seqs, resume=args.resume, progress=not args.quiet)
    print(json.dumps({"checkpoint": str(args.out), "epochs": len(history), "last": history[-1] if history else {}},
                     indent=2))
    return 0


def load_mapping_input(source: str | Path, *, poses: str = "odometry", every: int = 1, max_keyframes: int = 0,
                       progress: bool = False):
    """A recording (rosbag2 folder), a map_optimizer_node spool (spool.json), or an LLFF scene (poses_bounds.npy
    + COLMAP sparse/0)."""
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.mapping.inputs import load_llff, load_recording
    from super4dr_core.mapping.spool import KeyframeSpool

    src = Path(source)
    if (src / "poses_bounds.npy").exists():
        return load_llff(src)
    if KeyframeSpool.is_spool(src):
        return KeyframeSpool(src).load(max_keyframes=max_keyframes)
    return load_recording(src, poses=poses, every=every, max_keyframes=max_keyframes, progress=progress)


def _cmd_optimize(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    import logging

    from tqdm import tqdm

    from super4dr_core.mapping.config import MapOptimizerConfig
    from super4dr_core.mapping.run import ablation, format_ablation, optimize_and_export

    logging.basicConfig(level=logging.INFO if not args.quiet else logging.WARNING, format="%(message)s")
    config = _config_with(MapOptimizerConfig, args.config, {
        "iterations": args.iterations, "backend": args.backend, "strategy": args.strategy, "width": args.width,
        "seed": args.seed, "threads": args.threads, "eval_every": args.eval_every,
        "poses.enabled": True if args.refine_poses else None})
    inp = load_mapping_input(args.bag, poses=args.poses, every=args.every, max_keyframes=args.max_keyframes,
                             progress=not args.quiet)

    def bar(desc: str):
        if args.quiet:
            return None
        pbar = tqdm(total=config.iterations, desc=desc, unit="it")

        def update(p) -> None:
            pbar.n = p.iteration
            pbar.set_postfix(loss=f"{p.loss:.3f}", psnr=f"{p.psnr:.1f}", gaussians=p.gaussians,
                             its=f"{p.its_per_s:.1f}/s")
            pbar.refresh()
            if p.iteration >= p.iterations:
                pbar.close()
        return update

    out = Path(args.out)
    if args.ablation:
        rows = ablation(inp, config, out, progress_factory=bar)
        table = format_ablation(rows)
        (out / "ablation.md").write_text(f"# Module ablation on {inp.source}\n\n{table}\n")
        (out / "ablation.json").write_text(json.dumps(rows, indent=2))
        print(table)
        return 0
    metrics, _ = optimize_and_export(inp, config, out, progress=bar(f"optimize ({config.strategy})"))
    print(json.dumps({k: v for k, v in metrics.items() if k not in ("events",)}, indent=2))
    return 0


def _cmd_warm_up(args: argparse.Namespace) -> int:
    # deferred: the subcommand's own stack (see _cmd_odometry)
    from super4dr_core.warmup import KERNEL_SETS, warm_up

    def say(message: str) -> None:
        print(f"super4dr warm-up: {message}", flush=True)

    took = warm_up(args.only or KERNEL_SETS, log=say, jobs=args.jobs)
    say(", ".join(f"{name} {seconds:.1f} s" for name, seconds in took.items()))
    return 0


def _usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The offline commands; the parser and its subcommands (`super4dr_ros.cli` adds `replay`, which needs ROS)."""
    p = argparse.ArgumentParser(prog="super4dr", description="Super4DR: 4D radar odometry and mapping tools.")
    sub = p.add_subparsers(dest="command", required=True)

    o = sub.add_parser("odometry", help="run the odometry over a recording and write trajectory, map, metrics")
    o.add_argument("bag", help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    o.add_argument("--topic", nargs="+", default=["/radar/points"],
                   help="radar PointCloud2 (or ROS 1 PointCloud) topic; several: one radar each, mounted at the "
                        "extrinsics named by --extrinsics")
    o.add_argument("--extrinsics", nargs="+", default=None,
                   help="several topics: the extrinsic of each (names in --config, e.g. a recording's "
                        "extrinsics.yaml: base_radar_2 base_radar_3; default base_radar_1 .. _K)")
    o.add_argument("--gt-topic", default=None, help="nav_msgs/Odometry ground-truth topic for metrics.json")
    o.add_argument("--out", required=True, type=Path, help="output folder")
    o.add_argument("--config", default=None, help="YAML config (core keys, or a ROS params file of odom_node)")
    o.add_argument("--model", default=None, help="checkpoint of `super4dr train`: the learned estimator")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    o.set_defaults(func=_cmd_odometry)

    e = sub.add_parser("eval", help="t_rel, r_rel (KITTI segments 20..160 m) and ATE of two trajectory files")
    e.add_argument("--gt", required=True, help="ground truth, TUM or KITTI")
    e.add_argument("--est", required=True, help="estimate, TUM or KITTI")
    e.add_argument("--max-diff", type=float, default=0.02, help="stamp association tolerance in s")
    e.add_argument("--out", default=None, help="also write the metrics JSON here")
    e.set_defaults(func=_cmd_eval)

    s = sub.add_parser("simulate", help="record a simulated 4D radar + camera sequence with ground truth")
    s.add_argument("--scene", default=None, help="street (default), campus, parking or random")
    s.add_argument("--seconds", type=float, default=None, help="duration (default 30)")
    s.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    s.add_argument("--out", required=True, type=Path, help="output recording folder (rosbag2 + ground truth)")
    s.add_argument("--config", default=None, help="YAML simulator config (keys of SimConfig); flags override it")
    s.add_argument("--radar-points", type=int, default=None, help="mean detections per scan (default 300)")
    s.add_argument("--width", type=int, default=None, help="image width (default 320)")
    s.add_argument("--height", type=int, default=None, help="image height (default 240)")
    s.add_argument("--camera-rate", type=float, default=None, help="images per second (default 10)")
    s.add_argument("--camera-mode", choices=("rgb", "thermal"), default=None)
    s.add_argument("--night", action="store_true", help="night: headlights only")
    s.add_argument("--fog", type=float, default=None, help="fog visibility in m (0: clear)")
    s.add_argument("--no-camera", action="store_true", help="radar and ground truth only")
    s.add_argument("--platform", choices=("vehicle", "handheld"), default=None)
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_simulate)

    tr = sub.add_parser("train", help="train the odometry network self-supervised (no labels) from recordings")
    tr.add_argument("--bag", nargs="+", required=True, help="training recordings")
    tr.add_argument("--val-bag", nargs="*", default=[], help="validation recordings (t_rel/r_rel each epoch when "
                                                              "they have ground truth; never used for training)")
    tr.add_argument("--out", required=True, type=Path, help="checkpoint file (written after every epoch)")
    tr.add_argument("--config", default=None, help="YAML TrainConfig (network, losses, schedule)")
    tr.add_argument("--epochs", type=int, default=None)
    tr.add_argument("--batch-size", dest="batch_size", type=int, default=None)
    tr.add_argument("--points", type=int, default=None, help="points per scan after FPS (default 256)")
    tr.add_argument("--features", action="store_true", help="use RRV and RCS as point features")
    tr.add_argument("--seed", type=int, default=None)
    tr.add_argument("--threads", type=int, default=None, help="torch threads")
    tr.add_argument("--topic", default="/radar/points")
    tr.add_argument("--gt-topic", default="/ground_truth/odom", help="validation ground truth")
    tr.add_argument("--resume", action="store_true", help="continue the checkpoint at --out")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=_cmd_train)

    op = sub.add_parser("optimize", help="densify a radar map with posed images by gaussian splatting (Sec. IV)")
    op.add_argument("--bag", required=True,
                    help="recording (rosbag2 folder), map_optimizer_node spool folder, or LLFF scene folder")
    op.add_argument("--out", required=True, type=Path, help="output folder (gaussians, dense map, renders, metrics)")
    op.add_argument("--config", default=None, help="YAML MapOptimizerConfig")
    op.add_argument("--iterations", type=int, default=None)
    op.add_argument("--backend", choices=["numba", "torch", "gsplat"], default=None)
    op.add_argument("--strategy", choices=["radar", "vanilla"], default=None)
    op.add_argument("--width", type=int, default=None,
                    help="render width in pixels (default 320; larger images are downscaled)")
    op.add_argument("--poses", choices=["odometry", "ground_truth"], default="odometry",
                    help="camera poses from the radar odometry (default) or the recording's ground truth")
    op.add_argument("--every", type=int, default=1, help="use every n-th image as a keyframe")
    op.add_argument("--max-keyframes", dest="max_keyframes", type=int, default=0, help="at most this many (0: all)")
    op.add_argument("--seed", type=int, default=None)
    op.add_argument("--threads", type=int, default=None)
    op.add_argument("--eval-every", dest="eval_every", type=int, default=None,
                    help="held-out PSNR every n iterations (logged, and in metrics.json's evaluations)")
    op.add_argument("--refine-poses", dest="refine_poses", action="store_true",
                    help="refine each keyframe's camera pose with the map (poses.enabled; refined poses as TUM)")
    op.add_argument("--ablation", action="store_true", help="the module-by-module table (7 runs) instead of one run")
    op.add_argument("--quiet", action="store_true", help="no progress bar")
    op.set_defaults(func=_cmd_optimize)

    w = sub.add_parser("warm-up", help="compile the numba kernels into their on-disk cache (`make setup` runs it)")
    w.add_argument("--only", nargs="+", choices=["odometry", "render", "simulator"], default=None,
                   help="these kernel sets only (default: all)")
    w.add_argument("--jobs", type=int, default=_usable_cpus(),
                   help="kernel sets compiled at once, one process each (default: the usable CPUs)")
    w.set_defaults(func=_cmd_warm_up)

    t = sub.add_parser("topics", help="list the topics of a recording with types and counts")
    t.add_argument("bag")
    t.set_defaults(func=_cmd_topics)
    return p, sub


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse and run a command; a Super4DRError is one line on stderr and exit code 2."""
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except Super4DRError as err:
        print(f"super4dr {args.command}: error: {err}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    """The offline commands alone (no ROS); the installed `super4dr` is `super4dr_ros.cli.main`."""
    return run(build_parser()[0], argv)


if __name__ == "__main__":
    sys.exit(main())
