"""Doppler ego-velocity: robust least squares on radial velocities of static points.

For a static point in direction u (unit, sensor frame) seen from a sensor moving with velocity v, the radial
velocity (positive = moving away) is rrv = -u . v. Movers violate this and are rejected by RANSAC.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from super4dr_core.odometry.config import DopplerConfig

RANSAC_SCORE_POINTS = 2000
IRLS_STEPS = 5  # Huber reweightings after RANSAC


@dataclass
class EgoVelocity:
    """Sensor velocity (3,) in m/s in the sensor frame with its covariance (3, 3), static-point mask and
    whether it passed the checks (`reason` says why not)."""

    velocity_mps: np.ndarray
    inliers: np.ndarray
    residual_rms_mps: float
    valid: bool
    reason: str = ""
    covariance: np.ndarray = field(default_factory=lambda: np.eye(3) * 1e6)


def is_planar(xyz: np.ndarray, range_m: np.ndarray | None = None) -> bool:
    """Whether a scan has no elevation (a 2-D radar: every z = 0; |z| < 1e-6 of the range): its v_z is
    unobservable (the velocity is solved in the sensor's x-y plane) and its registration uses the planar
    threshold floor. `range_m`: the points' ranges, where the caller has them."""
    xyz = np.asarray(xyz)
    if range_m is None:
        range_m = np.linalg.norm(xyz, axis=1)
    return bool(np.all(np.abs(xyz[:, 2]) < 1e-6 * range_m))


def estimate_ego_velocity(xyz: np.ndarray, rrv: np.ndarray, config: DopplerConfig | None = None, *,
                          backend: str = "numba") -> EgoVelocity:
    """RANSAC (minimal sets of 3 points, 2 for a planar radar) + iteratively reweighted (Huber) least squares
    on the inliers.

    xyz: (N, 3) points in the sensor frame; rrv: (N,) radial velocities. Deterministic for a given config.seed.
    Scans without elevation (2-D radars such as RadarScenes': every z = 0) give v_z = 0 with a variance of 1e6.
    `backend`: "numba" (`_kernels.doppler_fit`, the default: the whole call 0.89 against 1.88 ms on a 5,000-point
    scan, measured against the numpy code before it) or "numpy" (its reference).
    """
    cfg = config or DopplerConfig()
    xyz = np.asarray(xyz, dtype=np.float64)
    rrv = np.asarray(rrv, dtype=np.float64)
    n = xyz.shape[0]
    rng_m = np.linalg.norm(xyz, axis=1)
    ok = rng_m > 1e-3
    U = xyz / np.where(ok, rng_m, np.inf)[:, None]  # unit directions, zero for points at the origin
    planar = is_planar(xyz[ok], rng_m[ok])
    dims = 2 if planar else 3
    A, b = -U[:, :dims], rrv
    if np.count_nonzero(ok) < max(cfg.min_inliers, dims):
        return EgoVelocity(np.zeros(3), np.zeros(n, bool), np.inf, False, f"only {np.count_nonzero(ok)} points")
    rng = np.random.default_rng(cfg.seed)
    idx_ok = np.flatnonzero(ok)
    # dense radars (20,000-point scans): the hypotheses are scored and the velocity refined on at most
    # RANSAC_SCORE_POINTS of the points (all of them below that), the inlier mask is of every point. The minimal
    # sets are solved and scored all at once.
    fit = idx_ok if len(idx_ok) <= RANSAC_SCORE_POINTS else rng.choice(idx_ok, RANSAC_SCORE_POINTS, replace=False)
    A_fit, b_fit = A[fit], b[fit]
    samples = idx_ok[minimal_sets(rng, len(idx_ok), dims, cfg.ransac_iterations)]
    As = A[samples]  # (iterations, dims, dims)
    if backend == "numba":
        from super4dr_core.odometry import _kernels  # deferred: numba compiles (or loads) on first use

        v, agree = _kernels.doppler_fit(np.ascontiguousarray(A_fit.T), b_fit, As, b[samples], cfg.inlier_threshold_mps,
                                        IRLS_STEPS)
    elif backend == "numpy":
        v, agree = _fit_numpy(A_fit, b_fit, As, b[samples], cfg.inlier_threshold_mps, dims)
    else:
        raise ValueError(f"backend must be 'numba' or 'numpy', got '{backend}'")
    inliers = ok & (np.abs(A @ v - b) < cfg.inlier_threshold_mps)
    n_in, n_fit = int(np.count_nonzero(inliers)), int(np.count_nonzero(agree))
    rms = float(np.sqrt(np.mean((A_fit[agree] @ v - b_fit[agree]) ** 2))) if n_fit else np.inf
    reason = ""
    if n_in < cfg.min_inliers:
        reason = f"{n_in} inliers < {cfg.min_inliers}"
    elif n_in < cfg.min_inlier_ratio * np.count_nonzero(ok):
        reason = f"inlier ratio {n_in / np.count_nonzero(ok):.2f} < {cfg.min_inlier_ratio}"
    elif rms > cfg.max_residual_rms_mps:
        reason = f"residual {rms:.3f} m/s > {cfg.max_residual_rms_mps}"
    else:
        # Directions must span the horizontal plane; the narrow elevation of radars leaves v_z weak but usable.
        sv = np.linalg.svd(A_fit[agree][:, :2], compute_uv=False)
        if sv[-1] < 1e-3 * max(sv[0], 1e-12) or sv[-1] ** 2 < 1e-3 * n_fit:
            reason = "point directions do not constrain the horizontal velocity"
    cov = np.eye(3) * 1e6
    if n_fit > dims:  # of the points the velocity was fitted to
        Ai = A_fit[agree]
        sigma2 = max(rms**2, (cfg.inlier_threshold_mps / 4) ** 2)
        try:
            cov[:dims, :dims] = sigma2 * np.linalg.inv(Ai.T @ Ai)
        except np.linalg.LinAlgError:
            reason = reason or "singular direction matrix"
    if planar:
        v = np.append(v, 0.0)
    return EgoVelocity(v, inliers, rms, reason == "", reason, cov)


def minimal_sets(rng: np.random.Generator, n: int, size: int, count: int) -> np.ndarray:
    """`count` RANSAC minimal sets (count, size) of `size` distinct indices in [0, n), n >= size, uniform over
    them: drawn all at once, the sets with a repeated index drawn again (one `rng.choice` per set cost 1.2 of the
    2.2 ms of a 5,000-point scan's velocity, timed interleaved with this)."""
    sets = rng.integers(0, n, size=(count, size))
    while True:
        ordered = np.sort(sets, axis=1)
        repeated = (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)
        if not repeated.any():
            return sets
        sets[repeated] = rng.integers(0, n, size=(int(np.count_nonzero(repeated)), size))


def _fit_numpy(A_fit: np.ndarray, b_fit: np.ndarray, As: np.ndarray, bs: np.ndarray, threshold: float, dims: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """`_kernels.doppler_fit` in numpy (its reference): the minimal sets solved and scored all at once, then the
    Huber refinement on the agreeing points; the velocity and which of the fitted points agree with it."""
    solvable = np.abs(np.linalg.det(As)) >= 1e-6
    if solvable.any():
        V = np.linalg.solve(As[solvable], bs[solvable][..., None])[..., 0]  # (hypotheses, dims)
        counts = np.count_nonzero(np.abs(A_fit @ V.T - b_fit[:, None]) < threshold, axis=0)
        v = V[int(np.argmax(counts))]  # the first of the best
    else:
        v, *_ = np.linalg.lstsq(A_fit, b_fit, rcond=None)
    agree = np.abs(A_fit @ v - b_fit) < threshold
    for _ in range(IRLS_STEPS):
        if np.count_nonzero(agree) < dims:
            break
        r = A_fit[agree] @ v - b_fit[agree]
        scale = threshold / 2
        w = np.where(np.abs(r) <= scale, 1.0, scale / np.maximum(np.abs(r), 1e-12))
        sw = np.sqrt(w)
        v, *_ = np.linalg.lstsq(A_fit[agree] * sw[:, None], b_fit[agree] * sw, rcond=None)
        agree = np.abs(A_fit @ v - b_fit) < threshold
    return v, agree


def dynamic_mask(xyz: np.ndarray, rrv: np.ndarray, velocity_mps: np.ndarray, threshold_mps: float) -> np.ndarray:
    """True for points whose radial velocity disagrees with a static world under `velocity_mps` (movers)."""
    rng_m = np.linalg.norm(xyz, axis=1)
    u = xyz / np.maximum(rng_m, 1e-6)[:, None]
    return np.abs(rrv + u @ velocity_mps) > threshold_mps
