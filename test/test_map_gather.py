"""Keyframe gathering and the spool (pure core): posing by interpolation, the smoothed keyframe poses, spacing,
crash-safe resume."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from super4dr_core.mapping.gather import GatherConfig, KeyframeGatherer
from super4dr_core.mapping.spool import KeyframeSelector, KeyframeSpool, SpoolError

K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]])


def _pose(x: float, yaw_deg: float = 0.0) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[0, 3] = x
    return T


def _image(value: int) -> np.ndarray:
    img = np.zeros((60, 80, 3), np.uint8)
    img[..., 0] = value
    img[10:20, 10:30, 1] = 200
    return img


def test_items_wait_for_odometry_and_are_posed_by_interpolation(tmp_path):
    spool = KeyframeSpool(tmp_path / "spool")
    T_base_radar = _pose(2.0)
    g = KeyframeGatherer(spool, GatherConfig(min_distance_m=0.5, smooth_window_s=0.0), T_base_radar, np.eye(4))
    g.add_scan(150, np.array([[5.0, 0.0, 0.0], [0.1, 0.0, 0.0]]))  # the second point is inside min_range
    g.add_image(150, _image(10), K, 80, 60)
    assert spool.scans == 0 and len(spool) == 0  # no odometry yet
    g.add_pose(100, _pose(0.0))
    assert spool.scans == 0  # the odometry has not reached the stamp
    g.add_pose(200, _pose(1.0))
    assert spool.scans == 1 and len(spool) == 1
    pts = np.load(min((tmp_path / "spool" / "radar").glob("*.npy")))
    np.testing.assert_allclose(pts, [[0.5 + 2.0 + 5.0, 0.0, 0.0]], atol=1e-6)  # halfway pose, extrinsic, point
    kf = spool.keyframes()[0]
    np.testing.assert_allclose(kf.camera.T_world_camera[:3, 3], [2.5, 0, 0], atol=1e-9)
    assert kf.stamp_ns == 150 and kf.image.shape == (60, 80, 3)
    np.testing.assert_allclose(kf.image[0, 0, 0], 10 / 255, atol=1e-6)


def test_the_last_image_before_the_intrinsics_waits_for_them_and_a_wrong_size_is_dropped(tmp_path):
    spool = KeyframeSpool(tmp_path / "spool")
    cfg = GatherConfig(min_distance_m=0.0, min_angle_deg=0.0, max_interval_s=0.0, smooth_window_s=0.0)
    g = KeyframeGatherer(spool, cfg, np.eye(4), np.eye(4))
    g.add_pose(100, _pose(0.0))
    assert g.add_camera_image(110, _image(1)) and g.add_camera_image(120, _image(2))  # no camera_info yet
    g.add_pose(300, _pose(1.0))
    assert len(spool) == 0
    assert g.set_camera(K, 80, 60)  # the last image that waited (120) is added, the one before it is not
    assert [kf.stamp_ns for kf in spool.keyframes()] == [120]
    assert not g.add_camera_image(130, np.zeros((30, 40, 3), np.uint8))  # not the camera's size: dropped
    assert g.add_camera_image(140, _image(3))
    g.set_camera(K * 2, 160, 120)  # a later camera_info changes nothing
    assert [kf.stamp_ns for kf in spool.keyframes()] == [120, 140]
    np.testing.assert_allclose(spool.keyframes()[1].camera.K, K)
    late = KeyframeGatherer(KeyframeSpool(tmp_path / "spool2"), GatherConfig(), np.eye(4), np.eye(4))
    late.add_camera_image(110, np.zeros((30, 40, 3), np.uint8))
    assert not late.set_camera(K, 80, 60)  # the waiting image is not the camera's size: dropped, and said


def test_keyframe_spacing_gaps_and_resume(tmp_path):
    cfg = GatherConfig(min_distance_m=1.0, min_angle_deg=10.0, max_interval_s=0.0, max_pose_gap_s=0.5,
                       smooth_window_s=0.0)
    spool = KeyframeSpool(tmp_path / "spool")
    g = KeyframeGatherer(spool, cfg, np.eye(4), np.eye(4))
    for i in range(11):  # 0.25 m per 0.1 s
        g.add_pose(i * 100_000_000, _pose(0.25 * i))
        g.add_image(i * 100_000_000, _image(i), K, 80, 60)
    assert [round(float(m["T_world_camera"][0][3]), 2) for m in spool.keyframe_meta()] == [0.0, 1.0, 2.0]
    g.add_pose(2_000_000_000, _pose(2.6, yaw_deg=15.0))  # a 1 s gap in the odometry
    g.add_image(1_500_000_000, _image(99), K, 80, 60)
    assert g.stats.dropped == 1 and len(spool) == 3 and g.stats.poses == 12

    # a restarted node resumes: numbering continues, spacing counts from the last spooled keyframe
    spool2 = KeyframeSpool(tmp_path / "spool")
    g2 = KeyframeGatherer(spool2, cfg, np.eye(4), np.eye(4))
    assert g2.stats.keyframes == 3
    g2.add_pose(3_000_000_000, _pose(2.5))
    g2.add_image(3_000_000_000, _image(1), K, 80, 60)  # 0.5 m from the last keyframe: not one
    g2.add_pose(3_100_000_000, _pose(2.5, yaw_deg=12.0))
    g2.add_image(3_100_000_000, _image(2), K, 80, 60)  # turned 12 deg: a keyframe
    assert len(spool2) == 4 and spool2.keyframe_meta()[-1]["index"] == 3


def _drive(t: np.ndarray) -> np.ndarray:
    """T_odom_base along a curve whose yaw and position are quadratics of time (s), with a constant tilt."""
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([0.3 + 0.2 * t + 0.05 * t ** 2,
                                                                 np.full_like(t, 0.02), np.full_like(t, -0.01)])
                                         ).as_matrix()
    out[:, :3, 3] = np.column_stack([8.0 * t + 0.4 * t ** 2, 1.5 * t - 0.3 * t ** 2, 0.05 * t ** 2])
    return out


def _yaw_deg(T: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")[0]))


def test_keyframe_poses_are_the_odometry_smoothed_over_the_window(tmp_path):
    every = GatherConfig(min_distance_m=0.0, min_angle_deg=0.0, max_interval_s=0.0, smooth_window_s=1.0)
    t = np.arange(0, 61) / 15.0  # 4 s of odometry at 15 Hz
    truth = _drive(t)
    rng = np.random.default_rng(3)
    noisy = truth.copy()  # per-pose yaw (0.5 deg) and position (5 cm) noise, as a scan-to-scan odometry's
    yaw_noise = Rotation.from_euler("Z", rng.normal(0, np.radians(0.5), (len(t), 1))).as_matrix()
    noisy[:, :3, :3] = yaw_noise @ truth[:, :3, :3]
    noisy[:, :3, 3] += rng.normal(0, 0.05, (len(t), 3))
    stamps = [int(round(x * 1e9)) for x in t]
    images = np.arange(5, 58, 4)  # images halfway between poses
    image_ns = [(stamps[i] + stamps[i + 1]) // 2 for i in images]
    errors = {}
    for name, poses in (("exact", truth), ("noisy", noisy)):
        for window in (0.0, 1.0):
            spool = KeyframeSpool(tmp_path / f"{name}_{window}")
            g = KeyframeGatherer(spool, GatherConfig(**{**every.__dict__, "smooth_window_s": window}), np.eye(4),
                                 np.eye(4))
            for s in image_ns:
                g.add_image(s, _image(1), K, 80, 60)
            for k, (s, T) in enumerate(zip(stamps, poses)):
                g.add_pose(s, T)
                if window and k == 40:  # placed once the odometry is half the window (0.5 s) past them
                    placed = [kf.stamp_ns for kf in spool.keyframes()]
                    assert placed and max(placed) <= stamps[40] - 5e8 < image_ns[len(placed)]
            if window:
                waiting = sum(s + 5e8 > stamps[-1] for s in image_ns)  # for poses past the end
                assert waiting == 2 and len(spool) == len(images) - waiting
                g.finish()  # placed with the poses there are (one-sided windows)
            assert len(spool) == len(images)
            est = [kf.camera.T_world_camera for kf in spool.keyframes()]
            ref = _drive(np.asarray(image_ns) * 1e-9)
            errors[name, window] = (np.array([abs(_yaw_deg(a) - _yaw_deg(b)) for a, b in zip(est, ref)]),
                                    np.array([np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(est, ref)]))
            # roll and pitch are the interpolated ones (constant here)
            np.testing.assert_allclose([Rotation.from_matrix(a[:3, :3]).as_euler("ZYX")[1:] for a in est],
                                       [[0.02, -0.01]] * len(est), atol=0.02 if name == "noisy" else 1e-9)
    # a quadratic drive is what the fit recovers: exactly, where interpolation between poses cuts its curve
    yaw_fit, pos_fit = errors["exact", 1.0]
    assert yaw_fit.max() < 1e-9 and pos_fit.max() < 1e-9
    assert errors["exact", 0.0][1].max() > 1e-4
    # on the noisy odometry the smoothed poses are closer to the drive, in yaw and in position
    for i in (0, 1):
        assert errors["noisy", 1.0][i].mean() < 0.6 * errors["noisy", 0.0][i].mean()

    # the selector decides on the interpolated poses: smoothing moves the keyframes, not which images they are
    chosen = {}
    for window in (0.0, 1.0):
        spool = KeyframeSpool(tmp_path / f"spaced_{window}")
        g = KeyframeGatherer(spool, GatherConfig(min_distance_m=1.0, min_angle_deg=2.0, smooth_window_s=window),
                             np.eye(4), np.eye(4))
        for k, (s, T) in enumerate(zip(stamps, noisy)):
            g.add_pose(s, T)
            g.add_image(s + 1, _image(1), K, 80, 60)
        g.finish()
        chosen[window] = [kf.stamp_ns for kf in spool.keyframes()]
    assert len(chosen[0.0]) > 10 and chosen[1.0] == chosen[0.0]


def test_smoothing_stays_on_its_side_of_an_odometry_gap(tmp_path):
    cfg = GatherConfig(min_distance_m=0.0, min_angle_deg=0.0, max_interval_s=0.0, max_pose_gap_s=0.2,
                       smooth_window_s=1.0)
    spool = KeyframeSpool(tmp_path / "spool")
    g = KeyframeGatherer(spool, cfg, np.eye(4), np.eye(4))
    t = np.r_[np.arange(0, 16) / 15.0, 1.0 + 0.3 + np.arange(0, 16) / 15.0]  # a 0.3 s gap (over 0.2) after 1 s
    T = _drive(t)
    T[16:, 0, 3] += 5.0  # the odometry jumped across the gap: the poses on its other side must not pull an image
    g.add_image(int(0.95e9), _image(1), K, 80, 60)  # 0.05 s before the gap, its window reaching across it
    g.add_image(int(1.35e9), _image(2), K, 80, 60)  # 0.05 s after it, its window reaching back across it
    for s, pose in zip(t, T):
        g.add_pose(int(round(s * 1e9)), pose)
    g.finish()
    before, after = spool.keyframes()
    np.testing.assert_allclose(before.camera.T_world_camera[:3, 3], _drive(np.array([0.95]))[0, :3, 3], atol=1e-9)
    np.testing.assert_allclose(after.camera.T_world_camera[:3, 3], _drive(np.array([1.35]))[0, :3, 3] + [5, 0, 0],
                               atol=1e-9)


def test_spool_ignores_half_written_files_and_loads_a_mapping_input(tmp_path):
    spool = KeyframeSpool(tmp_path / "s")
    g = KeyframeGatherer(spool, GatherConfig(smooth_window_s=0.0), np.eye(4), np.eye(4))
    rng = np.random.default_rng(0)
    g.add_pose(0, _pose(0.0))
    g.add_scan(0, rng.uniform(2, 10, (200, 3)))
    g.add_image(0, _image(5), K, 80, 60)
    (tmp_path / "s" / "keyframes" / "kf_000001.png").write_bytes(b"\x89PNG partial")  # a crash mid-keyframe
    (tmp_path / "s" / "radar" / ".scan_000001.npy.tmp").write_bytes(b"partial")
    inp = KeyframeSpool(tmp_path / "s").load()
    assert len(inp.keyframes) == 1 and len(inp.points) > 50 and inp.reference is None
    with pytest.raises(SpoolError):
        KeyframeSpool(tmp_path / "empty").load()


def test_selector_first_image_always_counts():
    sel = KeyframeSelector(min_distance_m=0.0, min_angle_deg=0.0, max_interval_s=1.0)
    assert sel.accept(0, np.eye(4))
    assert not sel.accept(500_000_000, _pose(5.0))
    assert sel.accept(1_000_000_000, _pose(5.0))


def test_spool_stays_under_its_bound_dropping_the_oldest_scans_first(tmp_path):
    """Past max_bytes the oldest radar scans are deleted (the newest kept), keyframes stay whole; with no scan
    left, the oldest keyframes go, json before image; a reopened spool resumes its size and numbering."""
    from super4dr_core.mapping.render import Camera
    from super4dr_core.mapping.spool import KeyframeSpool

    cam = Camera(np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]), np.eye(4), 64, 48)
    rng = np.random.default_rng(0)
    scan_bytes = 1000 * 12 + 128  # 1000 float32 points and the .npy header
    spool = KeyframeSpool(tmp_path / "s", max_bytes=20 * scan_bytes)
    for k in range(40):
        spool.add_points(rng.normal(size=(1000, 3)))
        if k % 10 == 0:
            spool.add_keyframe(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), cam, k)
        on_disk = sum(p.stat().st_size for p in (tmp_path / "s").rglob("*") if p.is_file())
        assert on_disk <= spool.max_bytes + 1000 and abs(on_disk - spool.bytes) < 1000
    scans = sorted(p.name for p in (tmp_path / "s" / "radar").glob("scan_*.npy"))
    assert spool.dropped_scans > 0 and scans[-1] == "scan_000039.npy"  # the oldest went, the newest stayed
    assert len(spool.keyframes()) == 4 and spool.dropped_keyframes == 0
    assert all(p.with_suffix(".png").exists() for p in (tmp_path / "s" / "keyframes").glob("kf_*.json"))
    tight = KeyframeSpool(tmp_path / "s", max_bytes=1)  # keyframes alone exceed it: all but the newest go
    assert tight.scans == 0 and len(tight) == 1 and tight.dropped_keyframes == 3
    assert not list((tmp_path / "s" / "keyframes").glob("kf_000000.*"))
