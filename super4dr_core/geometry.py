"""SE(3) helpers, quaternions (x, y, z, w order as in ROS) and the weighted Kabsch solver."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def make_pose(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 float64 pose from rotation (3, 3) and translation (3,)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4)."""
    Ti = np.eye(4)
    R = T[:3, :3]
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply T (4, 4) to points (N, 3); keeps the dtype of `points`."""
    out = points @ T[:3, :3].T.astype(points.dtype) + T[:3, 3].astype(points.dtype)
    return out


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix from a quaternion (x, y, z, w); normalises it."""
    return Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) with w >= 0 from a rotation matrix."""
    q = Rotation.from_matrix(R).as_quat()
    return q if q[3] >= 0 else -q


def pose_from_xyz_quat(xyz: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    return make_pose(quat_to_matrix(q_xyzw), xyz)


def pose_to_xyz_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def orthonormalized(T: np.ndarray) -> np.ndarray:
    """T with its rotation block projected onto SO(3) (removes accumulated rounding)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return out


def _axis_sin_cos(R: np.ndarray) -> tuple[np.ndarray, float, float]:
    """2 sin(theta) times the rotation axis (the skew part of R), sin(theta) and cos(theta)."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w, 0.5 * float(np.sqrt(w @ w)), 0.5 * (float(np.trace(R)) - 1.0)


def rotation_angle_rad(R: np.ndarray) -> float:
    """Geodesic angle of a rotation matrix; atan2 keeps it accurate near 0, where arccos is not."""
    _, sin, cos = _axis_sin_cos(R)
    return float(np.arctan2(sin, cos))


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (6, 6) of a pose for twists ordered (translation, rotation): a perturbation xi in the frame of T
    is Ad(T) xi in the parent frame (T exp(xi) = exp(Ad(T) xi) T); covariances move as Ad P Ad^T."""
    R, t = T[:3, :3], T[:3, 3]
    skew = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    A = np.zeros((6, 6))
    A[:3, :3], A[:3, 3:], A[3:, 3:] = R, skew @ R, R
    return A


def with_yaw_of(R_tilt: np.ndarray, R_yaw: np.ndarray) -> np.ndarray:
    """The rotation with the yaw (about z) of R_yaw and the pitch and roll of R_tilt (ZYX Euler angles): e.g. a
    planar estimator's heading change combined with a 3-D registration's tilt. R_tilt turned about z by the
    difference of the two ZYX yaws (away from a pitch of +-90 deg; a fiftieth of the time of scipy's Euler round trip,
    once per learned scan)."""
    dz = np.arctan2(R_yaw[1, 0], R_yaw[0, 0]) - np.arctan2(R_tilt[1, 0], R_tilt[0, 0])
    c, s = np.cos(dz), np.sin(dz)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_tilt


def planar_part(T: np.ndarray) -> np.ndarray:
    """The yaw (about z, ZYX Euler) and the x, y translation of poses T (..., 4, 4): a step of a ground vehicle
    with its roll, pitch and height change removed."""
    T = np.asarray(T, dtype=np.float64)
    flat = T.reshape(-1, 4, 4)
    out = np.repeat(np.eye(4)[None], len(flat), axis=0)
    yaw = Rotation.from_matrix(flat[:, :3, :3]).as_euler("ZYX")[:, :1]
    out[:, :3, :3] = Rotation.from_euler("Z", yaw).as_matrix()
    out[:, :2, 3] = flat[:, :2, 3]
    return out.reshape(T.shape)


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (3,) by Rodrigues' formula (scipy's `Rotation.from_rotvec`, a tenth of
    its time on one rotation: it runs several times per scan)."""
    v = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.sqrt(v @ v))
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + K
    half = np.sin(0.5 * theta) / theta
    return np.eye(3) + (np.sin(theta) / theta) * K + (2.0 * half * half) * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix, the inverse of `so3_exp` (angles up to pi); within a few
    degrees of pi, where the closed form loses precision, scipy's `Rotation.as_rotvec`."""
    w, sin, cos = _axis_sin_cos(R)
    if cos < -0.999:
        return Rotation.from_matrix(R).as_rotvec()
    theta = float(np.arctan2(sin, cos))
    return (0.5 * (theta / sin if sin > 1e-12 else 1.0)) * w


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Pose from a twist (6,) = (translation, rotation vector), first-order translation coupling."""
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[3:])
    T[:3, 3] = xi[:3]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """Inverse of `se3_exp`: (translation, rotation vector)."""
    return np.concatenate([T[:3, 3], so3_log(T[:3, :3])])


def weighted_kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rigid T (4, 4) minimising sum_i w_i ||R src_i + t - dst_i||^2 (Umeyama without scale).

    src, dst: (N, 3); weights: (N,) non-negative. Raises ValueError for fewer than 3 weighted points.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or w.shape != (len(src),):
        raise ValueError(f"weighted_kabsch needs (N,3), (N,3), (N,); got {src.shape}, {dst.shape}, {w.shape}")
    wsum = w.sum()
    if np.count_nonzero(w > 0) < 3 or wsum <= 0:
        raise ValueError("weighted_kabsch needs at least 3 points with positive weight")
    mu_s = (w[:, None] * src).sum(0) / wsum
    mu_d = (w[:, None] * dst).sum(0) / wsum
    H = ((src - mu_s) * w[:, None]).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return make_pose(R, mu_d - R @ mu_s)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose between T0 (alpha=0) and T1 (alpha=1): linear translation, slerp rotation."""
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    R = Slerp([0.0, 1.0], rots)([alpha]).as_matrix()[0]
    return make_pose(R, (1 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])
