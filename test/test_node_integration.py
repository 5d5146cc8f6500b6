"""odom_node as a separate process, fed by `super4dr replay`: real VoD bag and a synthetic bag with Doppler."""

from __future__ import annotations

import numpy as np
import pytest
from proc_helpers import exe, run, start, start_node, stop

from msg_adapters import RosbagsFactory, scan_to_pointcloud2
from msg_adapters.builders import odometry_to_pose
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.geometry import invert
from super4dr_core.io.bags import BagReader, BagWriter
from super4dr_core.io.ply import read_points_ply
from super4dr_core.io.trajectory_files import read_tum
from super4dr_core.sim import simple_world as synthetic
from super4dr_core.types import RadarScan, Trajectory

pytestmark = pytest.mark.timeout(240)


def _node(tmp_path, *params: str, ready: bool = True):
    args = [exe("odom_node"), "--ros-args", "-p", f"output.dir:={tmp_path / 'saved'}", "-p",
            "map.publish_period_s:=0.5"]
    for p in params:
        args += ["-p", p]
    return (start_node if ready else start)(args, tmp_path / "node.log")


def test_replayed_vod_bag_matches_offline_cli(vod_bag, tmp_path, ros_probe):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2

    odoms = ros_probe.record(Odometry, "/odom")
    maps = ros_probe.record(PointCloud2, "/map")
    # replay is lossless only into a reliable subscription; the default (sensor_data, best effort) may drop
    node = _node(tmp_path, "input.qos:=reliable")
    code = None
    try:
        # matched, not just known to the graph: what the node publishes before the match is lost (volatile)
        assert ros_probe.spin_until(lambda: ros_probe.matched("/odom") > 0, 20), "node not up"
        replay = start([exe("super4dr"), "replay", str(vod_bag), "--rate", "2", "--topics", "/radar/points"],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: len(odoms) >= 267, 120), f"{len(odoms)} of 267 odometry messages"
        assert replay.wait(30) == 0, (tmp_path / "replay.log").read_text()
        ros_probe.spin_until(lambda: False, 1.0)  # nothing more may arrive
        assert len(odoms) == 267
        assert ros_probe.spin_until(lambda: len(maps) > 0, 5)

        saved = ros_probe.trigger("/super4dr_odometry/save_map")
        assert saved.success, saved.message
        assert read_points_ply(tmp_path / "saved" / "map.ply").shape[0] > 1000
        assert len(read_tum(tmp_path / "saved" / "trajectory.tum")) == 267
        reset = ros_probe.trigger("/super4dr_odometry/reset")
        assert reset.success
    finally:
        code = stop(node)
    log = (tmp_path / "node.log").read_text()
    assert code == 0, log  # SIGINT: clean shutdown
    assert "no radial-velocity field" in log and log.count("no radial-velocity field") == 1

    msg0 = odoms[0]
    assert msg0.header.frame_id == "odom" and msg0.child_frame_id == "base_link"
    for msg in (msg0, odoms[-1]):  # a covariance a filter can use: positive definite, growing; twist filled
        assert np.linalg.eigvalsh(np.asarray(msg.pose.covariance).reshape(6, 6)).min() > 0
    assert np.trace(np.asarray(odoms[-1].pose.covariance).reshape(6, 6)) > \
        np.trace(np.asarray(msg0.pose.covariance).reshape(6, 6))
    assert msg0.twist.covariance[0] == -1.0  # the first scan has no twist: "not estimated"
    assert np.linalg.eigvalsh(np.asarray(odoms[-1].twist.covariance).reshape(6, 6)).min() > 0
    stamps, poses = zip(*(odometry_to_pose(m) for m in odoms))
    online = Trajectory(np.asarray(stamps), np.asarray(poses))

    r = run([exe("super4dr"), "odometry", str(vod_bag), "--out", str(tmp_path / "cli"), "--quiet"])
    assert r.returncode == 0, r.stderr
    offline = read_tum(tmp_path / "cli" / "trajectory.tum")
    np.testing.assert_array_equal(online.stamps_ns, offline.stamps_ns)
    assert np.abs(online.poses[:, :3, 3] - offline.poses[:, :3, 3]).max() < 1e-6

    with BagReader(vod_bag) as bag:
        gt = Trajectory(*bag.odometry("/ground_truth/odom"))
    m = evaluate_odometry(gt, online)
    assert m.t_rel < 0.04, m  # measured 0.028 m/m on vod_delft_23


def _doppler_bag(path, n=30):
    scans, _ = synthetic.scans(n, with_rrv=True, movers=20)
    scans[10] = RadarScan(stamp_ns=scans[10].stamp_ns, frame_id="radar", xyz=np.zeros((0, 3)),
                          rrv=np.zeros(0))
    with BagWriter(path) as w:
        f = RosbagsFactory(w.typestore)
        for s in scans:
            w.write("/radar/points", scan_to_pointcloud2(s, f), s.stamp_ns)
    return scans


def test_looped_replay_resets_and_sparse_scans_are_skipped(tmp_path, ros_probe):
    from nav_msgs.msg import Odometry

    _doppler_bag(tmp_path / "rec", 30)
    odoms = ros_probe.record(Odometry, "/odom")
    node = _node(tmp_path, "input.qos:=reliable")
    replay = None
    try:
        assert ros_probe.spin_until(lambda: ros_probe.node.count_publishers("/odom") > 0, 20)
        replay = start([exe("super4dr"), "replay", str(tmp_path / "rec"), "--rate", "4", "--loop"],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: len(odoms) >= 70, 60), len(odoms)
    finally:
        if replay is not None:
            stop(replay)
        stop(node)
    log = (tmp_path / "node.log").read_text()
    assert "time went backwards" in log
    assert "usable points" in log and "skipped" in log
    assert "no radial-velocity field" not in log
    # after the loop restarts, the odometry starts again from the identity
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odoms]
    restart = next(i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1])
    p = odoms[restart].pose.pose.position
    assert (p.x, p.y, p.z) == (0.0, 0.0, 0.0)
    # the synthetic world moves at 0.8 m per scan; Doppler + registration track it
    step = odometry_to_pose(odoms[restart - 1])[1]
    before = odometry_to_pose(odoms[restart - 2])[1]
    assert np.linalg.norm((invert(before) @ step)[:3, 3]) == pytest.approx(0.8, abs=0.1)


def test_bad_parameters_exit_with_a_clear_message(tmp_path):
    node = _node(tmp_path, "preprocess.max_range_m:=-5.0", ready=False)
    code = node.wait(30)
    log = (tmp_path / "node.log").read_text()
    assert code == 2 and "preprocess.max_range_m must be in [0.0, inf], got -5.0" in log and "Traceback" not in log
    assert not (tmp_path / "saved").exists()


def test_replay_window_and_ros1_conversion(tmp_path, ros_probe):
    """--start/--duration select a window of the recording; ROS 1 PointCloud messages arrive as ROS 2 messages."""
    from sensor_msgs.msg import PointCloud

    path = tmp_path / "ntu.bag"
    with BagWriter(path, storage="ros1") as w:
        T = w.typestore.types
        for k in range(20):  # 10 Hz for 2 s
            hdr = T["std_msgs/msg/Header"](seq=k, stamp=T["builtin_interfaces/msg/Time"](sec=100, nanosec=k * 10**8),
                                           frame_id="radar")
            pts = [T["geometry_msgs/msg/Point32"](x=float(k), y=1.0, z=0.0)]
            chans = [T["sensor_msgs/msg/ChannelFloat32"](name="Doppler", values=np.array([0.5], np.float32))]
            w.write("/radar", T["sensor_msgs/msg/PointCloud"](header=hdr, points=pts, channels=chans),
                    100 * 10**9 + k * 10**8)
    got = ros_probe.record(PointCloud, "/radar")
    replay = start([exe("super4dr"), "replay", str(path), "--start", "0.5", "--duration", "1.0", "--rate", "2"],
                   tmp_path / "replay.log")
    ros_probe.spin_until(lambda: replay.poll() is not None, 30)
    ros_probe.spin_until(lambda: len(got) >= 10, 5)
    assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
    assert [round(m.points[0].x) for m in got] == list(range(5, 15))  # t in [0.5, 1.5) s
    assert got[0].channels[0].name == "Doppler" and got[0].header.frame_id == "radar"


def test_best_effort_input_takes_the_newest_scan_and_counts_the_skipped(tmp_path, ros_probe):
    """Best-effort scans faster than the node registers them: no queue builds (depth 1: the newest scan is
    processed), every scan is either answered or counted as skipped (on /diagnostics and in a warning)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    scans, _ = synthetic.scans(100, points=5000, with_rrv=True)
    msgs = [scan_to_pointcloud2(s) for s in scans]
    odoms = ros_probe.record(Odometry, "/odom")
    diags = ros_probe.record(DiagnosticArray, "/diagnostics")
    # input.qos: sensor_data (best effort), the default; every point registered (no budget), so that the node
    # is slower than the burst below
    node = _node(tmp_path, "preprocess.max_points:=0")
    pub = ros_probe.node.create_publisher(PointCloud2, "/radar/points", qos_profile_sensor_data)

    def values(d):
        return {kv.key: kv.value for kv in d.status[0].values}

    def counts():
        reports = [values(d) for d in diags if d.status and d.status[0].name.endswith("radar input")]
        return (int(reports[-1]["received"]), int(reports[-1]["skipped"])) if reports else None

    try:
        assert ros_probe.spin_until(lambda: pub.get_subscription_count() > 0, 20)
        # the first scan until the node answers it: best-effort samples sent before the subscriber has matched
        # the publisher never reach it and are not counted; the count starts at the first one that arrives
        for _ in range(40):
            pub.publish(msgs[0])
            if ros_probe.spin_until(lambda: len(odoms) > 0, 0.5):
                break
        assert odoms, "odom_node never answered the first scan"
        assert ros_probe.spin_until(lambda: counts() is not None and counts()[0] == len(odoms), 5)
        received0, skipped0 = counts()
        # back to back: far faster than 5000-point scans register against a growing map, also on a loaded
        # machine (at 200 Hz, with 5 ms spins between them, a starved publisher once let the node keep up)
        for msg in msgs[1:-1]:
            pub.publish(msg)
        ros_probe.spin_until(lambda: False, 3.0)  # the node catches up on what it has
        pub.publish(msgs[-1])  # a last one after a pause: it arrives, and closes the count of the gap before it
        assert ros_probe.spin_until(lambda: odoms and odoms[-1].header.stamp == msgs[-1].header.stamp, 20)
        ros_probe.spin_until(lambda: False, 2.5)  # the next once-a-second report
    finally:
        stop(node)

    received, skipped = counts()
    assert received == len(odoms)
    received, skipped = received - received0, skipped - skipped0
    assert skipped > 0 and received + skipped == len(msgs) - 1, (received, skipped)
    assert "falling behind" in (tmp_path / "node.log").read_text()


def test_reliable_input_answers_every_scan_after_a_stall_longer_than_the_queue(tmp_path, ros_probe):
    """input.qos reliable is lossless however far the node falls behind: 150 scans sent while the node is
    stopped (SIGSTOP: a stall of any cause) are all answered, in order, once it runs again, and none is counted
    as skipped. (A reliable KEEP_LAST 100 reader dropped the oldest beyond 100: a make demo lost 3 of 450.)"""
    import os
    import signal

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    scans, _ = synthetic.scans(150, with_rrv=True)
    odoms = ros_probe.record(Odometry, "/odom")
    diags = ros_probe.record(DiagnosticArray, "/diagnostics")
    node = _node(tmp_path, "input.qos:=reliable")
    # what the replay uses: reliable, keep all (the publisher holds every scan until the node acknowledges it)
    pub = ros_probe.node.create_publisher(PointCloud2, "/radar/points", QoSProfile(
        depth=1, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    try:
        assert ros_probe.spin_until(lambda: pub.get_subscription_count() > 0, 20)
        os.kill(node.pid, signal.SIGSTOP)
        try:
            for s in scans:
                pub.publish(scan_to_pointcloud2(s))
            ros_probe.spin_until(lambda: False, 1.0)
        finally:
            os.kill(node.pid, signal.SIGCONT)
        assert ros_probe.spin_until(lambda: len(odoms) >= len(scans), 60), f"{len(odoms)} of {len(scans)} answered"
        ros_probe.spin_until(lambda: False, 2.5)  # the next once-a-second report
    finally:
        stop(node)
    stamps = [o.header.stamp.sec * 10**9 + o.header.stamp.nanosec for o in odoms]
    assert stamps == [s.stamp_ns for s in scans]
    reports = [{kv.key: kv.value for kv in d.status[0].values} for d in diags
               if d.status and d.status[0].name.endswith("radar input")]
    assert reports and reports[-1]["skipped"] == "0" and reports[-1]["received"] == str(len(scans)), reports[-1:]
    assert "falling behind" not in (tmp_path / "node.log").read_text()
