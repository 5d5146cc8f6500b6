"""`super4dr simulate`: the recording, read back through the project's own bag reader and adapters, its
determinism, the reference map, and the geometric odometry tracking a simulated drive."""

from __future__ import annotations

import json

import numpy as np
import pytest
from proc_helpers import exe, run

from msg_adapters import camera_info_to_intrinsics, image_to_numpy
from super4dr_core.config import from_dict, load_yaml
from super4dr_core.io.bags import BagReader
from super4dr_core.io.trajectory_files import read_tum
from super4dr_core.pipeline import PipelineConfig
from super4dr_core.sim.config import SimConfig
from super4dr_core.sim.record import record
from super4dr_core.sim.simulator import Simulator

SHORT = {"scene": "parking", "seconds": 2.0, "seed": 5, "camera": {"width": 160, "height": 120}}


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "rec"
    r = run([exe("super4dr"), "simulate", "--scene", "parking", "--seconds", "2", "--seed", "5", "--width", "160",
             "--height", "120", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert "simulate" in r.stderr  # progress bar
    return out, json.loads(r.stdout)


def test_simulate_writes_bag_and_ground_truth_files(short_recording):
    out, summary = short_recording
    assert summary["scans"] == 30 and summary["images"] == 20 and summary["reference_points"] > 10000
    for name in ("metadata.yaml", "reference_map.ply", "ground_truth.tum", "extrinsics.yaml", "simulation.yaml"):
        assert (out / name).stat().st_size > 0, name
    with BagReader(out) as bag:
        topics = {t.name: (t.msgtype, t.count) for t in bag.topics()}
    assert topics == {
        "/radar/points": ("sensor_msgs/msg/PointCloud2", 30),
        "/camera/image_raw": ("sensor_msgs/msg/Image", 20),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", 20),
        "/ground_truth/odom": ("nav_msgs/msg/Odometry", 40),  # every radar and camera instant, shared ones once
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    }


def test_recording_reads_back_unchanged(short_recording):
    out, _ = short_recording
    sim = Simulator(from_dict(SimConfig, SHORT))
    with BagReader(out) as bag:
        scans = list(bag.radar_scans("/radar/points"))
        images = [image_to_numpy(m.msg) for m in bag.messages(["/camera/image_raw"])]
        infos = [camera_info_to_intrinsics(m.msg) for m in bag.messages(["/camera/camera_info"])]
        stamps, poses = bag.odometry("/ground_truth/odom")
        tf = next(iter(bag.messages(["/tf_static"]))).msg
    for k in (0, 17, 29):
        expected = sim.radar_scan(k).scan
        assert scans[k].stamp_ns == expected.stamp_ns and scans[k].frame_id == "radar"
        assert np.allclose(scans[k].xyz, expected.xyz, atol=1e-4)
        assert np.allclose(scans[k].rrv, expected.rrv, atol=1e-5) and np.allclose(scans[k].rcs, expected.rcs, atol=1e-4)
    assert np.array_equal(images[7], sim.camera_frame(7).image)
    assert np.allclose(infos[0].K, sim.camera.K) and infos[0].width == 160 and infos[0].frame_id == "camera"
    gt = sim.ground_truth()
    assert np.array_equal(np.asarray(stamps), gt.stamps_ns) and np.allclose(np.asarray(poses), gt.poses, atol=1e-9)
    tum = read_tum(out / "ground_truth.tum")
    assert np.allclose(tum.poses, gt.poses, atol=1e-6)
    assert [t.child_frame_id for t in tf.transforms] == ["radar", "camera"]
    # the extrinsics file is a params file the pipeline (and the nodes) load as it is
    ext = load_yaml(PipelineConfig, out / "extrinsics.yaml").extrinsics
    assert np.allclose(ext.T_base_radar(), sim.T_base_radar, atol=1e-8)
    assert np.allclose(ext.T_radar_camera(), sim.T_radar_camera, atol=1e-8)


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    config = from_dict(SimConfig, {**SHORT, "seconds": 1.0})
    a, b = record(config, tmp_path / "a" / "rec"), record(config, tmp_path / "b" / "rec")
    c = record(from_dict(SimConfig, {**SHORT, "seconds": 1.0, "seed": 6}), tmp_path / "c" / "rec")
    for name in ("rec.mcap", "metadata.yaml", "reference_map.ply", "ground_truth.tum", "extrinsics.yaml"):
        assert (a.path / name).read_bytes() == (b.path / name).read_bytes(), name
    assert (a.path / "rec.mcap").read_bytes() != (c.path / "rec.mcap").read_bytes()


def test_reference_map_is_dense_static_and_in_the_odom_frame():
    sim = Simulator(SimConfig(scene="street", seconds=4.0, seed=2))
    ref = sim.reference_map()
    assert len(ref) > 50000
    # the ground plane lies at z = 0 in odom (odom = base_link at the start, on the road)
    near = np.linalg.norm(ref[:, :2], axis=1) < 8.0
    assert abs(np.median(ref[near, 2])) < 0.05
    # moving objects are left out: no reference point on (inside the box of) any mover at any instant
    from super4dr_core.geometry import invert, transform_points
    from super4dr_core.sim.world import Primitives

    world_pts = transform_points(invert(sim.T_odom_world), ref)
    for t in np.arange(0.0, 4.0, 0.25):
        movers = Primitives.concat([m.primitives(t) for m in sim.world.movers])
        for c, yaw, half in zip(movers.center, movers.yaw, movers.half):
            d = world_pts - c
            lx = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
            ly = -np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1]
            inside = (np.abs(lx) < half[0]) & (np.abs(ly) < half[1]) & (np.abs(d[:, 2]) < half[2]) & (
                world_pts[:, 2] > 0.05)
            assert not inside.any(), f"reference points on a mover at t={t}"
    # and the static world is there: parked cars, facades, trees (above the ground)
    assert np.mean(ref[:, 2] > 0.3) > 0.2


def test_bad_simulate_arguments_are_one_line_errors(tmp_path):
    r = run([exe("super4dr"), "simulate", "--scene", "moon", "--out", str(tmp_path / "x")])
    assert r.returncode == 2 and "unknown scene 'moon'" in r.stderr
    (tmp_path / "exists").mkdir()
    r = run([exe("super4dr"), "simulate", "--seconds", "1", "--out", str(tmp_path / "exists")])
    assert r.returncode == 2 and "already exists" in r.stderr


def test_geometric_odometry_tracks_the_demo_drive():
    """The embedded demo drive (street, seed 0, 30 s, a stop halfway) as the demo registers it (planar: a car on a
    level street), and in 6-DoF. Measured over Doppler RANSAC seeds 0-2 (t_rel, r_rel deg/m, ATE m): planar
    0.009-0.010 / 0.019-0.024 / 0.22-0.29; 6-DoF 0.012-0.019 / 0.029-0.041 / 0.27-0.48 with the default
    `registration.level_guess`, and 0.056-0.094 / 0.18-0.29 / 1.0-5.9 without it (the guess extrapolated each
    step's roll and pitch error into the next: roll reached -21 deg, the height -16 m)."""
    from super4dr_core.eval.trajectory import evaluate_odometry
    from super4dr_core.pipeline import OdometryPipeline
    sim = Simulator(SimConfig(scene="street", seconds=30.0, seed=0))
    scans = [sim.radar_scan(k).scan for k in range(len(sim.radar_times))]

    def run(registration):
        pipeline = OdometryPipeline(from_dict(PipelineConfig, {"extrinsics": sim.extrinsics(),
                                                               "registration": registration}))
        statuses = []
        for scan in scans:
            pipeline.process(scan)
            statuses.append(pipeline.odometry.last_step.status)
        return evaluate_odometry(sim.ground_truth(sim.radar_times), pipeline.trajectory()), statuses

    m, statuses = run({"planar": True})
    assert m.path_length_m > 200
    assert m.t_rel < 0.015 and m.r_rel < 0.035 and m.ate_rmse_m < 0.5
    assert set(statuses[1:]) == {"registered"}  # from the first scan on (its Doppler velocity is the true one)
    level, _ = run({})
    assert level.t_rel < 0.03 and level.r_rel < 0.06 and level.ate_rmse_m < 1.0, level
    extrapolated, _ = run({"level_guess": False})
    assert extrapolated.r_rel > 2.0 * level.r_rel, (extrapolated, level)


def test_simulate_from_a_config_file_with_flags_on_top(tmp_path):
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("scene: campus\nseconds: 1.0\nradar:\n  points_per_scan: 1200\ncamera:\n  width: 64\n  height: 48\n")
    out = tmp_path / "rec"
    r = run([exe("super4dr"), "simulate", "--config", str(cfg), "--no-camera", "--platform", "handheld", "--quiet",
             "--out", str(out)])
    assert r.returncode == 0, r.stderr
    with BagReader(out) as bag:
        names = {t.name for t in bag.topics()}
        scans = list(bag.radar_scans("/radar/points"))
    assert "/camera/image_raw" not in names and len(scans) == 15
    assert np.mean([len(s) for s in scans]) > 900
    written = load_yaml(SimConfig, out / "simulation.yaml", section="config")
    assert written.scene == "campus" and written.trajectory.platform == "handheld" and not written.camera.enabled
