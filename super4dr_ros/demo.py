"""`make demo`: replay a recording through odom_node and write trajectory, map, metrics and a plot.

Recording: the embedded simulated street (30 s of 4D radar + camera with ground truth, super4dr_core.sim),
generated on first use and cached in the output folder by scene, seed and version; or any recording given with
--bag (a real one: ../shared/data/vod_radar_xyz/vod_delft_12). A recording folder's extrinsics.yaml, when there,
is passed to the node as a params file.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

DEMO_SCENE = {"scene": "street", "seed": 0, "seconds": 30.0}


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


def _plot(gt, est, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(gt.positions[:, 0], gt.positions[:, 1], "k-", label="ground truth")
    ax.plot(est.positions[:, 0], est.positions[:, 1], "r--", label="super4dr (odom_node)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/demo"))
    ap.add_argument("--bag", type=Path, default=None, help="recording to replay instead of the default")
    ap.add_argument("--rate", type=float, default=2.0, help="replay rate")
    ap.add_argument("--seconds", type=float, default=DEMO_SCENE["seconds"], help="length of the simulated drive")
    args = ap.parse_args(argv)

    from super4dr_ros.loopback import apply_loopback_env

    apply_loopback_env(int(os.environ.get("ROS_DOMAIN_ID", "77")))
    from nav_msgs.msg import Odometry

    from msg_adapters.builders import odometry_to_pose
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.io.bags import BagReader
    from super4dr_core.types import Trajectory
    from super4dr_ros.probe import RosProbe

    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag, what = _pick_recording(out, args.bag, args.seconds)
    print(f"demo: replaying {what} through odom_node at {args.rate}x", flush=True)
    with BagReader(bag) as reader:
        n_scans = reader.count("/radar/points")
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))

    bindir = Path(sys.prefix) / "bin"
    node_log = open(out / "odom_node.log", "wb")
    extrinsics = bag / "extrinsics.yaml" if bag.is_dir() else None
    params = ["--params-file", str(extrinsics)] if extrinsics is not None and extrinsics.exists() else []
    node = subprocess.Popen([str(bindir / "odom_node"), "--ros-args", *params, "-p", f"output.dir:={out}",
                             "-p", "input.qos:=reliable"],  # lossless replay
                            stdout=node_log, stderr=subprocess.STDOUT, start_new_session=True)
    probe = RosProbe("super4dr_demo")
    try:
        odoms = probe.record(Odometry, "/odom")
        if not probe.spin_until(lambda: probe.node.count_publishers("/odom") > 0, 20):
            raise RuntimeError(f"odom_node did not come up; see {out / 'odom_node.log'}")
        replay = subprocess.Popen([str(bindir / "super4dr"), "replay", str(bag), "--rate", str(args.rate),
                                   "--topics", "/radar/points"], start_new_session=True)
        probe.spin_until(lambda: len(odoms) >= n_scans, n_scans * 0.1 / args.rate + 60)
        replay.wait(30)
        saved = probe.trigger("/super4dr_odometry/save_map")
        print(f"demo: {saved.message}")
    finally:
        probe.close()
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGINT)
            node.wait(10)
    stamps, poses = zip(*(odometry_to_pose(m) for m in odoms)) if odoms else ((), ())
    est = Trajectory(list(stamps), list(poses))
    metrics = evaluate_odometry(gt, est).as_dict()
    metrics.update({"recording": str(bag), "scans": n_scans, "odometry_received": len(odoms)})
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    _plot(gt, est, out / "trajectory.png", f"{bag.name}\nt_rel {metrics['t_rel']:.3f} m/m, "
                                            f"r_rel {metrics['r_rel']:.3f} deg/m, ATE {metrics['ate_rmse_m']:.2f} m")
    print(json.dumps(metrics, indent=2))
    print(f"demo: wrote trajectory.tum, trajectory_kitti.txt, map.ply, config.yaml, metrics.json, trajectory.png "
          f"in {out}")
    return 0 if len(odoms) == n_scans else 1


if __name__ == "__main__":
    sys.exit(main())
