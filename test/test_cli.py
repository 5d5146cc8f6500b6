"""The `super4dr` command through its console script: odometry, eval, topics, error messages."""

from __future__ import annotations

import json

import numpy as np

from super4dr_core.sim import simple_world as synthetic
from proc_helpers import exe, run
from super4dr_core.io.trajectory_files import read_tum, write_tum
from super4dr_core.types import Trajectory


def _synthetic_bag(path, n=40):
    return synthetic.record(path, n, movers=0)


def test_odometry_command_writes_everything(tmp_path):
    _, truth = _synthetic_bag(tmp_path / "rec")
    out = tmp_path / "out"
    r = run([exe("super4dr"), "odometry", str(tmp_path / "rec"), "--gt-topic", "/ground_truth/odom",
             "--out", str(out)])
    assert r.returncode == 0, r.stderr
    for name in ("trajectory.tum", "trajectory_kitti.txt", "map.ply", "config.yaml", "metrics.json"):
        assert (out / name).exists(), name
    assert "odometry" in r.stderr  # tqdm progress bar
    summary = json.loads(r.stdout)
    assert summary["scans"] == 40 and summary["statuses"]["registered"] == 39
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 40 and metrics["ate_rmse_m"] < 0.2
    assert len(read_tum(out / "trajectory.tum")) == 40

    # eval of the files just written reproduces metrics.json
    gt_tum = tmp_path / "gt.tum"
    write_tum(Trajectory(read_tum(out / "trajectory.tum").stamps_ns, np.asarray(truth)), gt_tum)
    r = run([exe("super4dr"), "eval", "--gt", str(gt_tum), "--est", str(out / "trajectory.tum")])
    assert r.returncode == 0, r.stderr
    assert abs(json.loads(r.stdout)["ate_rmse_m"] - metrics["ate_rmse_m"]) < 1e-6


def test_topics_command(tmp_path):
    _synthetic_bag(tmp_path / "rec", 5)
    r = run([exe("super4dr"), "topics", str(tmp_path / "rec")])
    assert r.returncode == 0
    assert "/radar/points" in r.stdout and "sensor_msgs/msg/PointCloud2" in r.stdout and " 5" in r.stdout


def test_bad_input_gives_a_message_not_a_traceback(tmp_path):
    _synthetic_bag(tmp_path / "rec", 5)
    cases = [
        (["odometry", str(tmp_path / "missing"), "--out", str(tmp_path / "o")], "recording not found"),
        (["odometry", str(tmp_path / "rec"), "--topic", "/nope", "--out", str(tmp_path / "o")], "not in"),
        (["odometry", str(tmp_path / "rec"), "--topic", "/ground_truth/odom", "--out", str(tmp_path / "o")],
         "expected sensor_msgs/msg/PointCloud2"),
        (["eval", "--gt", str(tmp_path / "nope.tum"), "--est", str(tmp_path / "nope.tum")], "not found"),
    ]
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text("registration:\n  max_iteration: 3\n")
    cases.append((["odometry", str(tmp_path / "rec"), "--config", str(bad_cfg), "--out", str(tmp_path / "o")],
                  "unknown config key"))
    for args, needle in cases:
        r = run([exe("super4dr"), *args])
        assert r.returncode == 2, (args, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


def test_real_vod_bag_metrics(vod_bag, tmp_path):
    r = run([exe("super4dr"), "odometry", str(vod_bag), "--gt-topic", "/ground_truth/odom", "--out",
             str(tmp_path), "--quiet"])
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["frames"] == 267 and m["t_rel"] < 0.04  # measured 0.028


def test_every_subcommand_prints_its_usage_with_help():
    r = run([exe("super4dr"), "--help"], timeout=60)
    assert r.returncode == 0, r.stderr
    commands = r.stdout.split("{", 1)[1].split("}", 1)[0].split(",")
    assert {"odometry", "eval", "replay", "simulate", "train", "optimize", "warm-up", "topics"} <= set(commands)
    for command in commands:
        r = run([exe("super4dr"), command, "--help"], timeout=60)
        assert r.returncode == 0 and r.stdout.startswith(f"usage: super4dr {command}"), (command, r.stderr)
