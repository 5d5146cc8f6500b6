"""Smooth platform motion along a route: speed profile with accelerations, stops and curve limits, yaw from the
route, pitch and roll from the accelerations (vehicle) or from the gait (handheld), evaluated at any time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import minimum_filter1d
from scipy.spatial.transform import Rotation

from super4dr_core.errors import ConfigError
from super4dr_core.sim.world import Polyline

__all__ = ["Motion", "MotionConfig", "SmoothRoute"]


@dataclass
class MotionConfig:
    platform: str = "vehicle"  # vehicle | handheld
    max_speed_mps: float = 12.0  # 0: the scene's own limit
    min_speed_mps: float = 3.0  # lowest cruising target (a stop still goes to 0)
    stop: bool = True  # one full stop in sequences of 20 s or more
    max_accel_mps2: float = 1.5
    max_lateral_accel_mps2: float = 2.0
    speed_change_period_s: float = 6.0
    start_s_m: float = 20.0  # where on the route the platform starts

    def validate(self) -> None:
        if self.platform not in ("vehicle", "handheld"):
            raise ConfigError(f"trajectory.platform must be 'vehicle' or 'handheld', got '{self.platform}'")
        if self.max_speed_mps < 0 or self.min_speed_mps < 0 or self.max_accel_mps2 <= 0:
            raise ConfigError("trajectory speeds must be >= 0 and max_accel_mps2 > 0")


class SmoothRoute:
    """A C2 cubic spline through route vertices, parameterised by arc length."""

    def __init__(self, route: Polyline, step_m: float = 0.25) -> None:
        pts = np.vstack([route.xy, route.xy[:1]]) if route.closed else route.xy
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self.closed = route.closed
        self._spline = CubicSpline(u, pts, bc_type="periodic" if route.closed else "natural")
        fine = np.linspace(0.0, u[-1], max(int(u[-1] / 0.05), 10))
        speed = np.linalg.norm(self._spline(fine, 1), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
        self._u_of_s = (arc, fine)
        self.length = float(arc[-1])
        s = np.arange(0.0, self.length, step_m)
        self._curv_s = s
        self._curv = self.curvature(s)

    def _u(self, s: np.ndarray) -> np.ndarray:
        s = np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)
        return np.interp(s, *self._u_of_s)

    def position(self, s: np.ndarray) -> np.ndarray:
        return self._spline(self._u(np.asarray(s, np.float64)))

    def heading(self, s: np.ndarray) -> np.ndarray:
        d = self._spline(self._u(np.asarray(s, np.float64)), 1)
        return np.arctan2(d[..., 1], d[..., 0])

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, positive = turning left)."""
        u = self._u(np.asarray(s, np.float64))
        d1, d2 = self._spline(u, 1), self._spline(u, 2)
        return (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / np.maximum(np.linalg.norm(d1, axis=-1) ** 3,
                                                                                1e-12)

    def curve_speed_limit(self, a_lat: float, lookahead_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(s grid, speed limit) from the lateral acceleration, taking the tightest curve within lookahead."""
        v = np.sqrt(a_lat / np.maximum(np.abs(self._curv), 1e-6))
        n = max(int(lookahead_m / (self._curv_s[1] - self._curv_s[0])), 1)
        # forward-looking window: the filter centred at i + n/2 covers [i, i + n]
        ahead = minimum_filter1d(v, size=n + 1, origin=-(n // 2), mode="wrap" if self.closed else "nearest")
        return self._curv_s, ahead


class Motion:
    """T_world_base(t) of a platform driving (or walking) along a route; seconds from the sequence start."""

    DT = 1e-3

    def __init__(self, route: Polyline, seconds: float, config: MotionConfig, rng: np.random.Generator,
                 scene_speed_limit_mps: float) -> None:
        config.validate()
        self.config = config
        self.route = SmoothRoute(route)
        self.seconds = float(seconds)
        handheld = config.platform == "handheld"
        vmax = 1.7 if handheld else min(config.max_speed_mps or scene_speed_limit_mps, scene_speed_limit_mps)
        vmin = min(1.0 if handheld else config.min_speed_mps, vmax)
        n_keys = int(seconds / config.speed_change_period_s) + 3
        keys_t = np.arange(n_keys) * config.speed_change_period_s
        keys_v = rng.uniform(vmin, vmax, n_keys)
        keys_v[rng.integers(1, n_keys - 1)] = vmax  # reach the top speed once
        t = np.arange(0.0, seconds + 1.0, self.DT)
        target = np.interp(t, keys_t, keys_v)
        if config.stop and not handheld and seconds >= 20.0:
            t_stop = 0.55 * seconds  # brake from t_stop - 4 s, stand still, drive off at t_stop + 1.5 s
            target[(t > t_stop - 4.0) & (t < t_stop + 1.5)] = 0.0
        s_grid, v_curve = self.route.curve_speed_limit(config.max_lateral_accel_mps2, 40.0)
        s = np.empty_like(t)
        v = np.empty_like(t)
        s[0], v[0] = config.start_s_m, min(keys_v[0], np.interp(config.start_s_m, s_grid, v_curve))
        dv = config.max_accel_mps2 * self.DT
        for k in range(1, t.size):  # accel-limited tracking of min(target, curve limit)
            s_now = s[k - 1] % self.route.length if self.route.closed else s[k - 1]
            goal = min(target[k], np.interp(s_now, s_grid, v_curve))
            v[k] = min(max(goal, v[k - 1] - 2 * dv), v[k - 1] + dv)
            s[k] = s[k - 1] + v[k] * self.DT
        if not self.route.closed and s[-1] > self.route.length:
            raise ConfigError(f"the route ({self.route.length:.0f} m) is too short for {seconds} s")
        self._t, self._s, self._v = t, s, v
        self._a = np.gradient(v, self.DT)
        phases = rng.uniform(0, 2 * np.pi, 8)
        self._phases = phases

    def arc_length(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self._t, self._s)

    def speed(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self._t, self._v)

    def poses(self, t: np.ndarray | float) -> np.ndarray:
        """T_world_base at times t (s): (..., 4, 4)."""
        t = np.asarray(t, dtype=np.float64)
        s = self.arc_length(t)
        xy = self.route.position(s)
        yaw = self.route.heading(s)
        v = self.speed(t)
        a_long = np.interp(t, self._t, self._a)
        a_lat = v**2 * self.route.curvature(s)
        ph = self._phases
        if self.config.platform == "handheld":
            f = 1.8  # steps per second
            roll = 0.025 * np.sin(np.pi * f * t + ph[0])
            pitch = 0.015 * np.sin(2 * np.pi * f * t + ph[1])
            yaw = yaw + 0.03 * np.sin(np.pi * f * t + ph[2])
            z = 0.03 * np.sin(2 * np.pi * f * t + ph[3])
        else:  # body roll and pitch from the accelerations, road vibration growing with speed
            vib = np.clip(v / 12.0, 0.0, 1.0)
            roll = 0.008 * a_lat + vib * (0.003 * np.sin(2 * np.pi * 1.3 * t + ph[0])
                                          + 0.0015 * np.sin(2 * np.pi * 3.1 * t + ph[1]))
            pitch = -0.01 * a_long + vib * (0.003 * np.sin(2 * np.pi * 1.7 * t + ph[2])
                                            + 0.0015 * np.sin(2 * np.pi * 2.3 * t + ph[3]))
            z = vib * 0.01 * np.sin(2 * np.pi * 1.1 * t + ph[4])
        R = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], -1).reshape(-1, 3)).as_matrix()
        T = np.zeros(t.shape + (4, 4))
        T[..., :3, :3] = R.reshape(t.shape + (3, 3))
        T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = xy[..., 0], xy[..., 1], z
        T[..., 3, 3] = 1.0
        return T

    def frame_velocity(self, t: np.ndarray | float, T_base_frame: np.ndarray, h: float = 2e-3
                       ) -> tuple[np.ndarray, np.ndarray]:
        """World linear velocity of a frame fixed on the platform, and the body angular velocity in that frame.

        Central differences over +-h, one-sided at the ends of the motion (a difference across t = 0 read the
        clamped start and gave half the speed: the first scan's radial velocities were those of half the speed)."""
        t = np.asarray(t, dtype=np.float64)
        lo, hi = np.maximum(t - h, self._t[0]), np.minimum(t + h, self._t[-1])
        Tm, Tp = self.poses(lo) @ T_base_frame, self.poses(hi) @ T_base_frame
        span = (hi - lo)[..., None]
        v = (Tp[..., :3, 3] - Tm[..., :3, 3]) / span
        dR = np.swapaxes(Tm[..., :3, :3], -1, -2) @ Tp[..., :3, :3]
        w = Rotation.from_matrix(dR.reshape(-1, 3, 3)).as_rotvec().reshape(t.shape + (3,)) / span
        return v, w
