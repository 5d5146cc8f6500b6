"""Cold start of both nodes: seconds from the process start to its topics and services in the ROS graph
(advertised) and to its readiness line (kernels loaded), after `make setup` (numba cache warm) and on a first start
without the warm-up (an empty NUMBA_CACHE_DIR: what `pip install` alone leaves). Target: advertised <= 5 s in both.

    python bench/bench_cold_start.py [--repeats 3] [--out out/bench/cold_start.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_ADVERTISED_S = 5.0
NODES = {  # executable -> what must be in the graph (a topic it publishes, a service it offers), its output params
    "odom_node": ("/odom", "/super4dr_odometry/save_map", ("output.dir",)),
    "map_optimizer_node": ("/super4dr_map_optimizer/status", "/super4dr_map_optimizer/optimize",
                           ("spool_dir", "output_dir")),
}


def measure(probe, exe: str, env: dict[str, str], workdir: Path) -> dict[str, float]:
    from super4dr_ros.procs import is_ready, log_tail, start, stop

    topic, service, outputs = NODES[exe]
    log = workdir / f"{exe}.log"
    params = [arg for name in outputs for arg in ("-p", f"{name}:={workdir / name}")]
    t0 = time.monotonic()
    proc = start([str(Path(sys.prefix) / "bin" / exe), "--ros-args", *params], log, env=env)
    advertised = ready = None
    try:
        while time.monotonic() - t0 < 300 and (advertised is None or ready is None):
            probe.spin_until(lambda: False, 0.02)
            now = time.monotonic() - t0
            if advertised is None and probe.node.count_publishers(topic) > 0 and \
                    service in {n for n, _ in probe.node.get_service_names_and_types()}:
                advertised = now
            if ready is None and is_ready(log):
                ready = now
            if proc.poll() is not None:
                raise RuntimeError(f"{exe} exited: {log_tail(log)}")
    finally:
        stop(proc)
    return {"advertised_s": advertised, "ready_s": ready}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("out/bench/cold_start.json"))
    args = ap.parse_args()

    from super4dr_ros.loopback import apply_loopback_env

    apply_loopback_env(int(os.environ.get("ROS_DOMAIN_ID", "77")))
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    from super4dr_ros.probe import RosProbe

    probe = RosProbe("super4dr_cold_start_bench")
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for exe in NODES:
                for case in ["after make setup"] * args.repeats + ["first start, nothing compiled"]:
                    env = dict(os.environ)
                    if case.startswith("first"):
                        env["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(dir=tmp)
                    r = measure(probe, exe, env, Path(tempfile.mkdtemp(dir=tmp)))
                    rows.append({"node": exe, "case": case, **r})
                    print(f"{exe:20s} {case:30s} advertised {r['advertised_s']:.2f} s, ready {r['ready_s']:.2f} s",
                          flush=True)
    finally:
        probe.close()
    worst = max(r["advertised_s"] for r in rows)
    met = worst <= TARGET_ADVERTISED_S
    print(f"worst time to advertised: {worst:.2f} s (target <= {TARGET_ADVERTISED_S:.0f} s): "
          f"{'met' if met else 'NOT met'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows, "worst_advertised_s": worst, "met": met}, indent=2))
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
