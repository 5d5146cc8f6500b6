"""Teacher poses for training: the geometric odometry over a whole training sequence (no labels).

Training is offline, so the teacher need not be causal: `smoothing: forward_backward` registers the sequence in
both directions and averages each step of the two runs (each run's drift is its own; their mean step is more
accurate than either, measured on the VoD bags). `planar: true` keeps each step's yaw (about the radar's z) and
its x, y translation: the planar student's own motion model, without the registration's roll / pitch noise (on
the five VoD bags that noise is most of the geometric odometry's rotation error).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from super4dr_core.errors import ConfigError
from super4dr_core.geometry import planar_part
from super4dr_core.odometry.config import OdometryConfig
from super4dr_core.odometry.estimator import RadarOdometry
from super4dr_core.types import RadarScan

__all__ = ["TeacherConfig", "teacher_poses"]

SMOOTHING = ("none", "forward_backward")


@dataclass
class TeacherConfig:
    """How the training sequences' teacher poses are made from the geometric odometry (T_odom_radar per scan)."""

    smoothing: str = "none"  # or "forward_backward": both directions, steps averaged (non-causal)
    planar: bool = False  # steps reduced to yaw and x, y in the radar frame

    def validate(self) -> None:
        if self.smoothing not in SMOOTHING:
            raise ConfigError(f"teacher.smoothing must be one of {SMOOTHING}, not {self.smoothing!r}")


def _run(scans: Sequence[RadarScan], config: OdometryConfig | None) -> np.ndarray:
    odometry = RadarOdometry(config)
    return np.stack([odometry.register_scan(s) for s in scans])


def _steps(poses: np.ndarray) -> np.ndarray:
    return np.einsum("kij,kjl->kil", np.linalg.inv(poses[:-1]), poses[1:])


def _compose(first: np.ndarray, steps: np.ndarray) -> np.ndarray:
    out = [first]
    for step in steps:
        out.append(out[-1] @ step)
    return np.stack(out)


def _mean_steps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per step, the mean rotation (the geodesic midpoint, which for two rotations is also their chordal mean) and
    the mean translation of two step lists (K, 4, 4)."""
    ra, rb = Rotation.from_matrix(a[:, :3, :3]), Rotation.from_matrix(b[:, :3, :3])
    out = np.repeat(np.eye(4)[None], len(a), axis=0)
    out[:, :3, :3] = (ra * Rotation.from_rotvec(0.5 * (ra.inv() * rb).as_rotvec())).as_matrix()
    out[:, :3, 3] = 0.5 * (a[:, :3, 3] + b[:, :3, 3])
    return out


def teacher_poses(scans: Sequence[RadarScan], config: TeacherConfig | None = None,
                  odometry: OdometryConfig | None = None) -> np.ndarray:
    """T_odom_radar (K, 4, 4) of every scan (in time order) from the geometric odometry, per `config`; the
    backward run sees the scans in reverse with mirrored stamps and negated radial velocities (time runs backwards
    for it: its motion model and its Doppler velocity)."""
    config = config or TeacherConfig()
    config.validate()
    if not scans:
        return np.zeros((0, 4, 4))
    forward = _run(scans, odometry)
    if len(scans) < 2 or (config.smoothing == "none" and not config.planar):
        return forward
    steps = _steps(forward)
    if config.smoothing == "forward_backward":
        t0, t1 = scans[0].stamp_ns, scans[-1].stamp_ns
        mirrored = [replace(s, stamp_ns=int(t0 + t1 - s.stamp_ns), rrv=None if s.rrv is None else -s.rrv)
                    for s in reversed(scans)]
        backward = _run(mirrored, odometry)[::-1]  # back in time order: T_odom'_radar, another odom frame
        steps = _mean_steps(steps, _steps(backward))
    if config.planar:
        steps = planar_part(steps)
    return _compose(forward[0], steps)

