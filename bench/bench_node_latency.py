"""Benchmark: odom_node latency (PointCloud2 publish -> Odometry receive) at 15 Hz, across processes, loopback DDS.

    python bench/bench_node_latency.py [--bag ../shared/data/vod_radar_xyz/vod_delft_24] [--count 300]
                                       [--points N] [--rate 15] [--qos sensor_data|reliable] [--model CKPT]
Without the bag, or with --points (dense radar: N points per scan, x y z v_r rcs), the scans come from the
simulated street (super4dr_core.sim).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from super4dr_ros.loopback import apply_loopback_env  # noqa: E402

apply_loopback_env(int(os.environ.get("ROS_DOMAIN_ID", "77")))


def load_scans(bag: Path | None, points: int = 0):
    if bag is not None and bag.exists() and not points:
        from super4dr_core.io.bags import BagReader

        with BagReader(bag) as b:
            return list(b.radar_scans("/radar/points")), str(bag)
    from super4dr_core.config import from_dict
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    radar = {"points_per_scan": points} if points else {}
    sim = Simulator(from_dict(SimConfig, {"scene": "street", "seconds": 20.0, "radar": radar}))
    n = f", {points} points per scan" if points else ""
    return [sim.radar_scan(k).scan for k in range(len(sim.radar_times))], f"simulated street (20 s{n})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT.parent / "shared/data/vod_radar_xyz/vod_delft_24")
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--rate", type=float, default=15.0)
    ap.add_argument("--points", type=int, default=0, help="simulated dense scans of this many points")
    ap.add_argument("--qos", choices=["sensor_data", "reliable"], default="sensor_data")
    ap.add_argument("--model", default="", help="checkpoint for the learned mode (model.path; default geometric)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="another odom_node parameter (repeatable), e.g. heap_trim_period_s:=0")
    ap.add_argument("--out", type=Path, default=Path("out/bench/node_latency.json"))
    args = ap.parse_args()

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    from msg_adapters import scan_to_pointcloud2

    scans, source = load_scans(args.bag, args.points)
    from super4dr_ros.procs import start, stop, wait_ready

    args.out.parent.mkdir(parents=True, exist_ok=True)
    log = args.out.with_suffix(".node.log")
    node_proc = start([os.environ.get("BENCH_NODE", str(Path(sys.prefix) / "bin" / "odom_node")), "--ros-args", "-p",
                       "map.publish_period_s:=" + os.environ.get("BENCH_MAP_PERIOD", "1.0"), "-p",
                       f"input.qos:={args.qos}"] + (["-p", f"model.path:={args.model}"] if args.model else [])
                      + [a for p in args.param for a in ("-p", p)], log)
    wait_ready(node_proc, log, "odom_node")
    rclpy.init()
    node = rclpy.create_node("super4dr_latency_bench")
    sent: dict[int, tuple[int, float]] = {}
    latency_ms: list[float] = []
    index: list[int] = []

    def on_odom(msg: Odometry) -> None:
        key = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if key in sent:
            i, t_sent = sent.pop(key)
            latency_ms.append(1000 * (time.perf_counter() - t_sent))
            index.append(i)

    pub = node.create_publisher(PointCloud2, "radar/points",
                                qos_profile_sensor_data if args.qos == "sensor_data" else 100)
    node.create_subscription(Odometry, "odom", on_odom, 100)
    try:
        deadline = time.monotonic() + 20
        while (pub.get_subscription_count() == 0 or node.count_publishers("odom") == 0) and \
                time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        period = 1.0 / args.rate
        t_next = time.perf_counter()
        stamp0 = time.time_ns()
        for i in range(args.count):
            scan = scans[i % len(scans)]
            scan.stamp_ns = stamp0 + int(i * period * 1e9)  # monotonic stamps across wrap-arounds
            msg = scan_to_pointcloud2(scan)
            while time.perf_counter() < t_next:
                rclpy.spin_once(node, timeout_sec=max(0.0, t_next - time.perf_counter()))
            sent[scan.stamp_ns] = (i, time.perf_counter())
            pub.publish(msg)
            t_next += period
        end = time.monotonic() + 3
        while sent and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop(node_proc)
    lat = np.asarray(latency_ms)
    result = {"source": source, "mode": "learned" if args.model else "geometric", "rate_hz": args.rate,
              "sent": args.count, "received": int(lat.size),
              "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
              "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
              "worst": [[index[k], round(latency_ms[k], 2)] for k in np.argsort(lat)[::-1][:10]],
              "latency_ms_by_scan": [[i, round(ms, 2)] for i, ms in zip(index, latency_ms)]}
    print(f"node latency at {args.rate:.0f} Hz ({source}, {result['mode']}): received {lat.size}/{args.count}, "
          f"p50 {result['p50_ms']:.2f} ms, p99 {result['p99_ms']:.2f} ms")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
