"""The soak benchmark's 60-second run (bench/bench_soak.py, the 10-minute one is `make bench-soak`): 5,000-point
scans at 15 Hz and 160x120 images at 10 Hz from a simulated drive into odom_node and map_optimizer_node."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import ROOT, TEST_DOMAIN_ID


def test_a_minute_of_dense_scans_and_images_loses_nothing_and_memory_stays_bounded(tmp_path):
    out = tmp_path / "soak.json"
    env = dict(os.environ, ROS_DOMAIN_ID=str(TEST_DOMAIN_ID))
    run = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_soak.py"), "--minutes", "1",
                          "--spool-max-mb", "40", "--out", str(out)], capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["sent"] == 900 and r["images_sent"] == 600
    assert r["answered"] == r["sent"], run.stdout  # reliable input: every scan answered, none lost
    # latency bounded (no queue that grows): the targets (p99 <= 50 ms) are the benchmark's, on a quiet machine
    assert r["latency_ms"]["max"] < 1000.0, r["latency_ms"]
    for node in ("odom_node", "map_optimizer_node"):
        assert r["rss_mb"][node]["growth"] < 60.0, r["rss_mb"]  # from 20 s to 60 s
    # odom_node gives its heap's free pages back (at most once a second, when its RSS grew 16 MB since the last trim:
    # the first minute's map and transient arrays always do)
    assert r["node_ms"]["heap_trims"] >= 1, r["node_ms"]
    # 60 s of 5,000-point scans is about 65 MB of spool: the 40 MB bound drops the oldest scans, on disk too
    spool = r["spool"]
    assert spool["dropped_scans"] > 0 and spool["bytes_on_disk"] <= spool["max_bytes"] + 2_000_000, spool
    assert r["map_points"] > 10_000
    assert r["drift"]["t_rel"] < 0.05, r["drift"]  # the odometry kept tracking (0.008 measured)
