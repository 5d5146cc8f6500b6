"""A real driver's recording replayed through odom_node: TI IWR6843AOP via ti_mmwave_rospkg (RIO demo, ROS 1 bag:
x y z intensity velocity at 10 Hz, every header stamp 0, an IMU, no ground truth)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from conftest import TI_MMWAVE, require
from proc_helpers import exe, start, start_node, stop
from super4dr_core.io.bags import BagReader
from super4dr_core.odometry.doppler import estimate_ego_velocity

pytestmark = pytest.mark.timeout(300)
TOPIC = "/ti_mmwave/radar_scan_pcl"
# calib_ti_mmwave_rospkg_dataset.yaml: radar in the body (IMU) frame, l_b_r and q_b_r (x y z w)
BASE_RADAR = [0.03, 0.03, -0.06, 0.923218461092, 0.375992995522, -0.0267831268675, -0.0746967504749]


def test_doppler_speed_agrees_with_the_imu_on_when_the_sensor_moves():
    """The ego speed from the radial velocities against the IMU (gyro and accelerometer within +-50 ms of each
    scan): measured 210 scans at rest by Doppler (the driver reports exactly 0 then), 146 by the IMU, agreement
    84.5 %, never moving by Doppler while the IMU is at rest; moving median 1.27 m/s."""
    bag = require(TI_MMWAVE) / "ti_mmwave_rospkg_demo.bag"
    with BagReader(bag) as reader:
        scans = list(reader.radar_scans(TOPIC))
        imu = [(m.log_time_ns, m.msg.angular_velocity, m.msg.linear_acceleration)
               for m in reader.messages(["/sensor_platform/imu"])]
    assert len(scans) == 412 and all(s.stamp_ns > 0 for s in scans)  # stamp 0 in the header: the log time
    t = np.array([i[0] for i in imu])
    gyro = np.array([np.linalg.norm([w.x, w.y, w.z]) for _, w, _ in imu])
    acc = np.array([abs(np.linalg.norm([a.x, a.y, a.z]) - 9.81) for _, _, a in imu])
    speed, imu_rest = [], []
    for s in scans:
        ego = estimate_ego_velocity(s.xyz, s.rrv)
        assert ego.valid, ego.reason
        speed.append(np.linalg.norm(ego.velocity_mps))
        near = (t >= s.stamp_ns - 5e7) & (t < s.stamp_ns + 5e7)
        imu_rest.append(gyro[near].max() < 0.05 and acc[near].max() < 0.5)
    dop_rest, imu_rest = np.array(speed) < 0.02, np.array(imu_rest)
    assert (dop_rest == imu_rest).mean() > 0.8
    assert not np.any(~dop_rest & imu_rest)
    assert 0.8 < np.median(np.array(speed)[~dop_rest]) < 2.0  # handheld walking speed


def test_replayed_driver_recording_every_scan_answered_without_warning_floods(tmp_path, ros_probe):
    from nav_msgs.msg import Odometry

    root = require(TI_MMWAVE)
    params = tmp_path / "ti.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"extrinsics": {"base_radar": BASE_RADAR}}}}))
    odoms = ros_probe.record(Odometry, "/odom")
    log = tmp_path / "node.log"
    node = start_node([exe("odom_node"), "--ros-args", "--params-file", str(params), "-p", "input.qos:=reliable",
                       "-r", f"radar/points:={TOPIC}"], log)
    try:
        replay = start([exe("super4dr"), "replay", str(root / "ti_mmwave_rospkg_demo.bag"), "--topics", TOPIC],
                       tmp_path / "replay.log")
        assert ros_probe.spin_until(lambda: replay.poll() is not None, 120), "replay did not finish"
        assert replay.returncode == 0, (tmp_path / "replay.log").read_text()
        assert ros_probe.spin_until(lambda: len(odoms) >= 412, 20), len(odoms)
    finally:
        stop(node)
    assert len(odoms) == 412
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in odoms]
    assert stamps[0] > 0 and np.all(np.diff(stamps) > 0)  # stamped on arrival, in order
    warnings = [line for line in log.read_text().splitlines() if "[WARN]" in line]
    assert sum("no header stamp" in w for w in warnings) == 1
    # the registration falls back to the motion model on about a third of these sparse scans (19-87 points):
    # one line a second at most, the count on /diagnostics
    assert len(warnings) <= 45, len(warnings)
