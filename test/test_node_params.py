"""The nodes as a ROS user meets them: --help, typed and described parameters, runtime changes validated and
applied, unknown parameters named, health on /diagnostics, outputs under $ROS_HOME created on first use."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from msg_adapters import scan_to_pointcloud2
from proc_helpers import exe, run, start_node, stop
from super4dr_core.sim import simple_world as synthetic

pytestmark = pytest.mark.timeout(180)
ODOM = "/super4dr_odometry"
MAP = "/super4dr_map_optimizer"


@pytest.mark.parametrize("name", ["odom_node", "map_optimizer_node"])
def test_help_lists_every_parameter_and_exits_0_without_starting(name):
    from super4dr_core.config import describe
    from super4dr_ros.config import MapNodeConfig, OdomNodeConfig

    r = run([exe(name), "--help"], timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: ros2 run super4dr_ros {name}") and "READY" not in r.stdout + r.stderr
    for spec in describe(OdomNodeConfig if name == "odom_node" else MapNodeConfig):
        assert f" {spec.name} (" in r.stdout, spec.name
    if name == "odom_node":
        assert " * registration.max_iterations (int, default 10, [1, 100])" in r.stdout
        assert "   frames.odom (str, default 'odom')" in r.stdout  # read-only: no star


def test_odom_parameters_are_typed_ranged_and_changed_at_runtime(tmp_path, ros_probe):
    """`ros2 param describe/set/get` against the running node: a value out of range, of the wrong type or that
    the config refuses is rejected with the reason; a read-only one cannot be set; a valid one is applied to the
    running odometry (min_points above the scan size: every scan is skipped, and /diagnostics says so)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from nav_msgs.msg import Odometry
    from rcl_interfaces.msg import ParameterType
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    odoms = ros_probe.record(Odometry, "/odom")
    diags = ros_probe.record(DiagnosticArray, "/diagnostics")
    log = tmp_path / "odom.log"
    node = start_node([exe("odom_node"), "--ros-args", "-p", "input.qos:=reliable", "-p", "map.publish_period_s:=1",
                       "-p", "registration.iterations:=-3", "-p", "preprocess.max_points:=0"], log)
    try:
        d = ros_probe.describe_parameter(ODOM, "registration.max_iterations")
        assert d.type == ParameterType.PARAMETER_INTEGER and "ICP iterations" in d.description and not d.read_only
        assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 100)
        d = ros_probe.describe_parameter(ODOM, "input.qos")
        assert d.read_only and d.additional_constraints == "one of: sensor_data, reliable"
        assert ros_probe.describe_parameter(ODOM, "preprocess.max_range_m").floating_point_range[0].from_value == 0

        bad = ros_probe.set_parameter(ODOM, "registration.max_iterations", -3)
        assert not bad.successful and "out of range" in bad.reason, bad.reason
        bad = ros_probe.set_parameter(ODOM, "registration.max_iterations", "abc")
        assert not bad.successful and "type" in bad.reason, bad.reason
        bad = ros_probe.set_parameter(ODOM, "preprocess.max_range_m", 0.5)  # below min_range_m 1.0
        assert not bad.successful and "min_range_m < max_range_m" in bad.reason, bad.reason
        bad = ros_probe.set_parameter(ODOM, "frames.odom", "world")
        assert not bad.successful and "read-only" in bad.reason, bad.reason
        assert ros_probe.get_parameter(ODOM, "registration.max_iterations") == 10

        assert ros_probe.set_parameter(ODOM, "registration.max_iterations", 5).successful
        assert ros_probe.get_parameter(ODOM, "registration.max_iterations") == 5
        assert ros_probe.set_parameter(ODOM, "preprocess.min_points", 100_000).successful

        pub = ros_probe.node.create_publisher(PointCloud2, "/radar/points",
                                              QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        assert ros_probe.spin_until(lambda: pub.get_subscription_count() > 0, 20)
        scans, _ = synthetic.scans(30, with_rrv=True)
        for s in scans:
            pub.publish(scan_to_pointcloud2(s))
            ros_probe.spin_until(lambda: False, 0.05)
        assert ros_probe.spin_until(lambda: len(odoms) == len(scans), 20)

        def failing():
            return [st for d in diags for st in d.status if "registration failing" in st.message]
        assert ros_probe.spin_until(lambda: failing(), 5), [st.message for d in diags for st in d.status]
        assert failing()[-1].level in (DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
    finally:
        stop(node)
    text = log.read_text()
    assert "unknown parameter(s), ignored: registration.iterations (did you mean registration.max_iterations?)" \
        in text, text
    assert text.count("unknown parameter") == 1
    assert "usable points < 100000: skipped" in text


def test_a_start_value_of_the_wrong_type_stops_the_node_with_the_reason(tmp_path):
    r = run([exe("odom_node"), "--ros-args", "-p", "registration.max_iterations:=abc"], timeout=60)
    assert r.returncode == 2 and "registration.max_iterations" in r.stderr + r.stdout, r.stderr


def test_outputs_default_under_ros_home_and_the_spool_waits_for_its_first_keyframe(tmp_path, ros_probe):
    """No output parameter given: ~/save_map writes under $ROS_HOME/super4dr/odometry and names every file it
    wrote; the map optimizer creates no spool folder before anything arrives and says it has no input on
    /diagnostics (with the free disk space)."""
    from diagnostic_msgs.msg import DiagnosticArray

    home = tmp_path / "ros_home"
    env = dict(os.environ, ROS_HOME=str(home))
    diags = ros_probe.record(DiagnosticArray, "/diagnostics")
    odom = start_node([exe("odom_node")], tmp_path / "odom.log", env=env)
    mapper = start_node([exe("map_optimizer_node")], tmp_path / "map.log", env=env)
    try:
        saved = ros_probe.trigger(f"{ODOM}/save_map", 20)
        assert saved.success, saved.message
        out = home / "super4dr" / "odometry"
        written = sorted(p.name for p in out.iterdir())
        assert written == ["config.yaml", "map.ply", "trajectory.tum", "trajectory_kitti.txt"]
        for name in written:
            assert str(out / name) in saved.message, saved.message

        def map_status():
            return [st for d in diags for st in d.status if st.name == MAP.strip("/")]
        assert ros_probe.spin_until(lambda: map_status(), 10)
        st = map_status()[-1]
        assert "no input yet" in st.message and st.hardware_id == "base_link"
        assert int({kv.key: kv.value for kv in st.values}["disk_free_bytes"]) > 0
        assert not (home / "super4dr" / "map_optimizer").exists()
    finally:
        stop(odom)
        stop(mapper)


def test_expand_path_follows_ros_home(monkeypatch):
    from super4dr_core.config import expand_path

    monkeypatch.setenv("ROS_HOME", "/data/ros")
    assert expand_path("$ROS_HOME/super4dr/odometry") == Path("/data/ros/super4dr/odometry")
    monkeypatch.delenv("ROS_HOME")
    assert expand_path("$ROS_HOME/x") == Path.home() / ".ros" / "x"
    assert expand_path("rel").is_absolute()
