"""Recordings: rosbag2 directories, bare .mcap/.db3 files and ROS 1 .bag files, through rosbags."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from msg_adapters.builders import odometry_to_pose
from msg_adapters.header import stamp_to_ns
from msg_adapters.pointcloud import pointcloud2_to_scan, pointcloud_to_scan
from super4dr_core.errors import BagError
from super4dr_core.types import ImuSamples

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POINTCLOUD1 = "sensor_msgs/msg/PointCloud"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
RADAR_TYPES = (POINTCLOUD2, POINTCLOUD1)


@dataclass(frozen=True)
class TopicSummary:
    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagMessage:
    """One deserialized message with its topic, type, receive time (ns) and raw CDR/ROS 1 bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any
    raw: bytes


def _rosbags_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError  # deferred: rosbags
    from rosbags.rosbag1 import ReaderError as Reader1Error  # deferred: rosbags
    from rosbags.rosbag2 import ReaderError as Reader2Error  # deferred: rosbags
    from rosbags.serde import SerdeError  # deferred: rosbags

    return AnyReaderError, Reader1Error, Reader2Error, SerdeError, KeyError, ValueError, EOFError, OSError


class BagReader:
    """Read-only view of one recording; a context manager.

    >>> with BagReader("rec/") as bag:
    ...     for scan in bag.radar_scans("/radar/points"): ...
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"recording not found: {self.path}")
        if self.path.is_file() and self.path.suffix not in (".mcap", ".db3", ".bag"):
            raise BagError(f"unsupported recording format '{self.path.suffix}' ({self.path}): use a rosbag2 "
                           "directory, .mcap, .db3 or a ROS 1 .bag")
        if self.path.is_dir() and not (self.path / "metadata.yaml").exists():
            raise BagError(f"{self.path} is a directory without metadata.yaml, not a rosbag2 recording")
        self._reader: Any = None

    def __enter__(self) -> BagReader:
        from rosbags.highlevel import AnyReader  # deferred: rosbags
        from rosbags.typesys import Stores, get_typestore  # deferred: rosbags

        try:
            self._reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
            self._reader.open()
        except _rosbags_errors() as err:
            self._reader = None
            raise BagError(f"cannot open recording {self.path}: {err}") from err
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def reader(self) -> Any:
        if self._reader is None:
            raise BagError("BagReader is not open: use it as a context manager")
        return self._reader

    @property
    def is_ros1(self) -> bool:
        return not self.reader.is2

    def topics(self) -> list[TopicSummary]:
        """Every topic with its type and message count, sorted by name."""
        return [
            TopicSummary(name, info.msgtype or "?", int(info.msgcount))
            for name, info in sorted(self.reader.topics.items())
        ]

    def topic_type(self, topic: str, *, expected: tuple[str, ...] | None = None) -> str:
        """The type of `topic`; BagError if it is absent or not one of `expected`."""
        info = self.reader.topics.get(topic)
        if info is None:
            have = ", ".join(f"{t.name} ({t.msgtype})" for t in self.topics()) or "none"
            raise BagError(f"topic '{topic}' not in {self.path}; topics: {have}")
        if expected and info.msgtype not in expected:
            raise BagError(f"topic '{topic}' has type {info.msgtype}, expected {' or '.join(expected)}")
        return str(info.msgtype)

    def messages(
        self, topics: list[str] | str | None = None, *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Deserialized messages of `topics` (one name, a list, or all when None) in log-time order."""
        reader = self.reader
        if isinstance(topics, str):
            topics = [topics]
        if topics:
            for t in topics:
                self.topic_type(t)
            conns = [c for c in reader.connections if c.topic in topics]
        else:
            conns = list(reader.connections)
        try:
            for conn, t_ns, raw in reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                yield BagMessage(conn.topic, conn.msgtype, int(t_ns), reader.deserialize(raw, conn.msgtype), raw)
        except _rosbags_errors() as err:
            raise BagError(f"recording {self.path} is damaged or truncated: {err}") from err

    def radar_scans(self, topic: str, fields: Any = None) -> Iterator[Any]:
        """RadarScans of a PointCloud2 (or ROS 1 PointCloud) topic; `fields` is a msg_adapters.FieldConfig."""
        for _, scan in self.radar_scans_of([topic], fields):
            yield scan

    def radar_scans_of(self, topics: list[str], fields: Any = None) -> Iterator[tuple[int, Any]]:
        """(index into `topics`, RadarScan) of several radar topics, in log-time order (several radars). A cloud
        without a header stamp (0, e.g. TI's ti_mmwave_rospkg driver) is stamped with its log (receive) time."""
        decode = {t: pointcloud2_to_scan if self.topic_type(t, expected=RADAR_TYPES) == POINTCLOUD2
                  else pointcloud_to_scan for t in topics}
        index = {t: i for i, t in enumerate(topics)}
        for m in self.messages(list(topics)):
            scan = decode[m.topic](m.msg, fields)
            yield index[m.topic], scan if scan.stamp_ns else replace(scan, stamp_ns=m.log_time_ns)

    def odometry(self, topic: str) -> tuple[list[int], list[Any]]:
        """Stamps (ns) and 4x4 poses of an Odometry topic (e.g. ground truth)."""
        self.topic_type(topic, expected=(ODOMETRY,))
        stamps, poses = [], []
        for m in self.messages([topic]):
            s, T = odometry_to_pose(m.msg)
            stamps.append(s)
            poses.append(T)
        return stamps, poses

    def imu(self, topic: str) -> ImuSamples:
        """An Imu topic's samples, stamped by their headers (the IMU driver's clock, which need not be the log's:
        a re-recorded bag keeps the old stamps)."""
        self.topic_type(topic, expected=(IMU,))
        stamps, gyro, accel = [], [], []
        for m in self.messages([topic]):
            stamps.append(stamp_to_ns(m.msg.header.stamp))
            w, a = m.msg.angular_velocity, m.msg.linear_acceleration
            gyro.append((w.x, w.y, w.z))
            accel.append((a.x, a.y, a.z))
        return ImuSamples(stamps, gyro, accel)

    def count(self, topic: str) -> int:
        self.topic_type(topic)
        return int(self.reader.topics[topic].msgcount)


def ros1_to_ros2(msg: Any, typestore2: Any) -> Any:
    """A ROS 2 message (rosbags dataclass of `typestore2`) from a deserialized ROS 1 one, field by field.

    Fields the ROS 2 type lacks (Header.seq) are dropped; nested messages and lists of them are converted too.
    """
    cls = typestore2.types[msg.__msgtype__]
    values = {}
    for f in dataclasses.fields(cls):
        if f.name == "__msgtype__":
            continue
        v = getattr(msg, f.name)
        if hasattr(v, "__msgtype__"):
            v = ros1_to_ros2(v, typestore2)
        elif isinstance(v, list) and v and hasattr(v[0], "__msgtype__"):
            v = [ros1_to_ros2(x, typestore2) for x in v]
        values[f.name] = v
    return cls(**values)


class BagWriter:
    """Write messages to a rosbag2 (MCAP or sqlite3) or ROS 1 bag; messages are rosbags dataclasses.

    Use `msg_adapters.RosbagsFactory(writer.typestore)` to build them.
    """

    def __init__(self, path: str | Path, *, storage: Literal["mcap", "sqlite3", "ros1"] = "mcap") -> None:
        from rosbags.typesys import Stores, get_typestore  # deferred: rosbags

        self.path = Path(path)
        self.storage = storage
        if self.path.exists():
            raise BagError(f"output recording already exists: {self.path}")
        self.typestore = get_typestore(Stores.ROS1_NOETIC if storage == "ros1" else Stores.ROS2_JAZZY)
        self._writer: Any = None
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        if self.storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1  # deferred: rosbags

            self._writer = Writer1(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin  # deferred: rosbags
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def write(self, topic: str, msg: Any, log_time_ns: int) -> None:
        """Serialize a rosbags message and write it at `log_time_ns`."""
        msgtype = msg.__msgtype__
        if self.storage == "ros1":
            raw = self.typestore.serialize_ros1(msg, msgtype)
        else:
            raw = self.typestore.serialize_cdr(msg, msgtype)
        self.write_raw(topic, msgtype, raw, log_time_ns)

    def write_raw(self, topic: str, msgtype: str, raw: bytes, log_time_ns: int) -> None:
        """Write already serialized bytes (the serialization of this bag's storage)."""
        if self._writer is None:
            raise BagError("BagWriter is not open: use it as a context manager")
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
            self._conns[topic] = conn
        self._writer.write(conn, int(log_time_ns), raw)
