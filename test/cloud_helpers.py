"""Build PointCloud2 messages with arbitrary layouts (datatype, byte order, padding, organized) for tests."""

from __future__ import annotations

import numpy as np

from msg_adapters.pointcloud import POINTFIELD_DTYPES


def make_cloud(factory, columns: dict[str, tuple[np.ndarray, int]], *, big_endian: bool = False, pad: int = 0,
               height: int = 1, row_pad: int = 0, stamp_ns: int = 1_500_000_000_123, frame_id: str = "radar",
               data_cut: int = 0):
    """columns: name -> (values (N,), PointField datatype). N must be divisible by height."""
    order = ">" if big_endian else "<"
    names, formats, offsets, off = [], [], [], 0
    for name, (_, dt) in columns.items():
        kind = np.dtype(order + POINTFIELD_DTYPES[dt])
        names.append(name)
        formats.append(kind)
        offsets.append(off)
        off += kind.itemsize
    point_step = off + pad
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    n = len(next(iter(columns.values()))[0])
    arr = np.zeros(n, dtype=dtype)
    for name, (values, _) in columns.items():
        arr[name] = values
    width = n // height
    row_step = width * point_step + row_pad
    rows = np.zeros((height, row_step), dtype=np.uint8)
    rows[:, : width * point_step] = arr.view(np.uint8).reshape(height, width * point_step)
    data = rows.reshape(-1)
    if data_cut:
        data = data[:-data_cut]
    fields = [factory.make("sensor_msgs/msg/PointField", name=nm, offset=o, datatype=columns[nm][1], count=1)
              for nm, o in zip(names, offsets)]
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = factory.make("std_msgs/msg/Header", stamp=factory.make("builtin_interfaces/msg/Time", sec=sec,
                                                                     nanosec=nsec), frame_id=frame_id)
    return factory.make("sensor_msgs/msg/PointCloud2", header=header, height=height, width=width, fields=fields,
                        is_bigendian=big_endian, point_step=point_step, row_step=row_step,
                        data=factory.uint8_array(data), is_dense=False)
