"""std_msgs/Header and builtin_interfaces/Time helpers."""

from __future__ import annotations

from typing import Any

from msg_adapters.factory import MessageFactory


def stamp_to_ns(stamp: Any) -> int:
    """Nanoseconds from a ROS 2 Time (sec, nanosec) or a ROS 1 time (secs, nsecs)."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def build_stamp(stamp_ns: int, factory: MessageFactory) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return factory.make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)


def build_header(stamp_ns: int, frame_id: str, factory: MessageFactory) -> Any:
    return factory.make("std_msgs/msg/Header", stamp=build_stamp(stamp_ns, factory), frame_id=frame_id)
