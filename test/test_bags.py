"""Bag IO: rosbag2 (MCAP, sqlite3, bare files) and ROS 1 bags written with rosbags, read back; error paths."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from msg_adapters import RosbagsFactory, build_odometry, scan_to_pointcloud2
from super4dr_core.errors import BagError
from super4dr_core.geometry import make_pose
from super4dr_core.io.bags import BagReader, BagWriter
from super4dr_core.types import RadarScan


def _scans(n=5, with_features=True):
    rng = np.random.default_rng(3)
    return [RadarScan(stamp_ns=1_000_000_000 + i * 100_000_000, frame_id="radar", xyz=rng.normal(size=(20 + i, 3)),
                      rrv=rng.normal(size=20 + i) if with_features else None,
                      rcs=rng.normal(size=20 + i) if with_features else None) for i in range(n)]


def _write_ros2(path, storage, scans):
    with BagWriter(path, storage=storage) as w:
        f = RosbagsFactory(w.typestore)
        for i, s in enumerate(scans):
            w.write("/radar/points", scan_to_pointcloud2(s, f), s.stamp_ns)
            w.write("/gt", build_odometry(make_pose(t=[i, 0, 0]), s.stamp_ns, "odom", "radar", f), s.stamp_ns)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbag2_roundtrip(tmp_path, storage):
    scans = _scans()
    _write_ros2(tmp_path / "rec", storage, scans)
    with BagReader(tmp_path / "rec") as bag:
        topics = {t.name: (t.msgtype, t.count) for t in bag.topics()}
        assert topics == {"/radar/points": ("sensor_msgs/msg/PointCloud2", 5), "/gt": ("nav_msgs/msg/Odometry", 5)}
        back = list(bag.radar_scans("/radar/points"))
        stamps, poses = bag.odometry("/gt")
    for a, b in zip(scans, back):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.xyz, b.xyz)
        np.testing.assert_array_equal(a.rrv, b.rrv)
    assert [p[0, 3] for p in poses] == [0, 1, 2, 3, 4] and stamps[0] == scans[0].stamp_ns


@pytest.mark.parametrize("storage,suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_bare_storage_files(tmp_path, storage, suffix):
    _write_ros2(tmp_path / "rec", storage, _scans(3))
    bare = next((tmp_path / "rec").glob(f"*{suffix}"))
    with BagReader(bare) as bag:
        assert len(list(bag.radar_scans("/radar/points"))) == 3


def test_ros1_pointcloud_with_channels(tmp_path):
    """NTU4DRadLM radar format: ROS 1 sensor_msgs/PointCloud with channels Doppler, Power, ..."""
    path = tmp_path / "ntu.bag"
    rng = np.random.default_rng(5)
    xyz = rng.normal(size=(6, 3)).astype(np.float32)
    with BagWriter(path, storage="ros1") as w:
        ts = w.typestore
        T = ts.types
        for k in range(3):
            hdr = T["std_msgs/msg/Header"](seq=k, stamp=T["builtin_interfaces/msg/Time"](sec=10 + k, nanosec=5),
                                           frame_id="radar")
            pts = [T["geometry_msgs/msg/Point32"](x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in xyz]
            chans = [T["sensor_msgs/msg/ChannelFloat32"](name=n, values=np.arange(6, dtype=np.float32) * s)
                     for n, s in (("Doppler", 1.0), ("Range", 2.0), ("Power", 3.0))]
            w.write("/radar_enhanced_pcl", T["sensor_msgs/msg/PointCloud"](header=hdr, points=pts, channels=chans),
                    (10 + k) * 10**9)
    with BagReader(path) as bag:
        assert bag.is_ros1
        assert bag.topics()[0].msgtype == "sensor_msgs/msg/PointCloud"
        scans = list(bag.radar_scans("/radar_enhanced_pcl"))
    assert len(scans) == 3 and scans[1].stamp_ns == 11 * 10**9 + 5
    np.testing.assert_array_equal(scans[0].xyz, xyz)
    np.testing.assert_array_equal(scans[0].rrv, np.arange(6) * 1.0)
    np.testing.assert_array_equal(scans[0].rcs, np.arange(6) * 3.0)


def test_errors(tmp_path):
    with pytest.raises(BagError, match="not found"):
        BagReader(tmp_path / "missing")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagError, match="without metadata.yaml"):
        BagReader(tmp_path / "empty_dir")
    _write_ros2(tmp_path / "rec", "mcap", _scans(3))
    with BagReader(tmp_path / "rec") as bag:
        with pytest.raises(BagError, match="topic '/nope' not in"):
            list(bag.radar_scans("/nope"))
        with pytest.raises(BagError, match="has type nav_msgs/msg/Odometry, expected sensor_msgs"):
            list(bag.radar_scans("/gt"))
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "rec")


def test_truncated_bag(tmp_path):
    scans = _scans(40)
    _write_ros2(tmp_path / "rec", "mcap", scans)
    src = next((tmp_path / "rec").glob("*.mcap"))
    cut = tmp_path / "cut.mcap"
    data = src.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="truncated|cannot open"):
        with BagReader(cut) as bag:
            list(bag.radar_scans("/radar/points"))


def test_real_vod_bag(vod_bag, tmp_path):
    with BagReader(vod_bag) as bag:
        assert {t.name: t.count for t in bag.topics()} == {"/radar/points": 267, "/ground_truth/odom": 267}
        scans = list(bag.radar_scans("/radar/points"))
    assert all(s.rrv is None and s.rcs is None for s in scans)
    assert 150 < np.mean([len(s) for s in scans]) < 350
    bare = tmp_path / "copy.mcap"
    shutil.copy(next(vod_bag.glob("*.mcap")), bare)
    with BagReader(bare) as bag:
        assert bag.count("/radar/points") == 267
