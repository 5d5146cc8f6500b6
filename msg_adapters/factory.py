"""Message factories: build rclpy or rosbags message objects from the same builder code."""

from __future__ import annotations

import array
import importlib
from typing import Any, Protocol

import numpy as np


class MessageFactory(Protocol):
    """Creates messages by ROS type name ('sensor_msgs/msg/PointCloud2') with every field given."""

    def make(self, type_name: str, **fields: Any) -> Any: ...

    def uint8_array(self, data: np.ndarray) -> Any: ...


class RclpyFactory:
    """rclpy message classes (imported lazily from `<pkg>.msg`)."""

    def __init__(self) -> None:
        self._classes: dict[str, type] = {}

    def make(self, type_name: str, **fields: Any) -> Any:
        cls = self._classes.get(type_name)
        if cls is None:
            pkg, kind, name = type_name.split("/")
            cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
            self._classes[type_name] = cls
        return cls(**fields)

    def uint8_array(self, data: np.ndarray) -> Any:
        # array('B') is what rclpy stores: its setter takes it as is (1.6 ms for a 2.4 MB cloud; bytes are
        # converted, 7.5 ms; a numpy array would be iterated element by element)
        out = array.array("B")
        out.frombytes(np.ascontiguousarray(data, dtype=np.uint8).tobytes())
        return out


class RosbagsFactory:
    """rosbags message dataclasses of a typestore (default: ROS 2 Jazzy)."""

    def __init__(self, typestore: Any = None) -> None:
        if typestore is None:
            from rosbags.typesys import Stores, get_typestore

            typestore = get_typestore(Stores.ROS2_JAZZY)
        self.typestore = typestore

    def make(self, type_name: str, **fields: Any) -> Any:
        return self.typestore.types[type_name](**fields)

    def uint8_array(self, data: np.ndarray) -> Any:
        return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)


_DEFAULT: RclpyFactory | None = None


def default_factory() -> RclpyFactory:
    """The process-wide rclpy factory."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = RclpyFactory()
    return _DEFAULT


def as_uint8(data: Any) -> np.ndarray:
    """A uint8 view of a message byte field (bytes, array('B'), numpy array or list)."""
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1) if data.dtype != np.uint8 else data.reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)
