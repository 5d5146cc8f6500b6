"""Several radars on one platform (input.topics / --topic A B ...): RadarScenes seq105's four corner radars, each
with its own extrinsic (the recording's extrinsics.yaml) and its own Doppler line of sight, one trajectory."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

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
    """Whole sequence (2194 m). Measured over Doppler RANSAC seeds 0-2 (300 hypotheses): radar_2 alone t_rel
    0.0086-0.0096 / r_rel 0.0098-0.0115, radar_3 alone 0.0160-0.0168 / 0.0211-0.0230, both 0.0081-0.0091 /
    0.0099-0.0114: the pair beats the weaker radar by far and matches the better one within the seeds' spread
    (20 %; with 60 hypotheses it beat radar_2 on one seed of three, and one run of the pair of three diverged:
    t_rel 0.195). All four: 0.08-0.76 / 0.13-1.14 over the same seeds (0.08-0.20 with 60 hypotheses): the side
    radars' registrations pull the rotation off, and where they do is chaotic, so only that it runs is held for
    them."""
    root = require(RADARSCENES)
    ext = yaml.safe_load((root / "extrinsics.yaml").read_text())["/**"]["ros__parameters"]["extrinsics"]
    runs = {"front": (FRONT, root / "extrinsics.yaml"), "all": (ALL, root / "extrinsics.yaml")}
    for k in (2, 3):
        cfg = tmp_path / f"radar_{k}.yaml"
        cfg.write_text(yaml.safe_dump({"extrinsics": {"base_radar": ext[f"base_radar_{k}"]}}))
        runs[f"radar_{k}"] = ([f"/radar_{k}/points"], cfg)
    # the four runs are independent single-threaded processes: side by side they take half the wall time
    with ThreadPoolExecutor(len(runs)) as pool:
        futures = {name: pool.submit(_cli, tmp_path, name, *args) for name, args in runs.items()}
        results = {name: f.result() for name, f in futures.items()}
    single = {k: results[f"radar_{k}"]["metrics"] for k in (2, 3)}
    pair = results["front"]  # --extrinsics base_radar_2 base_radar_3
    m = pair["metrics"]
    assert sum(pair["statuses"].values()) == 1606 + 1618
    assert m["t_rel"] < 0.7 * single[3]["t_rel"] and m["r_rel"] < 0.7 * single[3]["r_rel"], (m, single)
    assert m["t_rel"] < 1.2 * single[2]["t_rel"] and m["r_rel"] < 1.2 * single[2]["r_rel"], (m, single)
    four = results["all"]
    assert sum(four["statuses"].values()) == 6478 and four["metrics"]["t_rel"] < 1.0


@pytest.mark.parametrize("topics", [["/radar_2/points"], FRONT, ALL], ids=["radar_2", "front", "all"])
def test_the_node_takes_several_radar_topics_with_their_extrinsics(tmp_path, ros_probe, topics):
    """The radars' topics replayed (first 25 s, at twice the recorded rate) into odom_node with input.topics,
    input.extrinsics and the recording's extrinsics.yaml as a params file: every scan answered, the offline
    pipeline's accuracy. Measured (25 s, 542 m; two runs): radar_2 alone t_rel 0.0082 / r_rel 0.0062 (node and
    offline the same), the front pair 0.0074 / 0.0057-0.0060 (offline 0.0074 / 0.0057), all four 0.050-0.48 /
    0.065-1.00 (offline 0.072 / 0.105); a few scans arrive after a newer one of another radar (3 of 660 with two
    topics, 36-52 of 1327 with four; 13-24 at the recorded rate) and are counted on /diagnostics, not registered."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from msg_adapters.builders import odometry_to_pose

    root = require(RADARSCENES)
    bag = root / "radarscenes_seq105"
    diags = ros_probe.record(DiagnosticArray, "/diagnostics")

    def out_of_order():  # scans that arrived after a newer one of another radar: counted, not registered
        values = [{kv.key: kv.value for kv in st.values} for d in diags for st in d.status]
        return max((int(v["out_of_order"]) for v in values if "out_of_order" in v), default=0)
    names = [t.split("/")[1].replace("radar", "base_radar") for t in topics]
    odoms = ros_probe.record(Odometry, "/odom")
    node = start_node([exe("odom_node"), "--ros-args", "--params-file", str(root / "extrinsics.yaml"), "-p",
                       "input.qos:=reliable", "-p", f"input.topics:=[{', '.join(topics)}]",
                       "-p", f"input.extrinsics:=[{', '.join(names)}]"], tmp_path / "node.log")
    try:  # what the node publishes before the probe is matched with it would be lost (volatile)
        assert ros_probe.spin_until(lambda: ros_probe.matched("/odom") > 0, 30), "node not up"
        replay = start([exe("super4dr"), "replay", str(bag), "--topics", *topics, "--duration", "25", "--rate", "2"],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: replay.poll() is not None, 120), "replay did not finish"
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        with BagReader(bag) as reader:
            scans = [(i, s) for i, s in reader.radar_scans_of(topics) if s.stamp_ns <= 25e9]
            gt = Trajectory(*reader.odometry("/ground_truth/odom"))
        assert ros_probe.spin_until(lambda: len(odoms) + out_of_order() == len(scans), 30), \
            (len(odoms), out_of_order(), len(scans))
    finally:
        stop(node)
    log = (tmp_path / "node.log").read_text()
    assert ", ".join(repr(t) for t in topics) in log
    pipe = OdometryPipeline(load_yaml(PipelineConfig, root / "extrinsics.yaml"), radars=names)
    for i, s in scans:
        if pipe.accepts(s):
            pipe.process(s, i + 1)
    offline = evaluate_odometry(gt, pipe.trajectory())
    stamps, poses = zip(*(odometry_to_pose(m) for m in odoms))
    online = evaluate_odometry(gt, Trajectory(list(stamps), np.stack(poses)))
    print(f"{topics}: node t_rel {online.t_rel:.4f} r_rel {online.r_rel:.4f}, offline {offline.t_rel:.4f} "
          f"{offline.r_rel:.4f}, {online.path_length_m:.0f} m, {len(odoms)} of {len(scans)} scans answered, "
          f"{out_of_order()} out of order")
    if len(topics) < 4:  # with the side radars the result is unstable: the scans dropped change it (measured
        # node 0.050-0.48 / 0.065-1.00, offline 0.072 / 0.105 over these 25 s)
        assert abs(online.t_rel - offline.t_rel) < 0.005 and abs(online.r_rel - offline.r_rel) < 0.005, \
            (online, offline)
        assert offline.t_rel < 0.02, offline
