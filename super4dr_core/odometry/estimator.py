"""RadarOdometry: the one object the node and the offline CLI call, scan by scan."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from super4dr_core.geometry import (
    adjoint,
    invert,
    make_pose,
    orthonormalized,
    planar_part,
    rotation_angle_rad,
    se3_exp,
    se3_log,
    transform_points,
    with_yaw_of,
)
from super4dr_core.odometry.config import OdometryConfig
from super4dr_core.odometry.doppler import EgoVelocity, dynamic_mask, estimate_ego_velocity, is_planar
from super4dr_core.odometry.geometric import (
    AdaptiveThreshold,
    LocalMap,
    PointBudget,
    preprocess_mask,
    register_points,
)
from super4dr_core.types import RadarScan

VELOCITY_BASELINE_S = 0.05  # the motion model's velocity is measured over at least this long (one radar: one scan)


def baseline_index(stamps_ns: list[int], stamp_ns: int, window_s: float) -> int:
    """The index of the newest of `stamps_ns` at least `window_s` before `stamp_ns` (0 when none is)."""
    j = len(stamps_ns) - 1
    while j > 0 and stamp_ns - stamps_ns[j] < window_s * 1e9:
        j -= 1
    return j


def base_velocity(v_sensor: np.ndarray, cov_sensor: np.ndarray, T_base_sensor: np.ndarray, omega_base: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A mounted sensor's velocity (its frame) as the base's, in the base frame, and its covariance:
    v_b = R v_s - w x t, for the mount (R, t) and the base's rotation rate w."""
    R, t = T_base_sensor[:3, :3], T_base_sensor[:3, 3]
    return R @ v_sensor - np.cross(omega_base, t), R @ cov_sensor @ R.T


def covariance_floor() -> np.ndarray:
    """The covariance of the first pose, the origin of odom by definition: (1 mm)^2 and (1 mrad)^2, so that every
    published covariance is positive definite (an all-zero one reads as a perfect pose to a filter)."""
    return np.eye(6) * 1e-6


Status = Literal["initialized", "registered", "motion_model", "skipped", "reset", "learned"]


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
    # pose covariance (6, 6): a left perturbation (t, rotation vector) of T_odom_radar in odom, positive definite
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    # twist covariance (6, 6) of the step's velocity in the radar frame (per s^2); None for the first scan
    twist_covariance: np.ndarray | None = None
    time_reset: bool = False


@dataclass
class _SensorState:
    """What each radar keeps of its own (several on one platform: each registers against its own past scans,
    whose scatterers it sees again; another sensor's view of the same objects differs)."""

    local_map: LocalMap
    threshold: AdaptiveThreshold
    budget: PointBudget
    rejections: int = 0  # Doppler velocities rejected in a row
    doppler: tuple[int, np.ndarray] | None = None  # (stamp, velocity) of the last accepted one, its frame


class RadarOdometry:
    """Radar odometry; `estimate(scan)` reports the scan's step (its T_odom_radar, the odom frame being the first
    scan's radar frame), `register_scan(scan)` returns just the pose.

    Sparse or empty scans are skipped and the constant-velocity model carries the pose; a scan older than the last
    one (a looped bag) resets the odometry (the step's `time_reset`). `last_step` keeps the last report.
    """

    def __init__(self, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.learned = None
        if self.config.uses_model:
            from super4dr_core.odometry.learned import LearnedMotion  # deferred: the network (torch)

            self.learned = LearnedMotion(self.config.model)
        self.reset()

    def reset(self) -> None:
        self._sensors: dict[int, _SensorState] = {}
        self._use_sensor(0)
        self.net_budget = PointBudget(self.config.preprocess.max_points)  # the network's input: its own ladder
        self.poses: list[np.ndarray] = []
        self.stamps_ns: list[int] = []
        self.covariance = covariance_floor()
        self._velocity_twist = np.zeros(6)  # per second, (t, rotvec) of T_prev_curr
        self.last_step: OdometryStep | None = None
        if self.learned is not None:
            self.learned.reset()

    def _use_sensor(self, sensor: int) -> None:
        """Make `sensor`'s state the current one."""
        if sensor not in self._sensors:
            cfg = self.config
            self._sensors[sensor] = _SensorState(LocalMap(cfg.registration.local_map_scans,
                                                          cfg.registration.local_map_points),
                                                 AdaptiveThreshold(cfg.registration),
                                                 PointBudget(cfg.preprocess.max_points))
        self._sensor = self._sensors[sensor]

    @property
    def local_map(self) -> LocalMap:
        """The current radar's local map (the one radar's, or the scan being registered's)."""
        return self._sensor.local_map

    @property
    def threshold(self) -> AdaptiveThreshold:
        return self._sensor.threshold

    @property
    def budget(self) -> PointBudget:
        return self._sensor.budget

    @property
    def last_pose(self) -> np.ndarray:
        return self.poses[-1] if self.poses else np.eye(4)

    def _predict(self, stamp_ns: int) -> tuple[np.ndarray, float]:
        dt = (stamp_ns - self.stamps_ns[-1]) * 1e-9 if self.stamps_ns else 0.0
        return se3_exp(self._velocity_twist * dt), dt

    def _commit(self, step: OdometryStep, dt: float, cov_step: np.ndarray) -> OdometryStep:
        """Append the step's pose; the pose covariance grows by the step's uncertainty `cov_step` (in the new
        radar frame: the registration fused with the motion prior, the motion model, the network), transported
        to odom by the adjoint of the new pose."""
        step.T_odom_radar = orthonormalized(step.T_odom_radar)
        if not self.poses:
            self.covariance = covariance_floor()
        else:
            Ad = adjoint(step.T_odom_radar)
            self.covariance = self.covariance + Ad @ cov_step @ Ad.T
            if dt > 0:  # the step's uncertainty over its duration: the twist's, in the radar frame
                step.twist_covariance = cov_step / (dt * dt)
        step.covariance = self.covariance.copy()
        if self.poses and dt > 0:
            # over at least VELOCITY_BASELINE_S: several radars interleave their scans a few ms apart, and the
            # error of a registered pose divided by such a dt made the constant-velocity guess diverge
            j = baseline_index(self.stamps_ns, step.stamp_ns, VELOCITY_BASELINE_S)
            span = (step.stamp_ns - self.stamps_ns[j]) * 1e-9
            if span > 0:
                self._velocity_twist = se3_log(invert(self.poses[j]) @ step.T_odom_radar) / span
        self.poses.append(step.T_odom_radar)
        self.stamps_ns.append(step.stamp_ns)
        self.last_step = step
        return step

    def _fuse_motion_prior(self, T_pred: np.ndarray, T_reg: np.ndarray, cov_odom: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Fuse the registered pose with the constant-velocity guess by covariance, in the platform frame.

        The registration covariance is of a left perturbation in odom; Ad(T^-1) takes it to the platform frame,
        where the prior is diagonal. Returns T_pred exp(K eps), eps = log(T_pred^-1 T_reg), K = P (P + C)^-1,
        and the fused covariance (I - K) P of the step, in the platform frame.
        """
        Ad = adjoint(invert(T_reg))
        cov = Ad @ cov_odom @ Ad.T
        std = self.config.registration.motion_prior_std
        if not std:
            return T_reg, cov
        prior = self._step_covariance(std, 1.0)
        eps = se3_log(invert(T_pred) @ T_reg)
        K = prior @ np.linalg.inv(prior + cov + 1e-12 * np.eye(6))
        fused = (np.eye(6) - K) @ prior
        return T_pred @ se3_exp(K @ eps), 0.5 * (fused + fused.T)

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

    def _checked_velocity(self, ego: EgoVelocity, xyz: np.ndarray, rrv: np.ndarray, stamp_ns: int
                          ) -> tuple[EgoVelocity, bool]:
        """Guard against a large mover outvoting the static scene: a velocity that jumps away from the last
        accepted one faster than a platform accelerates is re-estimated from the points that agree with the
        last one; without such a solution it is rejected (trusted again after max_rejections in a row).
        Returns the velocity and whether the guard rejected it."""
        cfg = self.config.doppler
        if not ego.valid or self._sensor.doppler is None:
            return self._accept(ego, stamp_ns), False
        dt = max((stamp_ns - self._sensor.doppler[0]) * 1e-9, 0.0)
        limit = cfg.max_acceleration_mps2 * dt + 1.0
        jump = float(np.linalg.norm(ego.velocity_mps - self._sensor.doppler[1]))
        if jump <= limit or self._sensor.rejections >= cfg.max_rejections:
            return self._accept(ego, stamp_ns), False
        agree = ~dynamic_mask(xyz, rrv, self._sensor.doppler[1], limit)
        if np.count_nonzero(agree) >= cfg.min_inliers:
            guided = estimate_ego_velocity(xyz[agree], rrv[agree], cfg)
            if guided.valid and np.linalg.norm(guided.velocity_mps - self._sensor.doppler[1]) <= limit:
                inliers = np.zeros(len(xyz), dtype=bool)
                inliers[np.flatnonzero(agree)[guided.inliers]] = True
                return self._accept(replace(guided, inliers=inliers), stamp_ns), False
        self._sensor.rejections += 1
        return replace(ego, valid=False, reason=f"velocity jumped by {jump:.1f} m/s from the last accepted"), True

    def _accept(self, ego: EgoVelocity, stamp_ns: int) -> EgoVelocity:
        if ego.valid:
            self._sensor.rejections = 0
            self._sensor.doppler = (stamp_ns, ego.velocity_mps.copy())
        return ego

    @staticmethod
    def _step_covariance(std: tuple[float, ...], scale: float) -> np.ndarray:
        """Diagonal covariance of x y z (m) roll pitch yaw (deg) standard deviations times `scale`."""
        return np.diag(np.square(np.concatenate([std[:3], np.radians(std[3:])]) * scale))

    def _motion_model_covariance(self, dt: float) -> np.ndarray:
        """A step carried by the motion model: its velocity uncertainty over dt (at least one nominal scan)."""
        return self._step_covariance(self.config.registration.motion_model_std, max(dt, 0.1))

    def _velocity_in_base(self, ego: EgoVelocity, T_base_sensor: np.ndarray) -> EgoVelocity:
        """A mounted sensor's velocity as the base's (`base_velocity`), w the motion model's rotation rate."""
        v, cov = base_velocity(ego.velocity_mps, ego.covariance, T_base_sensor, self._velocity_twist[3:])
        return replace(ego, velocity_mps=v, covariance=cov)

    def register_scan(self, scan: RadarScan, T_base_sensor: np.ndarray | None = None, sensor: int = 0
                      ) -> np.ndarray:
        """T_odom_radar (4, 4) at `scan.stamp_ns` (`estimate`'s pose)."""
        return self.estimate(scan, T_base_sensor, sensor).T_odom_radar

    def estimate(self, scan: RadarScan, T_base_sensor: np.ndarray | None = None, sensor: int = 0) -> OdometryStep:
        """Register one scan: what happened to it, with its T_odom_radar (4, 4) at `scan.stamp_ns`.

        Several radars: `T_base_sensor` is the mount of the radar that took the scan (`sensor`, its key); its
        filters and Doppler velocity work in its frame, the registration in the base frame, and the result is
        T_odom_base (odom: the first base frame)."""
        cfg = self.config
        time_reset = bool(self.stamps_ns) and scan.stamp_ns < self.stamps_ns[-1]
        if time_reset:
            self.reset()
        self._use_sensor(sensor)
        keep = preprocess_mask(scan.xyz, cfg.preprocess)
        xyz = scan.xyz[keep].astype(np.float64)
        ego = reference = None
        delta_pred, dt = self._predict(scan.stamp_ns)
        if cfg.doppler.enabled and scan.rrv is not None and len(xyz) >= 3:
            rrv = scan.rrv[keep]
            ego, rejected = self._checked_velocity(estimate_ego_velocity(xyz, rrv, cfg.doppler), xyz, rrv,
                                                   scan.stamp_ns)
            # movers dropped by this velocity, or by the last accepted one when the guard rejected this one
            reference = ego.velocity_mps if ego.valid else self._sensor.doppler[1] if rejected else None
            if reference is not None:
                xyz = xyz[~dynamic_mask(xyz, rrv, reference, cfg.doppler.dynamic_threshold_mps)]
            if ego.valid and float(np.linalg.norm(ego.velocity_mps)) < cfg.doppler.rest_speed_mps:
                # at rest (a zero-velocity update): no rotation guess; turning in place about the radar is the
                # one motion Doppler cannot see, and the registration still finds it
                delta_pred[:3, :3] = np.eye(3)
        if T_base_sensor is not None:  # from here on the base frame
            xyz = transform_points(T_base_sensor, xyz)
            if ego is not None and ego.valid:
                ego = self._velocity_in_base(ego, T_base_sensor)
        xyz = xyz[self.budget(xyz)]
        if self.learned is not None:  # the network's step from the constant-velocity guess replaces it
            # dense scans are thinned for it like the registration's input (its DBSCAN took 37 ms on 5,000
            # points; the network samples 256 of them anyway); scans within the budget pass unchanged
            net_scan = scan.select(self.net_budget(scan.xyz))
            # its Doppler features against the guarded velocity (a large mover can outvote one scan's RANSAC)
            delta_pred = self.learned.step(net_scan, delta_pred if self.poses else None,  # identity for the first
                                           velocity_mps=reference)
        if ego is not None and ego.valid and dt > 0:
            delta_pred[:3, 3] = ego.velocity_mps * dt
        T_pred = self.last_pose @ delta_pred
        base = dict(stamp_ns=scan.stamp_ns, ego_velocity=ego, time_reset=time_reset)
        if self.learned is not None and not cfg.model.refine:
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="learned", points_radar=xyz, **base), dt,
                                cov_step=self._step_covariance(cfg.model.step_std, 1.0))

        if len(xyz) < cfg.preprocess.min_points:
            msg = f"{len(xyz)} usable points < {cfg.preprocess.min_points}: skipped, pose from the motion model"
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="skipped", message=msg, **base), dt,
                                cov_step=self._motion_model_covariance(dt))
        if not self.poses or len(self.local_map) == 0:
            self.local_map.add(transform_points(T_pred, xyz))
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="initialized", points_radar=xyz, **base),
                                dt, cov_step=self._motion_model_covariance(dt))

        reg_cfg = cfg.registration
        T_guess = T_pred  # where the registration starts, and the mean of its motion prior
        if self.learned is None and reg_cfg.level_guess and not reg_cfg.planar:  # its turn about z only
            step = invert(self.last_pose) @ T_pred
            T_guess = self.last_pose @ make_pose(planar_part(step)[:3, :3], step[:3, 3])
        planar = is_planar(xyz)
        threshold = self.threshold.value(planar=planar, spacing_m=self.budget.voxel_m)
        result = register_points(
            xyz, self.local_map, T_guess, threshold,
            max_iterations=reg_cfg.max_iterations, convergence_m=reg_cfg.convergence_m,
            min_correspondences=reg_cfg.min_correspondences,
        )
        deviation_deg = float(np.degrees(rotation_angle_rad(invert(T_guess)[:3, :3] @ result.T[:3, :3])))
        if not result.ok or deviation_deg > reg_cfg.max_rotation_deviation_deg:
            why = (f"{result.correspondences} correspondences" if not result.ok
                   else f"rotated {deviation_deg:.0f} deg from the guess")
            msg = f"registration failed ({why}): pose from the motion model"
            return self._commit(OdometryStep(T_odom_radar=T_pred, status="motion_model", message=msg,
                                             correspondences=result.correspondences, **base), dt,
                                cov_step=self._motion_model_covariance(dt))
        T, cov_step = self._fuse_motion_prior(T_guess, result.T, result.covariance)
        if self.learned is not None and cfg.model.rotation == "network":
            model = cfg.model
            if model.tilt == "network" and model.yaw == "network":  # the registration's translation only
                T[:3, :3] = T_pred[:3, :3]
            elif model.tilt != model.yaw:  # the step's yaw from one, its roll and pitch from the other
                R_last = self.last_pose[:3, :3]
                net, reg = R_last.T @ T_pred[:3, :3], R_last.T @ T[:3, :3]
                tilt, yaw = (reg, net) if model.tilt == "registration" else (net, reg)
                T[:3, :3] = R_last @ with_yaw_of(tilt, yaw)
            if model.tilt == "network":  # the step's height (its z) is the network's too, as its roll and pitch
                step = invert(self.last_pose) @ T
                step[2, 3] = delta_pred[2, 3]  # T_pred's step
                T = self.last_pose @ step
        if reg_cfg.planar:
            T = self.last_pose @ planar_part(invert(self.last_pose) @ T)
        message = ""
        if ego is not None and ego.valid and dt > 0:
            T, message = self._fuse_doppler(T, result.covariance[:3, :3], ego, dt)
        self.threshold.update(invert(T_guess) @ T, float(np.median(np.linalg.norm(xyz, axis=1))))
        # the next scan's grid is built in the background, for the threshold this scan's update leads to
        self.local_map.add(transform_points(T, xyz),
                           radius_hint_m=self.threshold.value(planar=planar, spacing_m=self.budget.voxel_m))
        return self._commit(OdometryStep(T_odom_radar=T, status="registered", message=message,
                                         correspondences=result.correspondences, points_radar=xyz, **base), dt,
                            cov_step=cov_step)
