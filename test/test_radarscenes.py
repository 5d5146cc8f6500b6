"""The real RadarScenes sequence 105 (four 2-D automotive radars, z = 0, Doppler, RCS, DGPS odometry): the Doppler
ego velocity of a radar without elevation, and the geometric odometry of one sensor through its extrinsic."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from conftest import RADARSCENES, require
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.geometry import invert, pose_from_xyz_quat
from super4dr_core.io.bags import BagReader
from super4dr_core.odometry import RadarOdometry
from super4dr_core.odometry.doppler import estimate_ego_velocity
from super4dr_core.types import Trajectory


@pytest.fixture(scope="module")
def seq105():
    root = require(RADARSCENES)
    ext = yaml.safe_load((root / "extrinsics.yaml").read_text())["/**"]["ros__parameters"]["extrinsics"]
    with BagReader(root / "radarscenes_seq105") as reader:
        scans = [s for _, s in zip(range(300), reader.radar_scans("/radar_3/points"))]
        gt = Trajectory(*reader.odometry("/ground_truth/odom"))
    v = np.asarray(ext["base_radar_3"], dtype=np.float64)
    return scans, gt, pose_from_xyz_quat(v[:3], v[3:])


def _gt_pose(gt: Trajectory, stamp_ns: int) -> np.ndarray:
    return gt.poses[int(np.argmin(np.abs(np.asarray(gt.stamps_ns) - stamp_ns)))]


def test_planar_radar_doppler_velocity_matches_the_dgps_speed(seq105):
    scans, gt, T_base_radar = seq105
    assert all(np.all(s.xyz[:, 2] == 0) for s in scans[:5])  # a 2-D radar: no elevation
    for a, b in zip(scans[0:280:40], scans[10:290:40]):
        est = estimate_ego_velocity(a.xyz, a.rrv)
        assert est.valid, est.reason  # v_z is unobservable: solved in the plane, not rejected as singular
        assert est.velocity_mps[2] == 0.0 and est.covariance[2, 2] >= 1e5
        # the sensor's speed from the ground-truth poses of the rear axle, moved to the sensor's mount
        Ta, Tb = _gt_pose(gt, a.stamp_ns) @ T_base_radar, _gt_pose(gt, b.stamp_ns) @ T_base_radar
        speed = np.linalg.norm(Tb[:3, 3] - Ta[:3, 3]) / ((b.stamp_ns - a.stamp_ns) * 1e-9)
        assert abs(np.linalg.norm(est.velocity_mps) - speed) < 0.5, (np.linalg.norm(est.velocity_mps), speed)


def test_geometric_odometry_of_one_planar_radar(seq105):
    """300 scans (22 s, about 450 m at 20 m/s) of the front-left radar, Doppler-fused, against the DGPS poses."""
    scans, gt, T_base_radar = seq105
    odo = RadarOdometry()
    poses, doppler_valid = [], []
    for s in scans:
        poses.append(T_base_radar @ odo.register_scan(s) @ invert(T_base_radar))
        doppler_valid.append(odo.last_step.ego_velocity.valid)
    assert np.mean(doppler_valid) > 0.95
    m = evaluate_odometry(gt, Trajectory(np.array([s.stamp_ns for s in scans]), np.stack(poses)))
    assert m.path_length_m > 350
    # 0.0083 / 0.0070 here; with the 3-D scans' 0.3 m threshold floor 0.031 / 0.048 (whole sequence: diverged)
    assert m.t_rel < 0.02 and m.r_rel < 0.02, m
