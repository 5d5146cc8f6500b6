"""RadarOdometry: the one object the node and the offline CLI call, scan by scan."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from super4dr_core.geometry import invert, orthonormalized, se3_exp, se3_log, transform_points
from super4dr_core.odometry.config import OdometryConfig
from super4dr_core.odometry.doppler import EgoVelocity, dynamic_mask, estimate_ego_velocity
from super4dr_core.odometry.geometric import AdaptiveThreshold, LocalMap, preprocess_mask, register_points
from super4dr_core.types import RadarScan

Status = Literal["initialized", "registered", "motion_model", "skipped", "reset"]


@dataclass
class OdometryStep:
    """What happened to one scan. `points_radar` are the static, filtered points used (radar frame)."""

    stamp_ns: int
    T_odom_radar: np.ndarray
    status: Status
    message: str = ""
    correspondences: int = 0
    points_radar: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ego_velocity: EgoVelocity | None = None
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    time_reset: bool = False


class RadarOdometry:
    """Radar odometry; `register_scan(scan)` returns T_odom_radar, the odom frame being the first scan's radar frame.

    Sparse or empty scans are skipped and the constant-velocity model carries the pose; a scan older than the last
    one (a looped bag) resets the odometry (`last_step.time_reset`).
    """

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.reset()

    def reset(self) -> None:
        self.local_map = LocalMap(self.config.registration.local_map_scans)
        self.threshold = AdaptiveThreshold(self.config.registration)
        self.poses: list[np.ndarray] = []
        self.stamps_ns: list[int] = []
        self.covariance = np.zeros((6, 6))
        self._velocity_twist = np.zeros(6)  # per second, (t, rotvec) of T_prev_curr
        self.last_step: OdometryStep | None = None

    @property
    def last_pose(self) -> np.ndarray:
        return self.poses[-1] if self.poses else np.eye(4)

    def _predict(self, stamp_ns: int) -> tuple[np.ndarray, float]:
        dt = (stamp_ns - self.stamps_ns[-1]) * 1e-9 if self.stamps_ns else 0.0
        return se3_exp(self._velocity_twist * dt), dt

    def _commit(self, step: OdometryStep, dt: float) -> np.ndarray:
        step.T_odom_radar = orthonormalized(step.T_odom_radar)
        if self.poses and dt > 0:
            self._velocity_twist = se3_log(invert(self.poses[-1]) @ step.T_odom_radar) / dt
        self.poses.append(step.T_odom_radar)
        self.stamps_ns.append(step.stamp_ns)
        self.last_step = step
        return step.T_odom_radar

    def _fuse_doppler(self, T: np.ndarray, cov_reg_odom: np.ndarray, ego: EgoVelocity, dt: float
                      ) -> tuple[np.ndarray, str]:
        """Fuse the horizontal translation of the step with the Doppler one (v dt), each weighted by its covariance.

        Only x and y (previous radar frame) are fused: a radar's narrow elevation leaves Doppler v_z weak, and a
        vertical change after registration would tilt the scan against the rotation solved with it (measured on
        the simulated street: fusing x, y halves t_rel, fusing x, y, z makes it worse than no Doppler).
        A registration that disagrees beyond `max_prior_deviation_m` is taken as failed: Doppler alone then.
        """
        last = self.last_pose
        R_prev = last[:3, :3]
        t_reg = R_prev.T @ (T[:3, 3] - last[:3, 3])  # translation of the step, previous radar frame
        t_dop = ego.velocity_mps * dt
        out = T.copy()
        if np.linalg.norm(t_reg[:2] - t_dop[:2]) > self.config.doppler.max_prior_deviation_m:
            out[:3, 3] = last[:3, 3] + R_prev @ t_dop
            return out, "registration disagreed with the Doppler velocity: translation from Doppler"
        cov_reg = (R_prev.T @ cov_reg_odom @ R_prev)[:2, :2]
        cov_dop = ego.covariance[:2, :2] * dt * dt
        info_reg = np.linalg.inv(cov_reg + 1e-9 * np.eye(2))
        info_dop = np.linalg.inv(cov_dop + 1e-9 * np.eye(2))
        t = t_reg.copy()
        t[:2] = np.linalg.solve(info_reg + info_dop, info_reg @ t_reg[:2] + info_dop @ t_dop[:2])
        out[:3, 3] = last[:3, 3] + R_prev @ t
        return out, ""

    def register_scan(self, scan: RadarScan) -> np.ndarray:
        """Estimate T_odom_radar (4, 4) at `scan.stamp_ns`."""
        cfg = self.config
        time_reset = bool(self.stamps_ns) and scan.stamp_ns < self.stamps_ns[-1]
        if time_reset:
            self.reset()
        keep = preprocess_mask(scan.xyz, cfg.preprocess)
        xyz = scan.xyz[keep].astype(np.float64)
        ego = None
        if cfg.doppler.enabled and scan.rrv is not None and len(xyz) >= 3:
            rrv = scan.rrv[keep]
            ego = estimate_ego_velocity(xyz, rrv, cfg.doppler)
            if ego.valid:
                xyz = xyz[~dynamic_mask(xyz, rrv, ego.velocity_mps, cfg.doppler.dynamic_threshold_mps)]
        delta_pred, dt = self._predict(scan.stamp_ns)
        if ego is not None and ego.valid and dt > 0:
            delta_pred[:3, 3] = ego.velocity_mps * dt
        T_pred = self.last_pose @ delta_pred
        base = dict(stamp_ns=scan.stamp_ns, ego_velocity=ego, time_reset=time_reset)

        if len(xyz) < cfg.preprocess.min_points:
            msg = f"{len(xyz)} usable points < {cfg.preprocess.min_points}: skipped, pose from the motion model"
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="skipped", message=msg,
                                             covariance=self.covariance.copy(), **base), dt)
        if not self.poses or len(self.local_map) == 0:
            self.local_map.add(transform_points(T_pred, xyz))
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="initialized", points_radar=xyz,
                                             covariance=self.covariance.copy(), **base), dt)

        reg_cfg = cfg.registration
        result = register_points(
            xyz, self.local_map, T_pred, self.threshold.value(),
            max_iterations=reg_cfg.max_iterations, convergence_m=reg_cfg.convergence_m,
            min_correspondences=reg_cfg.min_correspondences,
        )
        if not result.ok:
            msg = f"registration failed ({result.correspondences} correspondences): pose from the motion model"
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="motion_model", message=msg,
                                             correspondences=result.correspondences,
                                             covariance=self.covariance.copy(), **base), dt)
        T = result.T
        message = ""
        if ego is not None and ego.valid and dt > 0:
            T, message = self._fuse_doppler(T, result.covariance[:3, :3], ego, dt)
        self.threshold.update(invert(T_pred) @ T, float(np.median(np.linalg.norm(xyz, axis=1))))
        self.local_map.add(transform_points(T, xyz))
        self.covariance = self.covariance + result.covariance
        return self._commit(OdometryStep(T_odom_radar=T, status="registered", message=message,
                                         correspondences=result.correspondences, points_radar=xyz,
                                         covariance=self.covariance.copy(), **base), dt)
