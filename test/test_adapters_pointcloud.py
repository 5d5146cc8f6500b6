"""PointCloud2 <-> RadarScan on rclpy and rosbags messages: layouts, aliases, NaN, malformed clouds, real VoD."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cloud_helpers import make_cloud
from msg_adapters import FieldConfig, RclpyFactory, RosbagsFactory, pointcloud2_to_scan, scan_to_pointcloud2
from super4dr_core.errors import AdapterError
from super4dr_core.types import RadarScan

FACTORIES = {"rclpy": RclpyFactory(), "rosbags": RosbagsFactory()}
DTYPE_RANGES = {1: (-100, 100), 2: (0, 200), 3: (-3000, 3000), 4: (0, 60000), 5: (-10**6, 10**6),
                6: (0, 10**6), 7: (-100.0, 100.0), 8: (-100.0, 100.0)}


def _values(rng, n, datatype):
    lo, hi = DTYPE_RANGES[datatype]
    if datatype in (7, 8):
        return rng.uniform(lo, hi, n)
    return rng.integers(lo, hi, n)


@settings(max_examples=60, deadline=None)
@given(
    n_cols=st.integers(1, 6),
    height=st.sampled_from([1, 2, 3]),
    coord_type=st.sampled_from([7, 8]),
    vel_type=st.sampled_from(list(DTYPE_RANGES)),
    rcs_type=st.sampled_from(list(DTYPE_RANGES)),
    big_endian=st.booleans(),
    pad=st.integers(0, 7),
    row_pad=st.integers(0, 5),
    backend=st.sampled_from(list(FACTORIES)),
    seed=st.integers(0, 2**31 - 1),
)
def test_roundtrip_any_layout(n_cols, height, coord_type, vel_type, rcs_type, big_endian, pad, row_pad, backend,
                              seed):
    rng = np.random.default_rng(seed)
    n = n_cols * height
    xyz = rng.uniform(-50, 50, (n, 3)).astype(np.float32)
    vel = _values(rng, n, vel_type)
    rcs = _values(rng, n, rcs_type)
    cols = {"x": (xyz[:, 0], coord_type), "y": (xyz[:, 1], coord_type), "z": (xyz[:, 2], coord_type),
            "doppler": (vel, vel_type), "intensity": (rcs, rcs_type)}
    msg = make_cloud(FACTORIES[backend], cols, big_endian=big_endian, pad=pad, height=height, row_pad=row_pad)
    scan = pointcloud2_to_scan(msg)
    np.testing.assert_allclose(scan.xyz, xyz, rtol=1e-6)
    np.testing.assert_allclose(scan.rrv, np.asarray(vel, np.float32), rtol=1e-6)
    np.testing.assert_allclose(scan.rcs, np.asarray(rcs, np.float32), rtol=1e-6)
    assert scan.stamp_ns == 1_500_000_000_123 and scan.frame_id == "radar" and scan.dropped_invalid == 0


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 50), with_v=st.booleans(), with_rcs=st.booleans(), backend=st.sampled_from(list(FACTORIES)),
       seed=st.integers(0, 2**31 - 1))
def test_scan_encode_decode_roundtrip(n, with_v, with_rcs, backend, seed):
    rng = np.random.default_rng(seed)
    scan = RadarScan(stamp_ns=int(rng.integers(0, 2**62)), frame_id="radar_front",
                     xyz=rng.normal(size=(n, 3)), rrv=rng.normal(size=n) if with_v else None,
                     rcs=rng.normal(size=n) if with_rcs else None)
    back = pointcloud2_to_scan(scan_to_pointcloud2(scan, FACTORIES[backend]))
    assert back.stamp_ns == scan.stamp_ns and back.frame_id == scan.frame_id
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    for name in ("rrv", "rcs"):
        a, b = getattr(scan, name), getattr(back, name)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_nan_and_inf_rows_dropped_and_counted(backend):
    xyz = np.arange(30, dtype=np.float32).reshape(10, 3)
    xyz[2, 0] = np.nan
    xyz[5, 2] = np.inf
    v = np.ones(10, np.float32)
    v[7] = np.nan
    msg = make_cloud(FACTORIES[backend], {"x": (xyz[:, 0], 7), "y": (xyz[:, 1], 7), "z": (xyz[:, 2], 7),
                                          "v_r": (v, 7)})
    scan = pointcloud2_to_scan(msg)
    assert len(scan) == 7 and scan.dropped_invalid == 3
    np.testing.assert_array_equal(scan.xyz, xyz[[0, 1, 3, 4, 6, 8, 9]])


def test_missing_features_are_none_not_zeros():
    xyz = np.ones((4, 3), np.float32)
    scan = pointcloud2_to_scan(make_cloud(RosbagsFactory(), {"x": (xyz[:, 0], 7), "y": (xyz[:, 1], 7),
                                                             "z": (xyz[:, 2], 7)}))
    assert scan.rrv is None and scan.rcs is None


@pytest.mark.parametrize("vel_name,rcs_name", [("v_r", "rcs"), ("Doppler", "Power"), ("radial_velocity", "snr"),
                                               ("vel", "RCS")])
def test_alias_lists(vel_name, rcs_name):
    xyz = np.ones((3, 3), np.float32)
    cols = {"x": (xyz[:, 0], 7), "y": (xyz[:, 1], 7), "z": (xyz[:, 2], 7),
            vel_name: (np.array([1, 2, 3.0]), 7), rcs_name: (np.array([4, 5, 6.0]), 7)}
    scan = pointcloud2_to_scan(make_cloud(RosbagsFactory(), cols))
    np.testing.assert_array_equal(scan.rrv, [1, 2, 3])
    np.testing.assert_array_equal(scan.rcs, [4, 5, 6])


def test_explicit_field_names_win_over_aliases():
    xyz = np.ones((2, 3), np.float32)
    cols = {"px": (xyz[:, 0], 7), "py": (xyz[:, 1], 7), "pz": (xyz[:, 2], 7), "v_r": (np.array([1, 1.0]), 7),
            "vel_comp": (np.array([9, 9.0]), 7)}
    scan = pointcloud2_to_scan(make_cloud(RosbagsFactory(), cols),
                               FieldConfig(x="px", y="py", z="pz", velocity="vel_comp"))
    np.testing.assert_array_equal(scan.rrv, [9, 9])


def _fields(msg):
    return list(msg.fields)


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_malformed_clouds_raise_adapter_error(backend):
    f = FACTORIES[backend]
    xyz = np.ones((4, 3), np.float32)
    good = {"x": (xyz[:, 0], 7), "y": (xyz[:, 1], 7), "z": (xyz[:, 2], 7)}
    with pytest.raises(AdapterError, match="data has .* bytes"):
        pointcloud2_to_scan(make_cloud(f, good, data_cut=3))
    with pytest.raises(AdapterError, match="lacks coordinate field"):
        pointcloud2_to_scan(make_cloud(f, {"x": good["x"], "y": good["y"]}))
    msg = make_cloud(f, good)
    msg.point_step = 8
    with pytest.raises(AdapterError, match="point_step 8 is smaller than field 'z'"):
        pointcloud2_to_scan(msg)
    msg = make_cloud(f, good)
    msg.fields[1].datatype = 42
    with pytest.raises(AdapterError, match="unknown datatype 42"):
        pointcloud2_to_scan(msg)
    msg = make_cloud(f, good)
    msg.fields[2].name = "x"
    with pytest.raises(AdapterError, match="duplicate field name 'x'"):
        pointcloud2_to_scan(msg)


def test_real_vod_frames_with_seven_fields(vod_example):
    """VoD radar .bin: x, y, z, RCS, v_r, v_r_compensated, time (float32)."""
    files = sorted((vod_example / "radar" / "training" / "velodyne").glob("*.bin"))
    assert len(files) == 3
    names = ["x", "y", "z", "RCS", "v_r", "v_r_compensated", "time"]
    for path in files:
        raw = np.fromfile(path, dtype=np.float32).reshape(-1, 7)
        for factory in FACTORIES.values():
            msg = make_cloud(factory, {n: (raw[:, i], 7) for i, n in enumerate(names)})
            scan = pointcloud2_to_scan(msg)
            assert len(scan) == len(raw) and len(scan) in (322, 352, 242)
            np.testing.assert_array_equal(scan.xyz, raw[:, :3])
            np.testing.assert_array_equal(scan.rrv, raw[:, 4])  # v_r, not the compensated one
            np.testing.assert_array_equal(scan.rcs, raw[:, 3])
