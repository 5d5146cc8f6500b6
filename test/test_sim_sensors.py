"""The simulated radar and camera: radar statistics the paper's radar has, Doppler consistent with the ground
truth (checked with the odometry's own estimator), projections of radar points landing on the surfaces they came
from, degradations and the thermal mode."""

from __future__ import annotations

import numpy as np
import pytest

from super4dr_core.geometry import invert, transform_points
from super4dr_core.odometry.doppler import estimate_ego_velocity
from super4dr_core.sim.camera import CameraModel
from super4dr_core.sim.config import CameraConfig, RadarConfig, SimConfig
from super4dr_core.sim.radar import PointKind
from super4dr_core.sim.simulator import Simulator


@pytest.fixture(scope="module")
def street():
    return Simulator(SimConfig(scene="street", seconds=12.0, seed=0))


def _scans(sim, every=3):
    return [sim.radar_scan(k) for k in range(0, len(sim.radar_times), every)]


def test_radar_is_sparse_with_few_ground_returns_ghosts_clutter_and_movers(street):
    scans = _scans(street)
    counts = np.array([len(s.scan) for s in scans])
    assert 240 < counts.mean() < 330 and counts.min() > 150  # VoD-like: a few hundred points per scan
    labels = [s.labels for s in scans]
    ground = np.mean(np.concatenate([lab.is_ground for lab in labels]))
    rays_on_ground = np.mean([s.rays_on_ground for s in scans])
    assert rays_on_ground > 0.3 and ground < 0.05  # the road fills the view but returns little (specular)
    kinds = np.bincount(np.concatenate([lab.kind for lab in labels]), minlength=4) / counts.sum()
    assert 0.01 < kinds[PointKind.GHOST] < 0.08 and 0.01 < kinds[PointKind.CLUTTER] < 0.06
    assert kinds[PointKind.MOVING] > 0.01
    # narrow vertical field of view: nothing above +12 deg, so the tops of buildings and trees are missed
    xyz = np.concatenate([s.labels.true_xyz for s in scans])
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    assert el.max() <= 12.0 + 1e-9 and el.min() >= -12.0 - 1e-9 and np.abs(az).max() <= 60.0 + 1e-9
    # blocky: detections repeat at persistent scatterers, so neighbours are much closer than uniform sampling
    from scipy.spatial import cKDTree

    s = scans[10]
    d, _ = cKDTree(s.labels.true_xyz).query(s.labels.true_xyz, k=2)
    assert np.median(d[:, 1]) < 0.6


def test_noise_has_the_configured_size(street):
    scans = _scans(street, every=5)
    real = [s for s in scans]
    r_err, el_err = [], []
    for s in real:
        keep = s.labels.kind <= PointKind.MOVING
        t, m = s.labels.true_xyz[keep], s.scan.xyz[keep]
        r_err.append(np.linalg.norm(m, axis=1) - np.linalg.norm(t, axis=1))
        el_err.append(np.degrees(np.arctan2(m[:, 2], np.hypot(m[:, 0], m[:, 1]))
                                 - np.arctan2(t[:, 2], np.hypot(t[:, 0], t[:, 1]))))
    cfg = street.config.radar
    assert np.std(np.concatenate(r_err)) == pytest.approx(cfg.range_noise_m, rel=0.15)
    assert np.std(np.concatenate(el_err)) == pytest.approx(cfg.elevation_noise_deg, rel=0.15)


def _true_radar_velocity(sim, t):
    v_world, _ = sim.motion.frame_velocity(t, sim.T_base_radar)
    return (sim.T_world_base(t) @ sim.T_base_radar)[:3, :3].T @ v_world


def test_radial_velocity_matches_the_ground_truth_ego_velocity(street):
    """The foundation's Doppler estimator recovers the true radar velocity from the simulated RRV."""
    errors = []
    for k in range(0, len(street.radar_times), 2):
        s = street.radar_scan(k)
        v_true = _true_radar_velocity(street, street.radar_times[k])
        est = estimate_ego_velocity(s.scan.xyz, s.scan.rrv)
        errors.append(np.linalg.norm(est.velocity_mps[:2] - v_true[:2]) if est.valid else np.inf)
        # static points: rrv = -u . v within the noise
        static = s.labels.kind == PointKind.STATIC
        u = s.labels.true_xyz[static] / np.linalg.norm(s.labels.true_xyz[static], axis=1, keepdims=True)
        resid = s.scan.rrv[static] + u @ v_true
        assert np.std(resid) == pytest.approx(street.config.radar.rrv_noise_mps, rel=0.3)
    errors = np.array(errors)
    assert np.median(errors) < 0.03
    # in a few scans an oncoming car outvotes the static scene: the single-scan estimate follows the car
    assert np.mean(errors < 0.2) > 0.85


def test_odometry_doppler_guard_keeps_the_ego_velocity_when_movers_outvote(street):
    from super4dr_core.odometry import RadarOdometry

    odo = RadarOdometry()
    errors = []
    for k in range(len(street.radar_times)):
        odo.register_scan(street.radar_scan(k).scan)
        ego = odo.last_step.ego_velocity
        v_true = _true_radar_velocity(street, street.radar_times[k])
        errors.append(np.linalg.norm(ego.velocity_mps[:2] - v_true[:2]) if ego.valid else np.inf)
    errors = np.array(errors)
    assert np.mean(np.isfinite(errors)) > 0.97 and errors[np.isfinite(errors)].max() < 0.3


def test_dense_radar_config_gives_thousands_of_points():
    sim = Simulator(SimConfig(scene="street", seconds=2.0, radar=RadarConfig(points_per_scan=3000)))
    n = [len(sim.radar_scan(k).scan) for k in range(0, 30, 10)]
    assert min(n) > 2000


def test_radar_points_project_onto_the_surfaces_they_came_from(street):
    """Render the camera at a radar instant; project the radar's static detections: same object, same depth."""
    agree, depth_err, noisy_err = [], [], []
    for k in range(0, len(street.radar_times), 15):
        t = street.radar_times[k]
        s = street.radar_scan(k)
        T_world_cam = street.T_world_base(t) @ street.T_base_camera
        frame = street.camera.render(s.scan.stamp_ns, T_world_cam, street.world.primitives(t), street.world.roads,
                                     np.random.default_rng(0))
        keep = s.labels.kind == PointKind.STATIC
        T_cam_radar = invert(street.T_base_camera) @ street.T_base_radar
        for xyz, errs in ((s.labels.true_xyz[keep], depth_err), (s.scan.xyz[keep], noisy_err)):
            p = transform_points(T_cam_radar, xyz)
            front = p[:, 2] > 0.5
            uv = (street.camera.K @ p[front].T).T
            u, v = (uv[:, 0] / uv[:, 2]).astype(int), (uv[:, 1] / uv[:, 2]).astype(int)
            inside = (u >= 0) & (u < frame.depth.shape[1]) & (v >= 0) & (v < frame.depth.shape[0])
            z, u, v = p[front][inside, 2], u[inside], v[inside]
            errs.append(np.abs(frame.depth[v, u] - z))
            if errs is depth_err:
                agree.append(frame.object_id[v, u] == s.labels.object_id[keep][front][inside])
    agree, depth_err, noisy_err = (np.concatenate(a) for a in (agree, depth_err, noisy_err))
    assert len(agree) > 300
    assert np.mean(agree) > 0.9 and np.median(depth_err) < 0.02  # exact points: same surface
    assert np.median(noisy_err) < 0.5  # measured points: within the radar noise


def test_camera_ground_truth_layers(street):
    frame = street.camera_frame(20)
    H, W = street.config.camera.height, street.config.camera.width
    assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
    assert frame.sky.any() and (~frame.sky).any() and np.isinf(frame.depth[frame.sky]).all()
    assert np.isfinite(frame.depth[~frame.sky]).all() and (frame.depth[~frame.sky] > 0).all()
    n = np.linalg.norm(frame.normals[~frame.sky], axis=-1)
    assert np.allclose(n, 1.0, atol=1e-5)
    # the bottom rows see the road: normals point up, i.e. -y in the optical frame
    assert np.median(frame.normals[-5:, :, 1]) < -0.9 and (frame.object_id[-5:] == 0).all()
    # photometric detail for multi-view reconstruction: textured, not flat
    assert frame.image[~frame.sky].std() > 20


def test_night_fog_and_thermal():
    base = SimConfig(scene="street", seconds=2.0, seed=1)
    day = Simulator(base).camera_frame(5).image.astype(float)
    night = Simulator(SimConfig(scene="street", seconds=2.0, seed=1, camera=CameraConfig(night=True)))
    fog = Simulator(SimConfig(scene="street", seconds=2.0, seed=1, camera=CameraConfig(fog_visibility_m=30.0)))
    n_img, f_frame = night.camera_frame(5).image.astype(float), fog.camera_frame(5)
    assert n_img.mean() < 0.3 * day.mean()
    far = f_frame.depth > 40.0
    assert f_frame.image[far].astype(float).std() < 0.5 * day[far].std()  # fog washes out the distance
    thermal = Simulator(SimConfig(scene="street", seconds=2.0, seed=1, camera=CameraConfig(mode="thermal")))
    assert thermal.camera.encoding == "mono8"
    t_frame = thermal.camera_frame(5)
    assert t_frame.image.ndim == 2 and t_frame.image[t_frame.sky].mean() < 40  # the sky is cold


def test_invalid_camera_config():
    from super4dr_core.errors import ConfigError

    with pytest.raises(ConfigError, match="mode"):
        CameraModel(CameraConfig(mode="lidar"))
