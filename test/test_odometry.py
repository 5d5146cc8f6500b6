"""RadarOdometry on synthetic sequences (known truth) and on a real VoD recording."""

from __future__ import annotations

import numpy as np
import pytest

from super4dr_core.sim import simple_world as synthetic
from super4dr_core.eval.trajectory import evaluate_odometry, relative_errors
from super4dr_core.geometry import invert
from super4dr_core.io.bags import BagReader
from super4dr_core.odometry import OdometryConfig, RadarOdometry
from super4dr_core.odometry.config import DopplerConfig
from super4dr_core.types import RadarScan, Trajectory


def _run(scans, config=None):
    odo = RadarOdometry(config)
    poses = [odo.register_scan(s) for s in scans]
    return odo, np.asarray(poses)


def test_tracks_synthetic_sequence():
    scans, truth = synthetic.scans(80)
    odo, est = _run(scans)
    assert odo.last_step.status == "registered"
    # horizontal: vertical facades and poles leave z weakly observed (as radar's few ground returns do)
    end_err = np.linalg.norm(est[-1][:2, 3] - truth[-1][:2, 3])
    length = np.linalg.norm(np.diff([T[:3, 3] for T in truth], axis=0), axis=1).sum()
    assert end_err / length < 0.01, end_err
    t_rel, _, _ = relative_errors(np.asarray(truth), est, lengths_m=(10, 20, 30), step_frames=5)
    assert t_rel < 0.01  # measured 0.0066
    assert np.isfinite(odo.last_step.covariance).all() and np.all(np.diag(odo.last_step.covariance) > 0)


def test_first_pose_is_identity_and_odom_is_first_radar_frame():
    scans, _ = synthetic.scans(3)
    odo, est = _run(scans)
    np.testing.assert_array_equal(est[0], np.eye(4))
    assert odo.stamps_ns == [s.stamp_ns for s in scans]


def test_sparse_scan_skipped_and_motion_model_carries_pose():
    scans, truth = synthetic.scans(30)
    scans[20] = RadarScan(stamp_ns=scans[20].stamp_ns, frame_id="radar", xyz=np.zeros((2, 3)) + 5)
    scans[21] = RadarScan(stamp_ns=scans[21].stamp_ns, frame_id="radar", xyz=np.zeros((0, 3)))
    odo = RadarOdometry()
    statuses = []
    for s in scans:
        odo.register_scan(s)
        statuses.append(odo.last_step.status)
    assert statuses[20] == statuses[21] == "skipped"
    # constant velocity over the gap: the skipped poses advance by the last registered motion (~0.8 m per scan)
    steps = [invert(odo.poses[k - 1]) @ odo.poses[k] for k in (19, 20, 21)]
    np.testing.assert_allclose(steps[1], steps[0], atol=1e-9)
    np.testing.assert_allclose(steps[2], steps[0], atol=1e-9)
    assert np.linalg.norm(steps[0][:3, 3]) == pytest.approx(0.8, abs=0.15)
    assert np.linalg.norm(odo.poses[-1][:3, 3] - truth[-1][:3, 3]) < 0.5


def test_time_going_backwards_resets():
    scans, _ = synthetic.scans(20)
    odo = RadarOdometry()
    for s in scans + scans[:5]:
        odo.register_scan(s)
    assert len(odo.poses) == 5
    np.testing.assert_array_equal(odo.poses[0], np.eye(4))
    assert odo.stamps_ns[0] == scans[0].stamp_ns


def test_doppler_prior_and_moving_point_rejection():
    scans, truth = synthetic.scans(50, seed=4, with_rrv=True, movers=60)
    with_doppler, _ = _run(scans)
    assert with_doppler.last_step.ego_velocity.valid
    v = with_doppler.last_step.ego_velocity.velocity_mps
    np.testing.assert_allclose(v[:2], [8.0, 0], atol=0.1)
    assert abs(v[2]) < 0.3  # the narrow elevation spread leaves v_z weakly observed
    n_used = len(with_doppler.last_step.points_radar)
    assert n_used <= len(scans[-1]) - 55  # the 60 movers are gone


def test_doppler_fusion_lowers_drift():
    """Measured over seeds 4-11 (60 scans, 60 movers): t_rel 0.0052 mean with Doppler, 0.0083 without."""
    t = {"doppler": [], "blind": []}
    for seed in (4, 5, 6):
        scans, truth = synthetic.scans(60, seed=seed, with_rrv=True, movers=60)
        for name, cfg in (("doppler", None), ("blind", OdometryConfig(doppler=DopplerConfig(enabled=False)))):
            _, est = _run(scans, cfg)
            t[name].append(relative_errors(np.asarray(truth), est, lengths_m=(10, 20, 30), step_frames=5)[0])
    assert max(t["doppler"]) < 0.006
    assert np.mean(t["doppler"]) < 0.75 * np.mean(t["blind"]), t


def test_real_vod_sequence(vod_bag):
    """vod_delft_23 (85 m, -87 deg yaw), xyz only. Measured: t_rel 0.028 m/m, r_rel 0.040 deg/m."""
    with BagReader(vod_bag) as bag:
        scans = list(bag.radar_scans("/radar/points"))
        gt = Trajectory(*bag.odometry("/ground_truth/odom"))
    odo, est = _run(scans)
    m = evaluate_odometry(gt, Trajectory(odo.stamps_ns, est))
    assert m.frames == 267 and m.segments > 10
    assert m.t_rel < 0.04 and m.r_rel < 0.07, m
    # sanity of the metric itself: the same trajectory at half scale is far worse
    half = est.copy()
    half[:, :3, 3] *= 0.5
    assert evaluate_odometry(gt, Trajectory(odo.stamps_ns, half)).t_rel > 0.4


def test_planar_registration_on_real_vod(vod_bag):
    """registration.planar: every step keeps only its yaw and x, y; on vod_delft_23 (level streets) the rotation
    drift falls (measured r_rel 0.041 -> 0.027 deg/m, t_rel 0.028 -> 0.030)."""
    from super4dr_core.config import from_dict
    from super4dr_core.geometry import planar_part

    with BagReader(vod_bag) as bag:
        scans = list(bag.radar_scans("/radar/points"))
        gt = Trajectory(*bag.odometry("/ground_truth/odom"))
    metrics = {}
    for planar in (False, True):
        odo, est = _run(scans, from_dict(OdometryConfig, {"registration": {"planar": planar}}))
        metrics[planar] = evaluate_odometry(gt, Trajectory(odo.stamps_ns, est))
    steps = np.linalg.inv(est[:-1]) @ est[1:]
    np.testing.assert_allclose(steps, planar_part(steps), atol=1e-9)
    assert metrics[True].r_rel < 0.8 * metrics[False].r_rel and metrics[True].t_rel < 1.15 * metrics[False].t_rel


def test_reset_clears_state():
    scans, _ = synthetic.scans(10)
    odo, _ = _run(scans)
    odo.reset()
    assert odo.poses == [] and len(odo.local_map) == 0
    odo.register_scan(scans[5])
    np.testing.assert_array_equal(odo.last_pose, np.eye(4))
    assert invert(odo.last_pose).shape == (4, 4)


def test_planar_registration_holds_the_height_where_the_6dof_one_drifts():
    """Simulated street (level ground), 15 s, seed 0: the 6-DoF registration from the constant-velocity guess (no
    level guess, no motion prior) lets its height drift metres (the radar's narrow elevation leaves the pitch
    drifting, the height follows it): 10.8 m at most on 2026-12-17's machine, 12.7 m on 2026-12-25's (AVX-512); the
    planar registration (yaw and x, y per step) holds it within 0.43-0.44 m (0.15 m on seed 1). The 6-DoF drift is
    chaotic: with the level guess (the default since 2026-12-24) and without the prior it was above 2 m on one
    machine and 1.6 m on the other, which is why only the raw registration's drift is asserted."""
    from super4dr_core.config import from_dict
    from super4dr_core.pipeline import OdometryPipeline, PipelineConfig
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    sim = Simulator(SimConfig(scene="street", seconds=15.0, seed=0))
    scans = [sim.radar_scan(k).scan for k in range(len(sim.radar_times))]
    gt = sim.ground_truth(sim.radar_times)
    result = {}
    for name, registration in (("6dof", {"motion_prior_std": [], "level_guess": False}), ("planar", {"planar": True})):
        p = OdometryPipeline(from_dict(PipelineConfig, {"extrinsics": sim.extrinsics(), "registration": registration}))
        for s in scans:
            p.process(s)
        result[name] = np.abs(p.trajectory().poses[:, 2, 3] - gt.poses[:, 2, 3]).max()
    assert result["6dof"] > 2.0 and result["planar"] < 1.0, result


def test_motion_prior_needs_six_positive_values():
    from super4dr_core.config import from_dict
    from super4dr_core.errors import ConfigError
    from super4dr_core.odometry.config import RegistrationConfig

    assert from_dict(RegistrationConfig, {"motion_prior_std": []}).motion_prior_std == ()
    with pytest.raises(ConfigError, match="motion_prior_std"):
        from_dict(RegistrationConfig, {"motion_prior_std": [1.0, 2.0]})


@pytest.mark.parametrize("mode", ["geometric", "learned, refined", "learned alone"])
def test_covariance_is_positive_definite_and_grows_most_on_motion_model_steps(mode, tmp_path):
    """In every mode: each pose covariance positive definite and never shrinking; a skipped scan (motion model)
    adds more than a registered one; the twist covariance filled from the second scan on."""
    config = {}
    if mode != "geometric":
        from super4dr_core.config import from_dict as cfg
        from super4dr_core.odometry.train import TrainConfig, save_untrained

        save_untrained(cfg(TrainConfig, {"network": {"n_points": 48, "width": 8, "k_small": 4, "k_large": 8,
                                                     "k_cost": 6, "k_patch": 4}}), tmp_path / "net.pt")
        config = {"model": {"path": str(tmp_path / "net.pt"), "refine": mode == "learned, refined"}}
    from super4dr_core.config import from_dict

    scans, _ = synthetic.scans(24)
    scans[15] = RadarScan(stamp_ns=scans[15].stamp_ns, frame_id="radar", xyz=np.zeros((2, 3)) + 5)
    odo = RadarOdometry(from_dict(OdometryConfig, config))
    traces, statuses = [], []
    for k, s in enumerate(scans):
        odo.register_scan(s)
        step = odo.last_step
        assert np.linalg.eigvalsh(step.covariance).min() > 0, (k, step.status)
        assert (step.twist_covariance is None) == (k == 0)
        if k:
            assert np.linalg.eigvalsh(step.twist_covariance).min() > 0, (k, step.status)
        traces.append(np.trace(step.covariance))
        statuses.append(step.status)
    growth = np.diff(traces)
    assert (growth > 0).all()
    if mode != "learned alone":  # the sparse scan is skipped: the motion model's step is the least certain
        assert statuses[15] == "skipped"
        assert growth[14] > 3 * np.median(growth), (growth[14], np.median(growth))


def test_step_covariance_moves_to_odom_by_the_adjoint():
    """A step error in the new radar frame (T exp(eta)) is the left perturbation Ad(T) eta in odom: the Monte
    Carlo covariance of the latter matches Ad Q Ad^T."""
    from scipy.spatial.transform import Rotation

    from super4dr_core.geometry import adjoint, make_pose, se3_exp, se3_log

    rng = np.random.default_rng(0)
    T = make_pose(Rotation.from_euler("ZYX", [0.7, 0.1, -0.2]).as_matrix(), [12.0, -5.0, 1.0])
    Q = np.diag([0.02, 0.01, 0.005, 0.002, 0.001, 0.003]) ** 2
    eta = rng.multivariate_normal(np.zeros(6), Q, 20000)
    eps = np.array([se3_log(T @ se3_exp(e) @ invert(T)) for e in eta])
    expected = adjoint(T) @ Q @ adjoint(T).T
    np.testing.assert_allclose(np.cov(eps.T), expected, atol=0.05 * np.abs(expected).max())


def test_pipeline_estimate_is_in_the_base_frame():
    """The pipeline's named estimate per scan (what odom_node publishes): pose of base_link in odom, its twist and
    the Doppler velocity in base_link, against the simulator's ground truth (radar 3.6 m ahead of and 0.7 m above
    base_link, 11 m/s). Horizontal velocity (the street's radar sees little elevation, so v_z is loose: up to 1 m/s
    off) measured: median error 0.16 m/s from the poses, 0.13 from the Doppler (the lever arm applied with the rate
    over 0.5 s; with one step's rate 0.16)."""
    from super4dr_core.config import from_dict
    from super4dr_core.geometry import invert
    from super4dr_core.pipeline import OdometryPipeline, PipelineConfig
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    sim = Simulator(SimConfig(scene="street", seconds=6.0, seed=0))
    gt = sim.ground_truth(sim.radar_times)
    p = OdometryPipeline(from_dict(PipelineConfig, {"extrinsics": sim.extrinsics()}))
    estimates = [p.process(sim.radar_scan(k).scan) for k in range(len(sim.radar_times))]
    assert estimates[0].linear_velocity is None and estimates[0].twist_covariance is None
    v_pose, v_doppler = [], []
    for k in range(1, len(estimates)):
        e = estimates[k]
        np.testing.assert_array_equal(e.T_odom_base, p.poses[k])
        assert np.all(np.linalg.eigvalsh(e.pose_covariance) > 0)
        if e.status != "registered":
            continue
        dt = (gt.stamps_ns[k] - gt.stamps_ns[k - 1]) * 1e-9
        v_gt = (invert(gt.poses[k - 1]) @ gt.poses[k])[:3, 3] / dt  # base_link's, in base_link
        v_pose.append(np.linalg.norm(e.linear_velocity[:2] - v_gt[:2]))
        if e.doppler_velocity is not None:
            v_doppler.append(np.linalg.norm(e.doppler_velocity[:2] - v_gt[:2]))
    assert len(v_pose) > 0.8 * len(estimates) and len(v_doppler) > 0.9 * len(v_pose)
    print(f"median horizontal velocity error: poses {np.median(v_pose):.3f} m/s, Doppler {np.median(v_doppler):.3f}")
    assert np.median(v_pose) < 0.25 and np.median(v_doppler) < 0.25, (np.median(v_pose), np.median(v_doppler))
