"""`make demo`'s entry point on a small simulated recording: every output file, metrics against ground truth."""

from __future__ import annotations

import json
import sys

from proc_helpers import run
from super4dr_core.sim import simple_world


def test_demo_writes_trajectory_map_metrics_and_plot(tmp_path):
    simple_world.record(tmp_path / "rec", 60, seed=1)
    out = tmp_path / "demo"
    r = run([sys.executable, "-m", "super4dr_ros.demo", "--bag", str(tmp_path / "rec"), "--rate", "4", "--out",
             str(out)], timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("trajectory.tum", "trajectory_kitti.txt", "map.ply", "config.yaml", "metrics.json",
                 "trajectory.png", "odom_node.log"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["odometry_received"] == metrics["scans"] == 60
    assert metrics["ate_rmse_m"] < 0.3
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
