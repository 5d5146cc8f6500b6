"""A real driver's recording replayed through odom_node: TI IWR6843AOP via ti_mmwave_rospkg (RIO demo, ROS 1 bag:
x y z intensity velocity at 10 Hz, every header stamp 0, an IMU, no ground truth)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from conftest import TI_MMWAVE, require
from proc_helpers import exe, start, start_node, stop
from msg_adapters.header import stamp_to_ns
from super4dr_core.config import from_dict
from super4dr_core.eval.imu import compare_with_imu
from super4dr_core.io.bags import BagReader
from super4dr_core.pipeline import OdometryPipeline, PipelineConfig

pytestmark = pytest.mark.timeout(300)
TOPIC = "/ti_mmwave/radar_scan_pcl"
IMU_TOPIC = "/sensor_platform/imu"


def _base_radar(root) -> list[float]:
    """T_imu_radar (x y z qx qy qz qw) of the driver's frame, from the recording's calibration. Its q_b_r is of
    RIO's radar frame, which rio_utils makes from ti_mmwave_rospkg's points by x' = -y, y' = x (a quarter turn about
    z): the driver's frame is R(q_b_r) Rz(90 deg). Without the turn the Doppler velocity disagrees with the IMU
    more than a zero velocity does (measured below)."""
    calib = yaml.safe_load((root / "calib_ti_mmwave_rospkg_dataset.yaml").read_text())
    q_b_r = Rotation.from_quat([calib[f"q_b_r_{a}"] for a in "xyzw"])
    q = (q_b_r * Rotation.from_euler("z", 90, degrees=True)).as_quat()
    return [calib[f"l_b_r_{a}"] for a in "xyz"] + q.tolist()


def _scan_stamps_in_imu_clock(reader) -> np.ndarray:
    """The IMU's header clock is not the log's (re-recorded bag) and the clouds carry stamp 0: scan i belongs to
    trigger i + 1 (the first trigger has none), its middle 9.25 ms (half the 18.5 ms frame) after it."""
    triggers = [stamp_to_ns(m.msg.stamp) for m in reader.messages(["/sensor_platform/radar_right/trigger"])]
    return np.asarray(triggers[1:], dtype=np.int64) + 9_250_000


def test_doppler_velocity_follows_the_imu_integrated_motion():
    """The pipeline's Doppler velocity of the IMU (base) frame against the IMU's integrated specific force, over
    the 21.6 s the sensor is carried (between two rests). Measured: median |dv_imu - dv_doppler| 0.18 / 0.24 /
    0.37 m/s over 0.5 / 1 / 2 s windows (the null, velocity taken as zero: 0.48 / 0.84 / 1.21), 1.25 m/s median
    speed; gyro tilt error over the motion 0.16 deg; fitted accelerometer bias (-0.06, 0.12, -0.19) m/s^2. Stamped
    60-100 ms before the trigger's mid-frame, or with the speed scaled by 0.8-0.9, it agrees a little better (1 s:
    0.21 / 0.20), neither applied. With the calibration alone (no quarter turn): 0.75 / 1.33 / ..., worse than the
    null; with the Doppler sign flipped: 0.97 / 1.73 / ....

    At the final rest the odometry must stop turning (`doppler.rest_speed_mps`): without it, the constant-velocity
    rotation guess kept the weak registration of these 20-30-point scans spinning at 220-330 deg/s on 2 of 6 RANSAC
    seeds, and the base frame's velocity (the radar's lever arm times that rate) read 0.2 m/s while the sensor lay
    still. Over Doppler seeds 0-5 the motion lasts 21.6-22.1 s and the gyro tilt error is 0.15-1.09 deg."""
    root = require(TI_MMWAVE)
    with BagReader(root / "ti_mmwave_rospkg_demo.bag") as reader:
        scans = list(reader.radar_scans(TOPIC))
        imu = reader.imu(IMU_TOPIC)
        stamps = _scan_stamps_in_imu_clock(reader)[: len(scans)]
    assert len(scans) == 412 and all(s.stamp_ns > 0 for s in scans)  # stamp 0 in the header: the log time

    def velocities(base_radar):
        pipeline = OdometryPipeline(from_dict(PipelineConfig, {"extrinsics": {"base_radar": base_radar}}))
        out = []
        for scan in scans:
            v = pipeline.process(scan).doppler_velocity
            out.append(np.full(3, np.nan) if v is None else v)
        return np.array(out)

    v = velocities(_base_radar(root))
    assert np.isfinite(v).all(axis=1).mean() > 0.95
    speed = np.linalg.norm(v, axis=1)
    assert 0.8 < np.nanmedian(speed[speed > 0.02]) < 2.0  # handheld walking speed
    assert np.nanmax(speed[-30:]) < 0.02, "the base frame moves during the last 3 s of rest"
    c = compare_with_imu(imu, stamps, v)
    assert 20 < c.motion_s < 23 and c.tilt_error_deg < 1.5
    for w, bound in zip(c.windows, (0.25, 0.35, 0.55), strict=True):
        assert w.windows > 150 and w.median_mps < bound and w.median_mps < 0.5 * w.null_median_mps, w
    calib = yaml.safe_load((root / "calib_ti_mmwave_rospkg_dataset.yaml").read_text())
    unturned = [calib[f"l_b_r_{a}"] for a in "xyz"] + [calib[f"q_b_r_{a}"] for a in "xyzw"]
    wrong = compare_with_imu(imu, stamps, velocities(unturned))
    assert all(w.median_mps > w.null_median_mps for w in wrong.windows), wrong
    flipped = compare_with_imu(imu, stamps, -v)
    assert all(w.median_mps > w.null_median_mps for w in flipped.windows), flipped


def test_replayed_driver_recording_every_scan_answered_without_warning_floods(tmp_path, ros_probe):
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from nav_msgs.msg import Odometry

    root = require(TI_MMWAVE)
    params = tmp_path / "ti.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"extrinsics": {"base_radar": _base_radar(root)},
                                                                  "frames": {"base": "base_link"}}}}))
    odoms = ros_probe.record(Odometry, "/odom")
    velocities = ros_probe.record(TwistWithCovarianceStamped, "/ego_velocity")
    log = tmp_path / "node.log"
    node = start_node([exe("odom_node"), "--ros-args", "--params-file", str(params), "-p", "input.qos:=reliable",
                       "-r", f"radar/points:={TOPIC}"], log)
    try:  # what the node publishes before the probe is matched with it would be lost (volatile)
        assert ros_probe.spin_until(lambda: ros_probe.matched("/odom") and ros_probe.matched("/ego_velocity"), 30)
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
    # the node's Doppler velocity (base frame, on /ego_velocity) against the IMU, as offline (test above);
    # measured 0.17 / 0.24 / 0.37 m/s over 0.5 / 1 / 2 s (null 0.48 / 0.84 / 1.21)
    assert ros_probe.spin_until(lambda: len(velocities) >= 412, 10), len(velocities)
    assert {m.header.frame_id for m in velocities} == {"base_link"}
    index = {s: i for i, s in enumerate(stamps)}
    v = np.full((412, 3), np.nan)
    for m in velocities:
        lin = m.twist.twist.linear
        v[index[stamp_to_ns(m.header.stamp)]] = (lin.x, lin.y, lin.z)
        assert m.twist.covariance[0] > 0 and m.twist.covariance[35] >= 1e6  # no angular rate measured
    with BagReader(root / "ti_mmwave_rospkg_demo.bag") as reader:
        c = compare_with_imu(reader.imu(IMU_TOPIC), _scan_stamps_in_imu_clock(reader)[:412], v)
    one_second = c.windows[1]
    assert one_second.median_mps < 0.35 and one_second.median_mps < 0.5 * one_second.null_median_mps, c.as_dict()
