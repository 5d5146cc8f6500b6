"""Radar ego velocity against an IMU: does the Doppler velocity follow the IMU-integrated motion?

A recording with an IMU and no ground truth (a handheld sensor, a driver's demo bag) still tells whether the
velocity a radar reports is right: over a window of a few tenths of a second to a few seconds, the change of the
velocity (rotated by the gyro into one gravity-aligned frame) must equal the integrated specific force minus
gravity. The comparison needs the radar-to-IMU extrinsic; a wrong one (or a flipped Doppler sign) shows as a
disagreement larger than the `null` (the same comparison with the velocity taken as zero, i.e. no information).

Gyro bias: the mean rate while the platform rests (before and after its motion, found from the velocities);
gravity: the mean specific force in the last seconds of rest before the motion less the accelerometer bias (at rest
the two cannot be told apart; the rotations during the motion separate them); that constant bias is fitted by least
squares over the whole motion, for the velocities and for the null alike (3 numbers against hundreds of windows).
The gyro's own drift is reported as the tilt error: gravity predicted at the end of the motion against the one
measured there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from super4dr_core.errors import EvaluationError
from super4dr_core.types import ImuSamples


@dataclass(frozen=True)
class WindowAgreement:
    """|dv_imu - dv_velocity| over every window of `window_s` within the motion (m/s), and the null's median."""

    window_s: float
    windows: int
    median_mps: float
    p90_mps: float
    null_median_mps: float

    def as_dict(self) -> dict:
        return {"window_s": self.window_s, "windows": self.windows, "median_mps": round(self.median_mps, 3),
                "p90_mps": round(self.p90_mps, 3), "null_median_mps": round(self.null_median_mps, 3)}


@dataclass(frozen=True)
class ImuComparison:
    """How a velocity track agrees with the IMU over the motion (`motion_s` long)."""

    motion_s: float
    velocities: int  # in the motion, valid
    gyro_bias: np.ndarray  # rad/s
    accel_bias: np.ndarray  # m/s^2, fitted for the velocities
    tilt_error_deg: float
    windows: tuple[WindowAgreement, ...]

    def as_dict(self) -> dict:
        return {"motion_s": round(self.motion_s, 2), "velocities": self.velocities,
                "gyro_bias_rad_s": np.round(self.gyro_bias, 4).tolist(),
                "accel_bias_m_s2": np.round(self.accel_bias, 3).tolist(),
                "tilt_error_deg": round(self.tilt_error_deg, 2),
                "windows": [w.as_dict() for w in self.windows]}


def _integrate(imu: ImuSamples, bias: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orientation R_k (start frame <- IMU at k) by the gyro (trapezoid), and the running integrals of R and of
    R f (both trapezoid) from the first sample."""
    t = imu.stamps_ns * 1e-9
    dt = np.diff(t)
    steps = Rotation.from_rotvec((0.5 * (imu.gyro[1:] + imu.gyro[:-1]) - bias) * dt[:, None]).as_matrix()
    R = np.empty((len(t), 3, 3))
    R[0] = np.eye(3)
    for k in range(1, len(t)):
        R[k] = R[k - 1] @ steps[k - 1]
    Rf = np.einsum("nij,nj->ni", R, imu.accel)
    int_R = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(0.5 * (R[1:] + R[:-1]) * dt[:, None, None], axis=0)])
    int_Rf = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (Rf[1:] + Rf[:-1]) * dt[:, None], axis=0)])
    return R, int_R, int_Rf


def compare_with_imu(imu: ImuSamples, stamps_ns: np.ndarray, velocities: np.ndarray, *,
                     windows_s: tuple[float, ...] = (0.5, 1.0, 2.0), rest_mps: float = 0.02,
                     margin_s: float = 1.0, gravity_s: float = 2.0) -> ImuComparison:
    """Compare velocities (K, 3) of the IMU frame, in the IMU frame, stamped in the IMU's clock (NaN rows: none
    at that stamp), with the IMU's integrated motion.

    The motion runs from `margin_s` before the first velocity above `rest_mps` to `margin_s` after the last one;
    the IMU must hold at least `gravity_s` of rest before it (gravity and gyro bias are taken there)."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    if len(stamps_ns) != len(v):
        raise EvaluationError(f"{len(stamps_ns)} stamps for {len(v)} velocities")
    valid = np.all(np.isfinite(v), axis=1)
    moving = valid & (np.linalg.norm(np.where(valid[:, None], v, 0.0), axis=1) >= rest_mps)
    if not moving.any():
        raise EvaluationError(f"no velocity above {rest_mps} m/s: nothing moved")
    t0 = stamps_ns[moving].min() - int(margin_s * 1e9)
    t1 = stamps_ns[moving].max() + int(margin_s * 1e9)
    t = imu.stamps_ns
    before = (t >= t0 - int(gravity_s * 1e9)) & (t < t0)
    if (t[before].max(initial=t0) - t[before].min(initial=t0)) < 0.9 * gravity_s * 1e9:
        raise EvaluationError(f"the IMU holds less than {gravity_s} s of rest before the motion "
                              f"(it starts at {(t[0] - t0) * 1e-9:+.2f} s from it)")
    rest = (t < t0) | (t > t1)
    gyro_bias = imu.gyro[rest].mean(axis=0)
    f0 = imu.accel[before].mean(axis=0)  # the specific force at rest, in the start frame
    inside = (t >= t0) & (t <= t1)
    part = ImuSamples(t[inside], imu.gyro[inside], imu.accel[inside])
    R, int_R, int_Rf = _integrate(part, gyro_bias)
    use = valid & (stamps_ns >= t0) & (stamps_ns <= t1)
    if use.sum() < 3:
        raise EvaluationError("fewer than 3 velocities within the motion")
    idx = np.clip(np.searchsorted(part.stamps_ns, stamps_ns[use]), 0, len(part) - 1)
    elapsed = (part.stamps_ns[idx] - part.stamps_ns[0]) * 1e-9
    # the specific force at rest is gravity plus the bias b (at rest they cannot be told apart): gravity in the
    # start frame is f0 - b, so the velocity change from the start is int_Rf - f0 t - (int_R - I t) b
    dv_imu = int_Rf[idx] - np.outer(elapsed, f0)
    J = int_R[idx] - np.eye(3) * elapsed[:, None, None]

    def residuals(v_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # v_world(k) - v_world(0) = dv_imu(k) - dv_imu(0) - (J(k) - J(0)) b: one least-squares b for the motion
        A = -(J - J[0]).reshape(-1, 3)
        y = ((v_world - v_world[0]) - (dv_imu - dv_imu[0])).reshape(-1)
        b = np.linalg.lstsq(A, y, rcond=None)[0]
        return dv_imu - np.einsum("nij,j->ni", J, b) - v_world, b

    stamps_s = stamps_ns[use] * 1e-9
    v_world = np.einsum("nij,nj->ni", R[idx], v[use])
    err, accel_bias = residuals(v_world)
    null_err, _ = residuals(np.zeros_like(v_world))
    # the gyro's drift: gravity predicted at the end of the motion against the one measured there
    end = part.stamps_ns >= part.stamps_ns[-1] - int(0.5e9)
    predicted = R[-1].T @ (f0 - accel_bias) + accel_bias
    measured = part.accel[end].mean(axis=0)
    cos = predicted @ measured / (np.linalg.norm(predicted) * np.linalg.norm(measured))
    tilt_error = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    windows = []
    for w in windows_s:
        ends = np.searchsorted(stamps_s, stamps_s + w)
        starts = np.flatnonzero((ends < len(stamps_s)))
        ends = ends[starts]
        # a pair must span the window within 20 % (gaps where a velocity is missing make longer pairs)
        keep = (stamps_s[ends] - stamps_s[starts]) <= 1.2 * w
        starts, ends = starts[keep], ends[keep]
        if not len(starts):
            continue
        d = np.linalg.norm(err[ends] - err[starts], axis=1)
        d0 = np.linalg.norm(null_err[ends] - null_err[starts], axis=1)
        windows.append(WindowAgreement(w, len(d), float(np.median(d)), float(np.percentile(d, 90)),
                                       float(np.median(d0))))
    return ImuComparison(float((t1 - t0) * 1e-9), int(use.sum()), gyro_bias, accel_bias, tilt_error, tuple(windows))
