"""Soak benchmark: odom_node and map_optimizer_node fed for minutes with dense radar scans and camera images.

    python bench/bench_soak.py [--minutes 10] [--points 5000] [--rate 15] [--image-rate 10] [--mode geometric|learned]
                               [--spool-max-mb 200] [--live] [--param NAME:=VALUE] [--out out/bench/soak_<mode>.json]

The scans and images come from a simulated street long enough that the drive never passes the same place twice
(about 7.5 m/s: 4.5 km in 10 minutes), so both the odometry's maps and the spool must evict. They are simulated
before the nodes start, on every core, into a recording on disk (kept beside the results, for the next soak of the
same simulation: the other mode), and published from it on
the schedule of the sensors (reliable QoS, as a lossless recording would be); `--live` simulates them while they are
published instead (the simulator then takes about half a core beside the nodes). Reported: scans
sent and answered, latency publish -> /odom (p50 / p99 / max), each node's RSS (at 1 minute, at the end, the
largest), the odometry's map size (/map), the spool's size on disk against its bound, drift against the simulator's
ground truth. Issue 19's targets (5,000 points at 15 Hz): every scan answered, p99 <= 50 ms, RSS growth <= 50 MB from
minute 1 to minute 10. A 60-second run is part of `make test` (test/test_soak.py).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from super4dr_ros.loopback import apply_loopback_env  # noqa: E402

SHIPPED = ROOT / "super4dr_core" / "odometry" / "models" / "vod_xyz.pt"


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB), from /proc; nan where that is not readable."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far, from /proc; nan where that is not readable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.exists() else 0


def simulator(minutes: float, points: int, image_rate: float, image_width: int, seed: int):
    from super4dr_core.config import from_dict
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    return Simulator(from_dict(SimConfig, {
        "scene": "street", "seed": seed, "seconds": minutes * 60.0 + 1.0, "radar": {"points_per_scan": points},
        "camera": {"width": image_width, "height": image_width * 3 // 4, "rate_hz": image_rate or 10.0}}))


def events_of(sim, minutes: float, images: bool) -> list[tuple[float, int, int]]:
    """(time s, 0 radar | 1 camera, index) of every message, in time order."""
    radar = [(float(t), 0, k) for k, t in enumerate(sim.radar_times) if t < minutes * 60.0]
    camera = [(float(t), 1, k) for k, t in enumerate(sim.camera_times) if t < minutes * 60.0] if images else []
    return sorted(radar + camera)


def produce(queue, minutes: float, points: int, image_rate: float, image_width: int, seed: int) -> None:
    """Producer process: simulate every message in time order into `queue` (a scan or an image each), so that the
    bench's own process only publishes and receives (rendering in it delayed the receipt of answers)."""
    sim = simulator(minutes, points, image_rate, image_width, seed)
    for _, kind, k in events_of(sim, minutes, image_rate > 0):
        if kind == 0:
            queue.put((kind, sim.radar_scan(k).scan))
        else:
            frame = sim.camera_frame(k)
            queue.put((kind, (frame.stamp_ns, frame.image)))


CHUNK = 150  # messages per file of the recording rendered ahead (10 s of scans, 15 s of images)
_SIM = None  # the simulator of a rendering worker


def _render_init(minutes: float, points: int, image_rate: float, image_width: int, seed: int) -> None:
    global _SIM
    _SIM = simulator(minutes, points, image_rate, image_width, seed)


def _render_chunk(job: tuple[Path, int, int, int]) -> int:
    """Render messages start..stop-1 of one kind (0 radar, 1 camera) into one .npz file; returns how many."""
    directory, kind, start, stop = job
    name = directory / f"{'radar' if kind == 0 else 'camera'}_{start // CHUNK:05d}.npz"
    if kind == 0:
        scans = [_SIM.radar_scan(k).scan for k in range(start, stop)]
        np.savez(name, xyz=np.concatenate([s.xyz for s in scans]), rrv=np.concatenate([s.rrv for s in scans]),
                 rcs=np.concatenate([s.rcs for s in scans]), offsets=np.cumsum([0] + [len(s) for s in scans]),
                 stamps=np.array([s.stamp_ns for s in scans], np.int64))
    else:
        frames = [_SIM.camera_frame(k) for k in range(start, stop)]
        np.savez(name, images=np.stack([f.image for f in frames]),
                 stamps=np.array([f.stamp_ns for f in frames], np.int64))
    return stop - start


def render_ahead(directory: Path, args: argparse.Namespace, counts: tuple[int, int]) -> None:
    """Simulate the first counts[0] scans and counts[1] images into `directory`, on every core."""
    from tqdm import tqdm

    directory.mkdir(parents=True, exist_ok=True)
    jobs = [(directory, kind, start, min(start + CHUNK, n)) for kind, n in enumerate(counts)
            for start in range(0, n, CHUNK)]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(os.cpu_count() or 1, _render_init, (args.minutes, args.points, args.image_rate, args.image_width,
                                                        args.seed)) as pool, \
            tqdm(total=sum(counts), unit="msg", desc="simulating the recording", file=sys.stdout) as bar:
        for n in pool.imap_unordered(_render_chunk, jobs):
            bar.update(n)


def cached_render(args: argparse.Namespace, sim, counts: tuple[int, int]) -> Path:
    """`render_ahead`'s recording of these messages beside the results (`args.out`'s folder), reused by a later
    soak of the same simulation (`make bench-soak`'s second mode: 6 minutes less), keyed as
    `sim.record.cached_recording` keys its recordings (`simulation_digest`); written under a temporary name and
    renamed, and the recordings of other simulations there are removed (each is about 1.3 GB at the defaults)."""
    from super4dr_core.sim.record import simulation_digest

    path = args.out.parent / f"soak_recording_{simulation_digest(sim.config, counts=list(counts))}"
    if path.is_dir():
        print(f"reusing the simulated recording {path}")
        return path
    for old in args.out.parent.glob("soak_recording_*"):
        shutil.rmtree(old, ignore_errors=True)
    tmp = path.with_name(path.name + ".partial")
    render_ahead(tmp, args, counts)
    tmp.rename(path)
    return path


class Recording:
    """The messages `render_ahead` wrote, read back one file at a time (in the schedule's order)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._files: dict[int, tuple[int, dict]] = {}  # kind -> (chunk, its arrays)

    def _chunk(self, kind: int, k: int) -> dict:
        c = k // CHUNK
        if self._files.get(kind, (-1, None))[0] != c:
            name = self.directory / f"{'radar' if kind == 0 else 'camera'}_{c:05d}.npz"
            with np.load(name) as f:
                self._files[kind] = (c, {key: f[key] for key in f.files})
        return self._files[kind][1]

    def get(self, kind: int, k: int):
        """Scan k (a RadarScan) or image k ((stamp_ns, image))."""
        from super4dr_core.types import RadarScan

        f, i = self._chunk(kind, k), k % CHUNK
        if kind == 1:
            return int(f["stamps"][i]), f["images"][i]
        a, b = f["offsets"][i], f["offsets"][i + 1]
        return RadarScan(int(f["stamps"][i]), "radar", f["xyz"][a:b], f["rrv"][a:b], f["rcs"][a:b])


def soak(args: argparse.Namespace) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from msg_adapters import intrinsics_to_camera_info, numpy_to_image, scan_to_pointcloud2
    from msg_adapters.builders import odometry_to_pose
    from msg_adapters.image import CameraIntrinsics
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.types import Trajectory
    from super4dr_ros.probe import RosProbe
    from super4dr_ros.procs import start, stop, wait_ready

    sim = simulator(args.minutes, args.points, args.image_rate, args.image_width, args.seed)
    n_scans = int(np.count_nonzero(sim.radar_times < args.minutes * 60.0))
    work = args.out.with_suffix("")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    bindir = Path(sys.prefix) / "bin"
    extrinsics = work / "extrinsics.yaml"
    from super4dr_core.sim.record import extrinsics_params

    extrinsics.write_text(extrinsics_params(sim))
    model = ["-p", f"model.path:={args.model}"] if args.mode == "learned" else []
    odom_cmd = [str(bindir / "odom_node"), "--ros-args", "--params-file", str(extrinsics), *model,
                "-p", "input.qos:=reliable", "-p", f"output.dir:={work / 'odom'}",
                *[a for p in args.param for a in ("-p", p)]]
    map_cmd = [str(bindir / "map_optimizer_node"), "--ros-args", "--params-file", str(extrinsics),
               "-p", "input.qos:=reliable", "-p", f"spool_dir:={work / 'spool'}",
               "-p", f"spool_max_bytes:={int(args.spool_max_mb * 1e6)}", "-p", f"output_dir:={work / 'maps'}"]
    events = events_of(sim, args.minutes, args.image_rate > 0)
    n_images = sum(kind for _, kind, _ in events)
    recording = None
    if not args.live:  # before the nodes start: the simulator does not compete with them
        recording = Recording(cached_render(args, sim, (n_scans, n_images)))
    odom = start(odom_cmd, work / "odom_node.log")
    mapper = start(map_cmd, work / "map_optimizer_node.log")
    probe = RosProbe("super4dr_soak_bench")
    sent: dict[int, float] = {}
    latency_ms: list[float] = []
    odoms: list = []
    map_points = [0]
    heap_trims = [0, None]  # odom_node's malloc_trim calls (at most once a second) and the longest (ms)
    spool_status: dict[str, str] = {}
    rss: list[tuple[float, float, float]] = []  # (s since the first scan, odom_node MB, map_optimizer_node MB)

    def on_odom(msg) -> None:
        key = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if key in sent:
            latency_ms.append(1000.0 * (time.perf_counter() - sent.pop(key)))
        odoms.append(odometry_to_pose(msg))

    def on_map(msg) -> None:
        map_points[0] = msg.width * msg.height

    node_ms: list[tuple[float, float]] = []  # odom_node's own per-second maxima (/diagnostics): to /odom, in all

    def on_diagnostics(msg) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if "max_ms_per_scan" in values and int(values.get("scans_last_s", "0")):
                node_ms.append((float(values["max_ms_to_odom"]), float(values["max_ms_per_scan"])))
            if "heap_trims" in values:
                heap_trims[:] = [int(values["heap_trims"]), float(values["heap_trim_max_ms"])]

    def on_status(msg) -> None:
        spool_status.update({kv.key: kv.value for kv in msg.status[0].values})

    node = probe.node
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Odometry, "/odom", on_odom, QoSProfile(depth=1000))
    node.create_subscription(PointCloud2, "/map", on_map, QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(DiagnosticArray, "/super4dr_map_optimizer/status", on_status, 10)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    radar_pub = node.create_publisher(PointCloud2, "/radar/points", reliable)
    image_pub = node.create_publisher(Image, "/camera/image_raw", 10)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", 10)
    K = sim.camera.K
    intr = CameraIntrinsics(width=sim.config.camera.width, height=sim.config.camera.height, K=K, D=np.zeros(5),
                            distortion_model="plumb_bob", P=np.hstack([K, np.zeros((3, 1))]), frame_id="camera")
    producer = None
    if args.live:
        ctx = multiprocessing.get_context("spawn")
        queue = ctx.Queue(maxsize=60)  # a few seconds ahead of the schedule
        producer = ctx.Process(target=produce, args=(queue, args.minutes, args.points, args.image_rate,
                                                     args.image_width, args.seed), daemon=True)
        producer.start()
    try:
        wait_ready(odom, work / "odom_node.log", "odom_node")
        wait_ready(mapper, work / "map_optimizer_node.log", "map_optimizer_node")
        if not probe.spin_until(lambda: radar_pub.get_subscription_count() >= 2
                                and node.count_publishers("/odom") > 0, 30):
            raise RuntimeError("the nodes are up but their radar subscriptions or /odom were not discovered in 30 s")
        def cpu_now() -> dict[str, float]:
            return {"odom_node": cpu_s(odom.pid), "map_optimizer_node": cpu_s(mapper.pid),
                    "publisher (this bench)": sum(os.times()[:2])}

        cpu0 = cpu_now()
        t0 = time.perf_counter()
        t_rss = 0.0
        for t, kind, k in events:
            if producer is None:
                item = recording.get(kind, k)
            else:
                kind_, item = queue.get(timeout=120)  # the producer's first message waits for its imports
                assert kind_ == kind, "the producer's messages are in the schedule's order"
            if kind == 0:
                msg, stamp = scan_to_pointcloud2(item), item.stamp_ns
            else:
                stamp = item[0]
                msg = numpy_to_image(item[1], sim.camera.encoding, stamp, "camera")
            while time.perf_counter() < t0 + t:
                probe.executor.spin_once(timeout_sec=max(0.0, t0 + t - time.perf_counter()))
            if kind == 0:
                sent[stamp] = time.perf_counter()
                radar_pub.publish(msg)
            else:
                image_pub.publish(msg)
                info_pub.publish(intrinsics_to_camera_info(intr, stamp))
            if t >= t_rss:
                rss.append((t, rss_mb(odom.pid), rss_mb(mapper.pid)))
                t_rss += 1.0
        probe.spin_until(lambda: not sent, 30.0)  # the last answers
        probe.spin_until(lambda: False, 2.0)  # the last map and status
        rss.append((args.minutes * 60.0, rss_mb(odom.pid), rss_mb(mapper.pid)))
        cpu = {k: v - cpu0[k] for k, v in cpu_now().items()}
        wall = time.perf_counter() - t0
    finally:
        if producer is not None:
            producer.kill()
        probe.close()
        stop(odom)
        stop(mapper)
    lat = np.asarray(latency_ms)
    est = Trajectory(*zip(*odoms)) if odoms else None
    stamps = np.asarray(sim.radar_stamps_ns[:n_scans])
    gt = sim.ground_truth((stamps - sim.start_ns) * 1e-9)
    drift = evaluate_odometry(gt, est).as_dict() if est is not None and len(odoms) > 10 else {}
    times = np.array([r[0] for r in rss])

    def at(t: float, col: int) -> float:
        return float(rss[int(np.argmin(np.abs(times - t)))][col])

    end = float(times[-1])

    def trend(col: int) -> float | None:
        """The median RSS of the last minute minus that of the second: the growth without the sawtooth of the
        transient arrays (20-50 MB), of which the two samples of `growth` each catch some phase."""
        if end < 180.0:
            return None
        values = np.array([r[col] for r in rss])
        return float(np.median(values[times >= end - 60.0]) - np.median(values[(times >= 60.0) & (times < 120.0)]))

    one = min(60.0, end / 3)  # "minute 1"; in a run of a minute, its first third
    result = {
        "mode": args.mode, "simulated": "live" if args.live else "ahead", "points": args.points,
        "rate_hz": float(sim.config.radar.rate_hz),
        "image_rate_hz": float(sim.config.camera.rate_hz) if n_images else 0.0,
        "minutes": args.minutes, "sent": n_scans, "answered": int(lat.size), "images_sent": n_images,
        "latency_ms": {k: float(np.percentile(lat, q)) if lat.size else None
                       for k, q in (("p50", 50), ("p99", 99), ("max", 100))},
        "rss_mb": {name: {"at_s": one, "at_1": at(one, col), "end": at(end, col),
                          "max": float(np.nanmax([r[col] for r in rss])), "growth": at(end, col) - at(one, col),
                          "trend": trend(col)}
                   for name, col in (("odom_node", 1), ("map_optimizer_node", 2))},
        "node_ms": {"to_odom_max": max((m[0] for m in node_ms), default=None),
                    "per_scan_max": max((m[1] for m in node_ms), default=None),
                    "to_odom_p50_of_1s_max": float(np.median([m[0] for m in node_ms])) if node_ms else None,
                    "heap_trims": heap_trims[0], "heap_trim_max": heap_trims[1]},
        "cpu_percent": {k: 100.0 * v / wall for k, v in cpu.items()},
        "map_points": map_points[0],
        "spool": {"bytes_on_disk": dir_bytes(work / "spool"), "max_bytes": int(args.spool_max_mb * 1e6),
                  "dropped_scans": int(spool_status.get("spool_dropped_scans", "0")),
                  "dropped_keyframes": int(spool_status.get("spool_dropped_keyframes", "0")),
                  "keyframes": spool_status.get("keyframes")},
        "drift": {k: drift.get(k) for k in ("t_rel", "r_rel", "ate_rmse_m", "path_length_m")},
        "rss_trace": rss,
        "latency_trace_ms": [round(v, 2) for v in latency_ms],
    }
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--points", type=int, default=5000, help="radar points per scan")
    ap.add_argument("--image-rate", type=float, default=10.0, help="camera images per second (0: none)")
    ap.add_argument("--image-width", type=int, default=160, help="simulated camera width (4:3)")
    ap.add_argument("--mode", choices=["geometric", "learned"], default="geometric")
    ap.add_argument("--model", default=str(SHIPPED), help="checkpoint of the learned mode")
    ap.add_argument("--spool-max-mb", type=float, default=200.0, help="the map optimizer's spool bound")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="another odom_node parameter (repeatable), e.g. registration.local_map_points:=0")
    ap.add_argument("--live", action="store_true", help="simulate while publishing (beside the nodes)")
    ap.add_argument("--out", type=Path, default=None, help="JSON (default out/bench/soak_<mode>.json)")
    args = ap.parse_args(argv)
    args.out = args.out or Path(f"out/bench/soak_{args.mode}.json")
    if args.out.suffix != ".json":  # the run's folder is the JSON's path without its suffix
        ap.error(f"--out must name a .json file, got {args.out}")
    apply_loopback_env(int(os.environ.get("ROS_DOMAIN_ID", "77")))
    r = soak(args)
    lat, rss, sp = r["latency_ms"], r["rss_mb"], r["spool"]
    print(f"soak {r['mode']} (simulated {r['simulated']}), {r['minutes']:g} min of {r['points']} points at "
          f"{r['rate_hz']:g} Hz + {r['images_sent']} images: answered {r['answered']}/{r['sent']}, latency p50 "
          f"{lat['p50']:.1f} / p99 {lat['p99']:.1f} / max {lat['max']:.1f} ms")
    for name, m in rss.items():
        print(f"  {name}: RSS {m['at_1']:.0f} MB at {m['at_s']:.0f} s, {m['end']:.0f} MB at the end "
              f"(growth {m['growth']:+.0f} MB), max {m['max']:.0f} MB"
              + ("" if m["trend"] is None else f"; median of the last minute against the second {m['trend']:+.0f} MB"))
    nm = r["node_ms"]
    print(f"  odom_node's own time per scan (/diagnostics): to /odom at most {nm['to_odom_max']:.1f} ms (median of "
          f"the per-second maxima {nm['to_odom_p50_of_1s_max']:.1f}), all work at most {nm['per_scan_max']:.1f} ms"
          + ("" if nm["heap_trim_max"] is None else f"; {nm['heap_trims']} heap trims, the longest "
                                                    f"{nm['heap_trim_max']:.1f} ms"))
    print("  CPU: " + ", ".join(f"{k} {v:.0f} %" for k, v in r["cpu_percent"].items()))
    print(f"  odometry map {r['map_points']} points; spool {sp['bytes_on_disk'] / 1e6:.0f} MB on disk (bound "
          f"{sp['max_bytes'] / 1e6:.0f} MB, {sp['dropped_scans']} scans dropped); drift t_rel "
          f"{r['drift']['t_rel']:.4f} r_rel {r['drift']['r_rel']:.4f} ATE {r['drift']['ate_rmse_m']:.2f} m over "
          f"{r['drift']['path_length_m']:.0f} m")
    if r["points"] == 5000:
        met = (r["answered"] == r["sent"] and lat["p99"] <= 50.0 and rss["odom_node"]["growth"] <= 50.0)
        print(f"  issue 19 target (all answered, p99 <= 50 ms, odom_node RSS growth <= 50 MB): "
              f"{'met' if met else 'missed'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(r, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
