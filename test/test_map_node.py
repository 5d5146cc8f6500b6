"""map_optimizer_node as a separate process: a simulated recording replayed through odom_node and the optimizer
node, the services, the published dense map against the reference, and a kill/restart during gathering."""

from __future__ import annotations

import hashlib
import os
import signal
import time

import numpy as np
import pytest
from proc_helpers import exe, start, start_node, stop

pytestmark = pytest.mark.timeout(420)

NODE = "/super4dr_map_optimizer"


@pytest.fixture(scope="module")
def recording(street_recording):
    return street_recording(8.0, 5)


def _map_node(tmp_path, recording, *params: str, remap: str = ""):
    args = [exe("map_optimizer_node"), "--ros-args", "--params-file", str(recording / "extrinsics.yaml"),
            *(["-r", remap] if remap else []),
            "-p", f"spool_dir:={tmp_path / 'spool'}", "-p", f"output_dir:={tmp_path / 'maps'}",
            "-p", "input.qos:=reliable", "-p", "status_period_s:=0.2", "-p", "keyframes.min_distance_m:=1.0"]
    for p in params:
        args += ["-p", p]
    return start_node(args, tmp_path / "map_node.log")


def _wait_service(probe, name: str, timeout: float = 30.0) -> None:
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f"{name} not up"
    finally:
        probe.node.destroy_client(client)


def _spool_keyframes(spool) -> dict[str, str]:
    kf = spool / "keyframes"
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(kf.glob("kf_*"))} if kf.exists() \
        else {}


def test_replay_optimize_and_publish_a_map_better_than_the_radar_map(recording, tmp_path, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2

    from msg_adapters.pointcloud import read_points
    from super4dr_core.eval.maps import crop_to_views, evaluate_map
    from super4dr_core.io.bags import BagReader
    from super4dr_core.io.ply import read_points_ply
    from super4dr_core.mapping.spool import KeyframeSpool
    from super4dr_ros.demo import MAP_INPUT_REMAP, NODE_LINKS

    odoms = ros_probe.record(Odometry, "/odom")
    maps = ros_probe.record(PointCloud2, f"{NODE}/optimized_map", latched=True)
    status = ros_probe.record(DiagnosticArray, f"{NODE}/status")
    # planar registration: a car on the level simulated street, as in make demo (the 6-DoF registration's height
    # drift there is chaotic: it made this map test depend on the machine's floating point)
    odom = start_node([exe("odom_node"), "--ros-args", "--params-file", str(recording / "extrinsics.yaml"),
                       "-p", "input.qos:=reliable", "-p", f"output.dir:={tmp_path / 'odom'}",
                       "-p", "registration.planar:=true"], tmp_path / "odom.log")
    mapper = None
    try:
        # it gathers odom_node's static points (as make demo and the launch file)
        mapper = _map_node(tmp_path, recording, "optimizer.iterations:=100",
                           remap=MAP_INPUT_REMAP)
        assert ros_probe.spin_until(lambda: ros_probe.node.count_publishers("/odom") > 0, 30), "odom_node not up"
        _wait_service(ros_probe, f"{NODE}/optimize")
        linked, seen = ros_probe.wait_diagnostics(NODE_LINKS, 60)
        assert linked, seen
        early = ros_probe.trigger(f"{NODE}/optimize")
        assert not early.success and "no keyframes" in early.message
        with BagReader(recording) as bag:
            n_scans = bag.count("/radar/points")
        # odom_node takes the radar, the map node the camera: start once every topic has matched its node (a fresh
        # process discovers one, then the other; the later one could miss the first messages)
        replay = start([exe("super4dr"), "replay", str(recording), "--rate", "2", "--subscribers", "1",
                        "--every-topic", "--topics", "/radar/points", "/camera/image_raw", "/camera/camera_info"],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: len(odoms) >= n_scans, 90), f"{len(odoms)} of {n_scans} odometry"
        assert replay.wait(30) == 0, (tmp_path / "replay.log").read_text()
        ros_probe.spin_until(lambda: False, 1.0)
        started = ros_probe.trigger(f"{NODE}/optimize")
        assert started.success and "job 000" in started.message, started.message
        busy = ros_probe.trigger(f"{NODE}/optimize")
        assert not busy.success and "running" in busy.message

        def state(msg):
            return {kv.key: kv.value for kv in msg.status[0].values}

        # the executor keeps answering during the job: status with progress arrives
        assert ros_probe.spin_until(lambda: any(state(m)["state"] == "optimizing" and int(state(m)["iteration"]) > 0
                                                for m in status), 120), [state(m) for m in status[-3:]]
        assert ros_probe.spin_until(lambda: len(maps) > 0, 300), [state(m) for m in status[-3:]]
        assert ros_probe.trigger(f"{NODE}/cancel").success is False  # nothing left to cancel
    finally:  # both stopped before anything is asserted: a node left running takes the next tests' messages
        mapper_code = stop(mapper)
        stop(odom)
    assert mapper_code == 0, (tmp_path / "map_node.log").read_text()
    last = {kv.key: kv.value for kv in status[-1].status[0].values}
    assert last["state"] == "done", last
    out = tmp_path / "maps" / "job_000"
    for name in ("gaussians.ply", "dense_map.ply", "radar_map.ply", "metrics.json"):
        assert (out / name).exists(), name
    msg = maps[0]
    assert msg.header.frame_id == "odom" and {f.name for f in msg.fields} >= {"x", "y", "z", "rgb"}
    pts = read_points(msg)
    dense = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    spool = KeyframeSpool(tmp_path / "spool")
    raw = spool.points()
    ref = crop_to_views(read_points_ply(recording / "reference_map.ply"), [k.camera for k in spool.keyframes()])
    f_raw = evaluate_map(raw, ref).fscore
    f_opt = evaluate_map(dense, ref).fscore
    assert f_opt > f_raw, (f_opt, f_raw)

    # one posing path: the offline loader (same pipeline, same gatherer, the node's keyframe spacing) picks the
    # same images and poses them as the nodes did
    from super4dr_core.config import from_dict
    from super4dr_core.mapping.config import GatherConfig
    from super4dr_core.mapping.inputs import load_recording, recording_config

    online = spool.keyframes()
    config = recording_config(recording, planar=True)
    loaded = load_recording(recording, config=config, keyframes=from_dict(GatherConfig, {"min_distance_m": 1.0}))
    offline = loaded.keyframes
    assert len(online) > 5 and [k.stamp_ns for k in offline] == [k.stamp_ns for k in online]
    # and the same radar map: the odometry's static points of each scan (float32 on the wire: a voxel or two)
    assert abs(len(raw) - len(loaded.points)) <= 0.01 * len(loaded.points), (len(raw), len(loaded.points))
    for a, b in zip(offline, online, strict=True):
        np.testing.assert_allclose(a.camera.T_world_camera, b.camera.T_world_camera, atol=1e-6)
        np.testing.assert_array_equal(a.image, b.image)


def test_killed_during_gathering_restarts_without_losing_keyframes(recording, tmp_path, ros_probe):
    # ground-truth odometry stands in for odom_node here (remapped), so only the optimizer node is restarted
    topics = ["--topics", "/radar/points", "/camera/image_raw", "/camera/camera_info", "/ground_truth/odom"]
    args = [exe("map_optimizer_node"), "--ros-args", "--params-file", str(recording / "extrinsics.yaml"),
            "-p", f"spool_dir:={tmp_path / 'spool'}", "-p", f"output_dir:={tmp_path / 'maps'}",
            "-p", "input.qos:=reliable", "-p", "keyframes.min_distance_m:=1.0", "-r", "odom:=/ground_truth/odom"]
    node = start_node(args, tmp_path / "first.log")
    _wait_service(ros_probe, f"{NODE}/optimize")
    first = start([exe("super4dr"), "replay", str(recording), "--rate", "2", "--duration", "4", *topics],
                  tmp_path / "replay1.log")
    assert first.wait(60) == 0
    deadline = time.monotonic() + 10
    while len(_spool_keyframes(tmp_path / "spool")) < 6 and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(node.pid, signal.SIGKILL)  # a crash: no shutdown code runs
    node.wait(10)
    before = _spool_keyframes(tmp_path / "spool")
    n_before = sum(1 for k in before if k.endswith(".json"))
    assert n_before >= 3, before

    node = start_node(args, tmp_path / "second.log")
    try:
        _wait_service(ros_probe, f"{NODE}/optimize")
        second = start([exe("super4dr"), "replay", str(recording), "--rate", "2", "--start", "4", *topics],
                       tmp_path / "replay2.log")
        assert second.wait(60) == 0
        ros_probe.spin_until(lambda: False, 1.5)
    finally:
        stop(node)
    assert f"resumed {n_before} keyframes" in (tmp_path / "second.log").read_text()
    after = _spool_keyframes(tmp_path / "spool")
    for name, digest in before.items():
        if name.endswith((".json", ".png")) and name.replace(".png", ".json") in before:
            assert after[name] == digest, name  # every committed keyframe survived unchanged
    n_after = sum(1 for k in after if k.endswith(".json"))
    assert n_after > n_before
    from super4dr_core.mapping.spool import KeyframeSpool

    meta = KeyframeSpool(tmp_path / "spool").keyframe_meta()
    assert [m["index"] for m in meta] == list(range(n_after))
    stamps = [m["stamp_ns"] for m in meta]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
