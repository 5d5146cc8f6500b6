"""Several radars on one platform (input.topics / --topic A B ...): RadarScenes seq105's four corner radars, each
with its own extrinsic (the recording's extrinsics.yaml) and its own Doppler line of sight, one trajectory."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import RADARSCENES, require
from proc_helpers import exe, run, start, start_node, stop
from super4dr_core.config import load_yaml
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.io.bags import BagReader
from super4dr_core.pipeline import OdometryPipeline, PipelineConfig
from super4dr_core.types import Trajectory

pytestmark = pytest.mark.timeout(400)
FRONT = ["/radar_2/points", "/radar_3/points"]
ALL = [f"/radar_{k}/points" for k in (1, 2, 3, 4)]


def _cli(tmp_path, name, topics, config):
    out = tmp_path / name
    extrinsics = ["--extrinsics", *(t.split("/")[1].replace("radar", "base_radar") for t in topics)]
    r = run([exe("super4dr"), "odometry", str(RADARSCENES / "radarscenes_seq105"), "--topic", *topics,
             *(extrinsics if len(topics) > 1 else []), "--config", str(config), "--gt-topic", "/ground_truth/odom",
             "--out", str(out), "--quiet"], timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def test_front_radars_together_beat_each_alone_through_the_cli(tmp_path):
    """Whole sequence (2194 m). Measured: radar_2 alone t_rel 0.0099 / r_rel 0.0123, radar_3 alone 0.0176 /
    0.0232, both 0.0092 / 0.0113; all four 0.20 / 0.34 (the side radars' registrations pull the rotation off)."""
    root = require(RADARSCENES)
    ext = yaml.safe_load((root / "extrinsics.yaml").read_text())["/**"]["ros__parameters"]["extrinsics"]
    single = {}
    for k in (2, 3):
        cfg = tmp_path / f"radar_{k}.yaml"
        cfg.write_text(yaml.safe_dump({"extrinsics": {"base_radar": ext[f"base_radar_{k}"]}}))
        single[k] = _cli(tmp_path, f"radar_{k}", [f"/radar_{k}/points"], cfg)["metrics"]
    pair = _cli(tmp_path, "front", FRONT, root / "extrinsics.yaml")  # --extrinsics base_radar_2 base_radar_3
    m = pair["metrics"]
    assert sum(pair["statuses"].values()) == 1606 + 1618
    for k in (2, 3):
        assert m["t_rel"] < single[k]["t_rel"] and m["r_rel"] < single[k]["r_rel"], (m, single)
    four = _cli(tmp_path, "all", ALL, root / "extrinsics.yaml")
    assert sum(four["statuses"].values()) == 6478 and four["metrics"]["t_rel"] < 0.5


def test_the_node_takes_several_radar_topics_with_their_extrinsics(tmp_path, ros_probe):
    """The front radars' topics replayed (first 25 s) into odom_node with input.topics and the recording's
    extrinsics.yaml as a params file: every scan answered, the same accuracy as the offline pipeline."""
    from nav_msgs.msg import Odometry

    from msg_adapters.builders import odometry_to_pose

    root = require(RADARSCENES)
    bag = root / "radarscenes_seq105"
    odoms = ros_probe.record(Odometry, "/odom")
    node = start_node([exe("odom_node"), "--ros-args", "--params-file", str(root / "extrinsics.yaml"), "-p",
                       "input.qos:=reliable", "-p", f"input.topics:=[{', '.join(FRONT)}]",
                       "-p", "input.extrinsics:=[base_radar_2, base_radar_3]"], tmp_path / "node.log")
    try:
        replay = start([exe("super4dr"), "replay", str(bag), "--topics", *FRONT, "--duration", "25"],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: replay.poll() is not None, 120), "replay did not finish"
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        with BagReader(bag) as reader:
            scans = [(i, s) for i, s in reader.radar_scans_of(FRONT) if s.stamp_ns <= 25e9]
            gt = Trajectory(*reader.odometry("/ground_truth/odom"))
        assert ros_probe.spin_until(lambda: len(odoms) >= len(scans) - 5, 30), (len(odoms), len(scans))
    finally:
        stop(node)
    log = (tmp_path / "node.log").read_text()
    assert "'/radar_2/points', '/radar_3/points'" in log
    pipe = OdometryPipeline(load_yaml(PipelineConfig, root / "extrinsics.yaml"),
                            radars=["base_radar_2", "base_radar_3"])
    for i, s in scans:
        if pipe.accepts(s):
            pipe.process(s, i + 1)
    offline = evaluate_odometry(gt, pipe.trajectory())
    stamps, poses = zip(*(odometry_to_pose(m) for m in odoms))
    online = evaluate_odometry(gt, Trajectory(list(stamps), np.stack(poses)))
    assert offline.t_rel < 0.02 and abs(online.t_rel - offline.t_rel) < 0.005, (online, offline)
    assert abs(online.r_rel - offline.r_rel) < 0.005, (online, offline)
