"""sensor_msgs/PointCloud2 (and ROS 1 sensor_msgs/PointCloud) <-> RadarScan, in the manner of sensor_msgs_py."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_adapters.factory import MessageFactory, as_uint8, default_factory
from msg_adapters.fields import FieldConfig
from msg_adapters.header import build_header, stamp_to_ns
from super4dr_core.errors import AdapterError
from super4dr_core.types import RadarScan

# sensor_msgs/PointField datatypes -> numpy kinds.
POINTFIELD_DTYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
FLOAT32 = 7


def cloud_dtype(fields: list[Any], point_step: int, big_endian: bool) -> np.dtype:
    """Structured dtype of one point (itemsize = point_step, so padding is skipped)."""
    order = ">" if big_endian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        name = str(f.name)
        if name in names:
            raise AdapterError(f"PointCloud2 has duplicate field name '{name}'")
        kind = POINTFIELD_DTYPES.get(int(f.datatype))
        if kind is None:
            raise AdapterError(f"PointCloud2 field '{name}' has unknown datatype {f.datatype}")
        count = max(int(f.count), 1)
        base = np.dtype(order + kind)
        end = int(f.offset) + base.itemsize * count
        if end > point_step:
            raise AdapterError(
                f"PointCloud2 point_step {point_step} is smaller than field '{name}' (offset {f.offset}, ends at {end})"
            )
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    except ValueError as err:
        raise AdapterError(f"PointCloud2 fields do not fit in point_step {point_step}: {err}") from err


def read_points(msg: Any) -> np.ndarray:
    """Structured array (height*width,) over the cloud's bytes (no copy where possible)."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    dtype = cloud_dtype(list(msg.fields), point_step, bool(msg.is_bigendian))
    n = height * width
    if n == 0:
        return np.zeros(0, dtype=dtype)
    if row_step < width * point_step:
        raise AdapterError(f"PointCloud2 row_step {row_step} is smaller than width*point_step {width * point_step}")
    data = as_uint8(msg.data)
    if data.size < height * row_step:
        raise AdapterError(
            f"PointCloud2 data has {data.size} bytes, expected height*row_step = {height}*{row_step} = {height * row_step}"
        )
    rows = data[: height * row_step].reshape(height, row_step)[:, : width * point_step]
    return np.ascontiguousarray(rows).view(dtype).reshape(-1)


def _column(points: np.ndarray, name: str) -> np.ndarray:
    col = points[name]
    if col.ndim > 1:
        col = col[:, 0]
    return col.astype(np.float32)


def pointcloud2_to_scan(msg: Any, fields: FieldConfig | None = None) -> RadarScan:
    """Decode a PointCloud2 (rclpy or rosbags) into a RadarScan; rows with NaN/inf are dropped and counted."""
    fields = fields or FieldConfig()
    points = read_points(msg)
    names = list(points.dtype.names or ())
    missing = [axis for axis in (fields.x, fields.y, fields.z) if axis not in names]
    if missing:
        raise AdapterError(f"PointCloud2 lacks coordinate field(s) {missing}; it has {names}")
    xyz = np.stack([_column(points, fields.x), _column(points, fields.y), _column(points, fields.z)], axis=1)
    vel_name, rcs_name = fields.resolve(names)
    rrv = _column(points, vel_name) if vel_name else None
    rcs = _column(points, rcs_name) if rcs_name else None
    return _finite_scan(stamp_to_ns(msg.header.stamp), str(msg.header.frame_id), xyz, rrv, rcs)


def pointcloud_to_scan(msg: Any, fields: FieldConfig | None = None) -> RadarScan:
    """Decode a ROS 1 sensor_msgs/PointCloud (points + named channels, e.g. NTU4DRadLM: Doppler, Power)."""
    fields = fields or FieldConfig()
    pts = list(msg.points)
    xyz = np.array([[p.x, p.y, p.z] for p in pts], dtype=np.float32).reshape(-1, 3)
    channels = {str(c.name): np.asarray(c.values, dtype=np.float32) for c in msg.channels}
    for name, values in channels.items():
        if values.shape[0] != len(pts):
            raise AdapterError(f"PointCloud channel '{name}' has {values.shape[0]} values for {len(pts)} points")
    vel_name, rcs_name = fields.resolve(list(channels))
    return _finite_scan(
        stamp_to_ns(msg.header.stamp),
        str(msg.header.frame_id),
        xyz,
        channels[vel_name] if vel_name else None,
        channels[rcs_name] if rcs_name else None,
    )


def _finite_scan(stamp_ns: int, frame_id: str, xyz, rrv, rcs) -> RadarScan:
    ok = np.isfinite(xyz).all(axis=1)
    for feature in (rrv, rcs):
        if feature is not None:
            ok &= np.isfinite(feature)
    dropped = int(ok.size - np.count_nonzero(ok))
    if dropped:
        xyz = xyz[ok]
        rrv = None if rrv is None else rrv[ok]
        rcs = None if rcs is None else rcs[ok]
    return RadarScan(stamp_ns=stamp_ns, frame_id=frame_id, xyz=xyz, rrv=rrv, rcs=rcs, dropped_invalid=dropped)


def _float32_cloud(stamp_ns: int, frame_id: str, columns: dict[str, np.ndarray], factory: MessageFactory) -> Any:
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    table = np.empty((n, len(names)), dtype="<f4")
    for i, name in enumerate(names):
        table[:, i] = columns[name]
    point_fields = [
        factory.make("sensor_msgs/msg/PointField", name=name, offset=4 * i, datatype=FLOAT32, count=1)
        for i, name in enumerate(names)
    ]
    return factory.make(
        "sensor_msgs/msg/PointCloud2",
        header=build_header(stamp_ns, frame_id, factory),
        height=1,
        width=n,
        fields=point_fields,
        is_bigendian=False,
        point_step=4 * len(names),
        row_step=4 * len(names) * n,
        data=factory.uint8_array(table.view(np.uint8)),
        is_dense=True,
    )


def scan_to_pointcloud2(
    scan: RadarScan, factory: MessageFactory | None = None, *, velocity_name: str = "v_r", rcs_name: str = "rcs"
) -> Any:
    """Encode a RadarScan as a float32 PointCloud2 with x, y, z[, v_r][, rcs] (features only where present)."""
    cols = {"x": scan.xyz[:, 0], "y": scan.xyz[:, 1], "z": scan.xyz[:, 2]}
    if scan.rrv is not None:
        cols[velocity_name] = scan.rrv
    if scan.rcs is not None:
        cols[rcs_name] = scan.rcs
    return _float32_cloud(scan.stamp_ns, scan.frame_id, cols, factory or default_factory())


def xyz_to_pointcloud2(
    points: np.ndarray, stamp_ns: int, frame_id: str, factory: MessageFactory | None = None
) -> Any:
    """Encode (N, 3) points (a map, for instance) as a float32 PointCloud2."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]}
    return _float32_cloud(stamp_ns, frame_id, cols, factory or default_factory())


def xyz_rgb_to_pointcloud2(
    points: np.ndarray, colors: np.ndarray, stamp_ns: int, frame_id: str, factory: MessageFactory | None = None
) -> Any:
    """(N, 3) points with (N, 3) colours in [0, 1] as a PointCloud2 with x, y, z and the packed float `rgb` field
    (0x00RRGGBB, what RViz and PCL read)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    c = np.clip(np.round(np.asarray(colors, np.float64).reshape(len(pts), -1)[:, :3] * 255), 0, 255).astype(np.uint32)
    if c.shape[1] == 1:
        c = np.repeat(c, 3, 1)
    packed = ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).astype(np.uint32).view(np.float32)
    cols = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "rgb": packed}
    return _float32_cloud(stamp_ns, frame_id, cols, factory or default_factory())
