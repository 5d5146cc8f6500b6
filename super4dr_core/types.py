"""Core data types shared by odometry, mapping and the adapters."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from super4dr_core.errors import Super4DRError


@dataclass
class RadarScan:
    """One 4D radar scan in its sensor frame.

    xyz: (N, 3) float32 points in metres; rrv: (N,) float32 radial velocity in m/s (positive = moving away) or
    None when the sensor gives none; rcs: (N,) float32 radar cross section (or power/SNR) or None.
    dropped_invalid counts rows removed by the decoder (NaN/inf coordinates).
    """

    stamp_ns: int
    frame_id: str
    xyz: np.ndarray
    rrv: np.ndarray | None = None
    rcs: np.ndarray | None = None
    dropped_invalid: int = 0

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32).reshape(-1, 3) if np.size(self.xyz) else \
            np.zeros((0, 3), np.float32)
        n = self.xyz.shape[0]
        for name in ("rrv", "rcs"):
            value = getattr(self, name)
            if value is None:
                continue
            value = np.ascontiguousarray(value, dtype=np.float32).reshape(-1)
            if value.shape[0] != n:
                raise Super4DRError(f"RadarScan.{name} has {value.shape[0]} values for {n} points")
            setattr(self, name, value)
        self.stamp_ns = int(self.stamp_ns)

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns * 1e-9

    def select(self, mask: np.ndarray) -> RadarScan:
        """A new scan with the rows where `mask` (bool (N,) or index array) holds."""
        return RadarScan(
            stamp_ns=self.stamp_ns,
            frame_id=self.frame_id,
            xyz=self.xyz[mask],
            rrv=None if self.rrv is None else self.rrv[mask],
            rcs=None if self.rcs is None else self.rcs[mask],
            dropped_invalid=self.dropped_invalid,
        )


@dataclass
class ImuSamples:
    """An IMU's samples: stamps (N,) in ns, gyro (N, 3) in rad/s and specific force (N, 3) in m/s^2 (at rest it
    points up: +9.81 on an upward axis), both in the IMU frame."""

    stamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        self.gyro = np.asarray(self.gyro, dtype=np.float64).reshape(-1, 3)
        self.accel = np.asarray(self.accel, dtype=np.float64).reshape(-1, 3)
        if not len(self.stamps_ns) == len(self.gyro) == len(self.accel):
            raise Super4DRError(f"ImuSamples: {len(self.stamps_ns)} stamps, {len(self.gyro)} gyro, "
                                f"{len(self.accel)} accelerometer samples")

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


@dataclass
class Trajectory:
    """Stamped poses T_world_body (K, 4, 4) float64 with stamps (K,) in ns."""

    stamps_ns: np.ndarray
    poses: np.ndarray
    frame_id: str = "odom"
    child_frame_id: str = "base_link"
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if self.stamps_ns.shape[0] != self.poses.shape[0]:
            raise Super4DRError(f"Trajectory has {self.stamps_ns.shape[0]} stamps for {self.poses.shape[0]} poses")

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def path_length_m(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())
