"""Frame names and sensor extrinsics (REP 103 / 105): the configs that the odometry, the map optimizer and both
nodes share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from super4dr_core.errors import ConfigError
from super4dr_core.geometry import pose_from_xyz_quat


@dataclass
class FramesConfig:
    odom: str = "odom"  # the odometry frame (REP 105): the first scan's base frame
    base: str = "base_link"  # the platform frame the published pose is of


MAX_RADARS = 8
IDENTITY_POSE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
# the extrinsics a radar can be mounted at: the one radar's, and those of several (base_radar_1 .. _8)
RADAR_EXTRINSICS = ("base_radar", *(f"base_radar_{k}" for k in range(1, MAX_RADARS + 1)))


def radar_extrinsic_names(count: int, names: list[str] | tuple[str, ...] = ()) -> list[str]:
    """The extrinsic of each of `count` radars: `names`, or base_radar_1 .. base_radar_<count>. ConfigError for
    more than MAX_RADARS, a count that differs from the names' or a name that is not a radar extrinsic."""
    if count > MAX_RADARS:
        raise ConfigError(f"at most {MAX_RADARS} radars, got {count}")
    if names and len(names) != count:
        raise ConfigError(f"one extrinsic name per radar topic ({count}), got {list(names)}")
    unknown = sorted(set(names) - set(RADAR_EXTRINSICS))
    if unknown:
        raise ConfigError(f"unknown radar extrinsic(s) {unknown}; known: {list(RADAR_EXTRINSICS)}")
    return list(names) or list(RADAR_EXTRINSICS[1:count + 1])


@dataclass
class ExtrinsicsConfig:
    """Sensor extrinsics as x, y, z, qx, qy, qz, qw: T_base_radar, and T_radar_camera (optical camera frame;
    read by the map optimizer). Several radars (`input.topics`): the k-th topic's radar is at `base_radar_k`
    (k = 1 .. 8), the layout of a recording's extrinsics.yaml (e.g. RadarScenes')."""

    base_radar: tuple[float, ...] = IDENTITY_POSE  # T_base_radar: x y z qx qy qz qw
    radar_camera: tuple[float, ...] = IDENTITY_POSE  # T_radar_camera (optical frame)
    base_radar_1: tuple[float, ...] = IDENTITY_POSE  # T_base_radar of the 1st of several radars (input.topics)
    base_radar_2: tuple[float, ...] = IDENTITY_POSE  # ... of the 2nd
    base_radar_3: tuple[float, ...] = IDENTITY_POSE  # ... of the 3rd
    base_radar_4: tuple[float, ...] = IDENTITY_POSE  # ... of the 4th
    base_radar_5: tuple[float, ...] = IDENTITY_POSE  # ... of the 5th
    base_radar_6: tuple[float, ...] = IDENTITY_POSE  # ... of the 6th
    base_radar_7: tuple[float, ...] = IDENTITY_POSE  # ... of the 7th
    base_radar_8: tuple[float, ...] = IDENTITY_POSE  # ... of the 8th

    def validate(self) -> None:
        for name in ("radar_camera", *RADAR_EXTRINSICS):
            v = getattr(self, name)
            if len(v) != 7:
                raise ConfigError(f"extrinsics.{name} needs 7 values (x y z qx qy qz qw), got {v}")
            if np.linalg.norm(v[3:]) < 1e-9:
                raise ConfigError(f"extrinsics.{name} has a zero quaternion")

    @staticmethod
    def _pose(v: tuple[float, ...]) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64)
        return pose_from_xyz_quat(a[:3], a[3:])

    def T_base_radar(self) -> np.ndarray:
        return self._pose(self.base_radar)

    def pose(self, name: str) -> np.ndarray:
        """The extrinsic `name` (e.g. "base_radar_2") as a 4x4 matrix."""
        if name not in self.__dataclass_fields__:
            raise ConfigError(f"no extrinsic '{name}'; known: {sorted(self.__dataclass_fields__)}")
        return self._pose(getattr(self, name))

    def T_radar_camera(self) -> np.ndarray:
        return self._pose(self.radar_camera)
