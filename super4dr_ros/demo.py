"""`make demo`: the whole system on a recording, then out/demo/report.md.

Replay (radar, camera) -> odom_node (odometry, radar map) + map_optimizer_node (keyframes gathered while the
odometry runs) -> `~/optimize` service call -> the dense map on `~/optimized_map` -> report: trajectory vs ground
truth, error vs distance, odometry metrics, raw and optimized maps (top view, perspective), rendered vs real
images, map metrics, timings.

Recording: the embedded simulated street (30 s of 4D radar + camera with ground truth, super4dr_core.sim),
generated on first use and cached in the output folder by scene, seed and version; or any recording given with
--bag (a real one: ../shared/data/vod_radar_xyz/vod_delft_12; without camera topics the mapping part is skipped).
A recording folder's extrinsics.yaml, when there, is passed to both nodes as a params file. On the simulated
street (a car on level ground) odom_node runs its planar registration (`registration.planar`: each step's yaw and
x, y; roll, pitch and height keep their start), a given --bag the 6-DoF default; --planar / --no-planar choose.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from super4dr_ros.procs import NodeNotReady, log_tail, start, stop, wait_ready

DEMO_SCENE = {"scene": "street", "seed": 0, "seconds": 30.0}
# the map job the demo asks map_optimizer_node for (bench_mapping.demo_job runs the same offline)
DEMO_JOB = {"iterations": 400, "max_keyframes": 60, "max_gaussians": 120_000}


def _pick_recording(out: Path, bag: Path | None, seconds: float) -> tuple[Path, str]:
    if bag is not None:
        return bag, f"the recording {bag}"
    from super4dr_core.config import from_dict
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.record import cached_recording

    config = from_dict(SimConfig, {**DEMO_SCENE, "seconds": seconds})
    path, reused = cached_recording(out / "cache", config, progress=True)
    return path, (f"the simulated {config.scene} (seed {config.seed}, {config.seconds:.0f} s, "
                  f"{'reused from' if reused else 'generated in'} {path})")


MAP_NODE = "/super4dr_map_optimizer"
ODOMETRY_MODE = {True: "planar", False: "6-DoF"}
NODE_READY_TIMEOUT_S = 300.0  # generous: a node's first start without `make setup` compiles its kernels
# map_optimizer_node gathers odom_node's static points, not the raw scans (as the launch file's MAP_INPUT)
MAP_INPUT_REMAP = "radar/points:=radar/static_points"
# the map optimizer's gathering counters, from its ~/status, into metrics.json
GATHER_KEYS = ("keyframes_gathered", "scans_gathered", "poses_received", "dropped")
# the links from odom_node to map_optimizer_node, each end as its node reports it on /diagnostics: /odom (odom_node's
# publisher with the map optimizer and a probe; the map optimizer's subscription) and the static points
NODE_LINKS = {"odom_subscribers": 2, "odom_publishers": 1, "static_points_subscribers": 1, "radar_publishers": 1}


def _wait_optimized(probe, maps: list, status: list, timeout_s: float) -> dict[str, str]:
    """Spin until the optimized map arrives, with a progress bar fed by ~/status; the last status values."""
    from tqdm import tqdm

    last: dict[str, str] = {}
    bar = None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not maps:
        probe.spin_until(lambda: bool(maps) or bool(status), 1.0)
        while status:
            last = {kv.key: kv.value for kv in status.pop(0).status[0].values}
        if last.get("state") == "failed":
            break
        total = last.get("iterations", "0")
        if total.isdigit() and int(total) > 0:
            if bar is None:
                bar = tqdm(total=int(total), desc="optimize (map_optimizer_node)", unit="it")
            bar.n = int(last.get("iteration", "0"))
            bar.set_postfix(loss=last.get("loss"), psnr=last.get("psnr_db"), gaussians=last.get("gaussians"))
            bar.refresh()
    if bar is not None:
        bar.close()
    return last


@dataclass
class _Demo:
    """One demo run: the recording, what came back from the nodes, the timings."""

    out: Path
    bag: Path
    what: str  # the recording, in words
    gt: Any  # Trajectory
    n_scans: int
    camera: list[str]  # the recording's camera topics
    mapping: bool
    rate: float
    planar: bool = False  # odom_node's registration.planar
    timings: dict[str, float] = field(default_factory=dict)
    odoms: list = field(default_factory=list)
    dense: np.ndarray | None = None  # the optimized map's points
    last_status: dict[str, str] = field(default_factory=dict)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--bag", type=Path, default=None, help="recording to replay instead of the default")
    ap.add_argument("--rate", type=float, default=2.0, help="replay rate")
    ap.add_argument("--seconds", type=float, default=DEMO_SCENE["seconds"], help="length of the simulated drive")
    ap.add_argument("--iterations", type=int, default=DEMO_JOB["iterations"], help="map optimization iterations")
    ap.add_argument("--max-keyframes", type=int, default=DEMO_JOB["max_keyframes"],
                    help="keyframes given to the optimization")
    ap.add_argument("--max-gaussians", type=int, default=DEMO_JOB["max_gaussians"])
    ap.add_argument("--width", type=int, default=None,
                    help="render width of the map optimization (default: the node's, 320)")
    ap.add_argument("--no-mapping", action="store_true", help="odometry only")
    ap.add_argument("--planar", action=argparse.BooleanOptionalAction, default=None,
                    help="odom_node's planar registration (yaw, x, y steps: a ground vehicle on level ground); "
                         "default: on for the simulated street, off for --bag")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    from super4dr_ros.loopback import apply_loopback_env

    apply_loopback_env(int(os.environ.get("ROS_DOMAIN_ID", "77")))
    from super4dr_ros.probe import RosProbe

    t0 = time.monotonic()
    demo = _recording(args)
    print(f"demo: replaying {demo.what} through odom_node ({ODOMETRY_MODE[demo.planar]} registration)"
          f"{' and map_optimizer_node' if demo.mapping else ''} at {args.rate}x", flush=True)
    odom, mapper = _start(demo, args)
    probe = RosProbe("super4dr_demo")
    try:
        _replay(demo, probe, odom, mapper)
        if demo.mapping:
            _collect_map(demo, probe)
    finally:
        probe.close()
        stop(odom)
        stop(mapper)
    _report(demo, t0)
    return 0 if len(demo.odoms) == demo.n_scans and (not demo.mapping or demo.dense is not None) else 1


def _recording(args: argparse.Namespace) -> _Demo:
    """The recording (simulated and cached, or --bag) and what it holds."""
    from super4dr_core.io.bags import BagReader
    from super4dr_core.types import Trajectory

    t0 = time.monotonic()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag, what = _pick_recording(out, args.bag, args.seconds)
    with BagReader(bag) as reader:
        n_scans = reader.count("/radar/points")
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))
        names = {t.name for t in reader.topics()}
    camera = [t for t in ("/camera/image_raw", "/camera/image_raw/compressed", "/camera/camera_info") if t in names]
    mapping = not args.no_mapping and "/camera/camera_info" in camera and len(camera) >= 2
    planar = args.bag is None if args.planar is None else args.planar
    demo = _Demo(out=out, bag=bag, what=what, gt=gt, n_scans=n_scans, camera=camera, mapping=mapping, rate=args.rate,
                 planar=planar)
    demo.timings["recording (simulate or reuse)"] = time.monotonic() - t0
    return demo


def _start(demo: _Demo, args: argparse.Namespace) -> tuple[Any, Any]:
    """Both nodes (the map optimizer only with camera topics), the recording's extrinsics as their params file."""
    out, bag = demo.out, demo.bag
    bindir = Path(sys.prefix) / "bin"
    extrinsics = bag / "extrinsics.yaml" if bag.is_dir() else None
    params = ["--params-file", str(extrinsics)] if extrinsics is not None and extrinsics.exists() else []
    odom = start([str(bindir / "odom_node"), "--ros-args", *params, "-p", f"output.dir:={out}",
                  "-p", "input.qos:=reliable",  # reliable: lossless replay
                  "-p", f"registration.planar:={str(demo.planar).lower()}"], out / "odom_node.log")
    mapper = None
    if demo.mapping:
        spool = out / "spool"
        shutil.rmtree(spool, ignore_errors=True)  # a fresh run (a restarted node would resume it)
        shutil.rmtree(out / "maps", ignore_errors=True)
        # it gathers the odometry's static points of each scan (as the offline `load_recording`), not the raw ones
        mapper = start([str(bindir / "map_optimizer_node"), "--ros-args", *params,
                        "-r", MAP_INPUT_REMAP, "-p", f"spool_dir:={spool}",
                        "-p", f"output_dir:={out / 'maps'}", "-p", "input.qos:=reliable",
                        "-p", f"optimizer.iterations:={args.iterations}",
                        "-p", f"optimizer.max_gaussians:={args.max_gaussians}",
                        "-p", f"max_keyframes:={args.max_keyframes}",
                        *(["-p", f"optimizer.width:={args.width}"] if args.width else [])],
                   out / "map_optimizer_node.log")
    return odom, mapper


def _replay(demo: _Demo, probe: Any, odom: Any, mapper: Any) -> None:
    """Once the nodes say they are ready: the recording replayed into them, every odometry message recorded, and
    odom_node's map saved."""
    from nav_msgs.msg import Odometry

    out = demo.out
    demo.odoms = probe.record(Odometry, "/odom")
    # each node says when it is ready (a first start after an install may compile kernels: a long bound)
    wait_ready(odom, out / "odom_node.log", "odom_node", NODE_READY_TIMEOUT_S)
    if mapper is not None:
        wait_ready(mapper, out / "map_optimizer_node.log", "map_optimizer_node", NODE_READY_TIMEOUT_S)
    # matched, not only discovered: what odom_node publishes before the match would be lost (volatile)
    if not probe.spin_until(lambda: probe.matched("/odom") > 0, 30):
        raise NodeNotReady(f"odom_node is ready but /odom did not connect in 30 s; its last log lines:\n"
                           f"{log_tail(out / 'odom_node.log')}")
    if mapper is not None:
        _wait_nodes_connected(probe, out)
    t = time.monotonic()
    # the radar goes to odom_node, the camera to the map optimizer (it takes odom_node's static points): the
    # replay starts once every topic has matched its node
    replay = subprocess.Popen([str(Path(sys.prefix) / "bin" / "super4dr"), "replay", str(demo.bag),
                               "--rate", str(demo.rate), "--subscribers", "1", "--every-topic",
                               "--topics", "/radar/points", *(demo.camera if demo.mapping else [])],
                              start_new_session=True)
    probe.spin_until(lambda: len(demo.odoms) >= demo.n_scans, demo.n_scans * 0.1 / demo.rate + 60)
    replay.wait(60)
    demo.timings["replay + online odometry"] = time.monotonic() - t
    saved = probe.trigger("/super4dr_odometry/save_map")
    print(f"demo: {saved.message}")


def _wait_nodes_connected(probe: Any, out: Path, timeout_s: float = 30.0) -> None:
    """Until both ends of both links from odom_node to the map optimizer say they are matched (NODE_LINKS). Each
    node's discovery of the other is its own: the probe's match says nothing of it, and what is published before
    it would be lost to the keyframes."""
    ok, seen = probe.wait_diagnostics(NODE_LINKS, timeout_s)
    if not ok:
        raise NodeNotReady(f"odom_node and map_optimizer_node did not connect in {timeout_s:.0f} s (matched / "
                           f"needed: {', '.join(f'{k} {seen[k]}/{n}' for k, n in NODE_LINKS.items())}); the map "
                           f"optimizer's last log lines:\n{log_tail(out / 'map_optimizer_node.log')}")


def _collect_map(demo: _Demo, probe: Any) -> None:
    """The map optimizer's service called, its progress followed, the optimized map received."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    from msg_adapters.pointcloud import read_points

    maps = probe.record(PointCloud2, f"{MAP_NODE}/optimized_map", latched=True)
    status = probe.record(DiagnosticArray, f"{MAP_NODE}/status")
    # the last poses reach the gatherer (the node counts them on /diagnostics, once a status period); the scans and
    # images were sent before them
    got, seen = probe.wait_diagnostics({"poses_received": demo.n_scans}, 30.0)
    if not got:
        print(f"demo: map_optimizer_node counted {seen['poses_received']} of {demo.n_scans} odometry poses after "
              "30 s; optimizing what it gathered", flush=True)
    t = time.monotonic()
    started = probe.trigger(f"{MAP_NODE}/optimize")
    print(f"demo: {MAP_NODE}/optimize -> {started.message}", flush=True)
    if not started.success:
        raise RuntimeError(f"the map optimization did not start: {started.message}")
    status.clear()
    demo.last_status = _wait_optimized(probe, maps, status, 1200.0)
    demo.timings["map optimization (service call to map)"] = time.monotonic() - t
    if maps:
        pts = read_points(maps[0])
        demo.dense = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
        print(f"demo: {MAP_NODE}/optimized_map: {len(demo.dense)} points", flush=True)
    else:
        last = demo.last_status
        print(f"demo: no optimized map ({last.get('state', 'no status')}: {last.get('message', '')}); "
              f"see {demo.out / 'map_optimizer_node.log'}", flush=True)


def _report(demo: _Demo, t0: float) -> None:
    """metrics.json and report.md: the odometry against the ground truth, the maps against the reference; the
    timings from `t0` (the demo's start, monotonic)."""
    from msg_adapters.builders import odometry_to_pose
    from super4dr_core.eval.report import write_report
    from super4dr_core.eval.trajectory import evaluate_odometry, world_in_odom
    from super4dr_core.types import Trajectory

    out = demo.out
    t = time.monotonic()
    stamps, poses = zip(*(odometry_to_pose(m) for m in demo.odoms)) if demo.odoms else ((), ())
    est = Trajectory(list(stamps), list(poses))
    metrics = evaluate_odometry(demo.gt, est).as_dict()
    metrics.update({"recording": str(demo.bag), "registration": ODOMETRY_MODE[demo.planar], "scans": demo.n_scans,
                    "odometry_received": len(demo.odoms)})
    T_odom_world = world_in_odom(demo.gt, est)
    maps = _maps(out, demo.bag, demo.dense, demo.mapping, T_odom_world)
    if maps.metrics:
        metrics["maps"] = maps.metrics
    pose_error = _keyframe_pose_error(maps.job_dir, demo.bag, demo.gt, T_odom_world)
    if pose_error:
        metrics["keyframe_pose_error"] = pose_error
    gathering = {k: int(v) for k, v in demo.last_status.items() if k in GATHER_KEYS and v.isdigit()}
    if gathering:
        metrics["map_gathering"] = gathering
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    demo.timings["evaluation against the references"] = time.monotonic() - t
    demo.timings["total (before the report's figures)"] = time.monotonic() - t0
    what = f"{demo.what}; odom_node's registration: {ODOMETRY_MODE[demo.planar]}"
    report = write_report(out, recording=what, gt=demo.gt, est=est, odometry=metrics, maps=maps.maps,
                          map_metrics=maps.metrics, reference=maps.reference, job_dir=maps.job_dir,
                          job_metrics=maps.job_metrics, timings=demo.timings)
    print(json.dumps({k: v for k, v in metrics.items() if k != "maps"}, indent=2))
    for name, m in maps.metrics.items():
        print(f"demo: {name}: F-score {m['fscore']:.3f}, Chamfer {m['chamfer_m']:.3f} m, {m['points']} points")
    jm = maps.job_metrics or {}
    if "test_psnr_db" in jm:
        aligned = (f", {jm['test_psnr_aligned_db']:.2f} dB with their poses aligned to their images"
                   if "test_psnr_aligned_db" in jm else "")
        print(f"demo: held-out views: PSNR {jm['test_psnr_db']:.2f} dB at their odometry poses{aligned}")
    if gathering:
        print(f"demo: map_optimizer_node gathered {gathering.get('keyframes_gathered')} keyframes and "
              f"{gathering.get('scans_gathered')} scans on {gathering.get('poses_received')} odometry poses (of "
              f"{len(demo.odoms)} sent); {gathering.get('dropped')} images / scans dropped without a pose")
    for name, e in pose_error.items():
        print(f"demo: keyframe poses ({name}) against the ground truth: {e['translation_rmse_m']:.3f} m, "
              f"{e['rotation_mean_deg']:.2f} deg; between keyframes {e['relative_translation_rmse_m']:.3f} m, "
              f"{e['relative_rotation_mean_deg']:.2f} deg")
    print(f"demo: wrote {report} (figures beside it), trajectory.tum, trajectory_kitti.txt, map.ply, config.yaml, "
          f"metrics.json in {out}; {(time.monotonic() - t0) / 60:.1f} min in all")


def _keyframe_pose_error(job_dir: Path | None, bag: Path, gt, T_odom_world: np.ndarray) -> dict:
    """The map job's keyframe poses (as given, and refined) against the true camera poses at their stamps, in the
    odometry frame (the ground truth moved there by the trajectory alignment); {} without them."""
    from super4dr_core.eval.trajectory import poses_at
    from super4dr_core.io.trajectory_files import read_tum
    from super4dr_core.mapping.inputs import recording_config
    from super4dr_core.mapping.poses import pose_errors

    files = {k: job_dir / f"keyframe_poses_{k}.tum" for k in ("input", "refined")} if job_dir is not None else {}
    if not files or not all(f.exists() for f in files.values()):
        return {}
    cfg = recording_config(bag)
    T_base_camera = cfg.extrinsics.T_base_radar() @ cfg.extrinsics.T_radar_camera()
    out = {}
    for name, f in files.items():
        kf = read_tum(f)
        true = poses_at(gt, kf.stamps_ns)
        if true is None:
            return {}
        out[name] = pose_errors(kf.poses, T_odom_world @ true @ T_base_camera)
    return out


@dataclass
class _ReportMaps:
    maps: dict  # name -> (points, colours or None)
    metrics: dict  # name -> map metrics against the reference, in the views
    reference: np.ndarray | None  # in the odometry frame, cropped to the views
    job_dir: Path | None  # the map job's output folder
    job_metrics: dict | None


def _maps(out: Path, bag: Path, dense: np.ndarray | None, mapping: bool, T_odom_world: np.ndarray) -> _ReportMaps:
    """The maps of the report and their metrics against the recording's reference (when it has one), in the
    odometry frame (the reference moved there by the trajectory alignment)."""
    from super4dr_core.eval.maps import crop_to_views, evaluate_maps_in_views
    from super4dr_core.geometry import transform_points
    from super4dr_core.io.ply import read_points_colors_ply, read_points_ply, read_reference_map
    from super4dr_core.mapping.spool import KeyframeSpool

    maps: dict = {}
    metrics: dict = {}
    raw = read_points_ply(out / "map.ply") if (out / "map.ply").exists() else np.zeros((0, 3))
    maps["radar map (odom_node)"] = (raw, None)
    reference = read_reference_map(bag) if bag.is_dir() else None
    if reference is not None:
        reference = transform_points(T_odom_world, reference)
    jobs = sorted((out / "maps").glob("job_*")) if mapping else []
    job_dir = jobs[-1] if jobs else None
    job_metrics = None
    if job_dir is not None and (job_dir / "metrics.json").exists():
        job_metrics = json.loads((job_dir / "metrics.json").read_text())
    if dense is not None and job_dir is not None:
        pts, cols = read_points_colors_ply(job_dir / "dense_map.ply")
        maps["optimized map (map_optimizer_node)"] = (pts, cols)
    if reference is not None and mapping and len(raw):
        cams = [k.camera for k in KeyframeSpool(out / "spool").keyframes()]
        reference = crop_to_views(reference, cams)
        metrics = {k: v.as_dict() for k, v in evaluate_maps_in_views({k: p for k, (p, _) in maps.items()},
                                                                      reference, cams,
                                                                      reference_cropped=True).items()}
    return _ReportMaps(maps=maps, metrics=metrics, reference=reference, job_dir=job_dir, job_metrics=job_metrics)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except NodeNotReady as err:  # the cause is in the message (the node's last log lines)
        print(f"demo: error: {err}", file=sys.stderr)
        sys.exit(1)
