"""`make demo`'s entry point on the embedded simulated drive (shortened, few iterations): the recording is generated,
then reused from the cache; odom_node and map_optimizer_node; every output file and the report; metrics against the
ground truth."""

from __future__ import annotations

import json
import sys

import numpy as np

from proc_helpers import run


def test_demo_simulates_replays_and_reports(tmp_path):
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "super4dr_ros.demo", "--seconds", "8", "--rate", "4", "--out", str(out),
           "--iterations", "60", "--max-keyframes", "12"]
    r = run(cmd, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "generated in" in r.stdout
    for name in ("trajectory.tum", "trajectory_kitti.txt", "map.ply", "config.yaml", "metrics.json",
                 "trajectory.png", "odom_node.log", "map_optimizer_node.log", "report.md", "error_vs_distance.png",
                 "maps_top.png", "maps_perspective.png"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["odometry_received"] == metrics["scans"] == 120
    assert metrics["path_length_m"] > 70 and metrics["ate_rmse_m"] < 0.5
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the node got the recording's extrinsics (radar on the front bumper)
    assert "3.6" in (out / "config.yaml").read_text()
    # the optimizer node ran a job on the gathered keyframes and the report shows both maps and the renders
    assert set(metrics["maps"]) == {"radar map (odom_node)", "optimized map (map_optimizer_node)"}
    assert all(m["fscore"] > 0 for m in metrics["maps"].values())
    assert (out / "maps" / "job_000" / "gaussians.ply").exists()
    # map_optimizer_node refines the keyframe rotations by default: the job ran so, wrote the refined poses beside
    # the map, and the report has their error against the truth
    from super4dr_core.config import load_yaml
    from super4dr_core.mapping.config import MapOptimizerConfig

    job = load_yaml(MapOptimizerConfig, out / "maps" / "job_000" / "config.yaml")
    assert job.poses.enabled and job.poses.lr_translation == 0.0 and job.iterations == 60
    assert (out / "maps" / "job_000" / "keyframe_poses_refined.tum").exists()
    assert set(metrics["keyframe_pose_error"]) == {"input", "refined"}
    report = (out / "report.md").read_text()
    for needle in ("## Odometry", "## Maps", "## Map optimization", "## Timings", "![render](renders/"):
        assert needle in report, needle
    assert list((out / "renders").glob("view_*.png"))

    # one posing path: offline, the demo recording through the same pipeline and gatherer (the node's default
    # keyframe spacing) gives the keyframes map_optimizer_node spooled during the demo, the same images and poses
    from super4dr_core.mapping.config import GatherConfig
    from super4dr_core.mapping.inputs import load_recording, recording_config
    from super4dr_core.mapping.spool import KeyframeSpool

    (recording,) = (out / "cache").glob("sim_street_*")
    assert [p.name for p in recording.glob("*.mcap")] == [f"{recording.name}.mcap"]  # named as its recording
    online = KeyframeSpool(out / "spool").keyframes()
    assert metrics["registration"] == "planar"  # the simulated street: a car on level ground
    config = recording_config(recording, planar=True)
    offline = load_recording(recording, config=config, keyframes=GatherConfig()).keyframes
    assert len(online) > 5 and [k.stamp_ns for k in offline] == [k.stamp_ns for k in online]
    # every odometry pose reached the map optimizer too, and nothing waited in vain for one
    assert metrics["map_gathering"] == {"keyframes_gathered": len(online), "scans_gathered": 120,
                                        "poses_received": 120, "dropped": 0}
    for a, b in zip(offline, online, strict=True):
        np.testing.assert_allclose(a.camera.T_world_camera, b.camera.T_world_camera, atol=1e-6)

    # the second run takes the recording from the cache (its map job, checked above, is left out: it is slow in CI)
    r = run(cmd + ["--no-mapping"], timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "reused from" in r.stdout


class _Probe:
    """A probe whose spins deliver the given status messages, one per spin, then the map."""

    def __init__(self, maps: list, status: list, batches: list) -> None:
        self.maps, self.status, self.batches = maps, status, batches

    def spin_until(self, _cond, _timeout) -> None:
        if self.batches:
            self.status.extend(self.batches.pop(0))
        else:
            self.maps.append("map")


def _status(**values):
    from types import SimpleNamespace

    kv = [SimpleNamespace(key=k, value=str(v)) for k, v in values.items()]
    return SimpleNamespace(status=[SimpleNamespace(values=kv)])


def test_demo_waits_through_spins_without_status_or_iterations():
    from super4dr_ros.demo import _wait_optimized

    maps, status = [], []
    batches = [[], [_status(state="queued")], [_status(state="running", iterations=60, iteration=30)]]
    last = _wait_optimized(_Probe(maps, status, batches), maps, status, 5.0)
    assert maps == ["map"] and last == {"state": "running", "iterations": "60", "iteration": "30"}
