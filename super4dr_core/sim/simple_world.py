"""A small synthetic radar world: static street structure, a known trajectory, optional movers and Doppler.

Deterministic from a seed. The full radar-camera simulator is a separate, larger module.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters import RosbagsFactory, build_odometry, scan_to_pointcloud2
from super4dr_core.geometry import invert, make_pose, transform_points
from super4dr_core.io.bags import BagWriter
from super4dr_core.types import RadarScan

__all__ = ["record", "scans", "terrain", "trajectory", "world_points"]

HILL_LENGTH_M = 160.0


def terrain(x: np.ndarray, max_grade: float) -> tuple[np.ndarray, np.ndarray]:
    """Road height h(x) (m) and grade dh/dx along the street: rolling hills of `max_grade` (0.08 = 8 %), a dip at
    x = 0, 160, 320 m and a crest at 80, 240 m (h = max_grade * 160 / pi: 4.1 m at 8 %)."""
    a = max_grade * HILL_LENGTH_M / (2 * np.pi)
    phase = 2 * np.pi * np.asarray(x, dtype=np.float64) / HILL_LENGTH_M
    return a * (1 - np.cos(phase)), max_grade * np.sin(phase)


def world_points(rng: np.random.Generator, n: int = 60000, *, max_grade: float = 0.0) -> np.ndarray:
    """Building facades along a street, poles and parked boxes: points on surfaces, z in [-1.5, 4] above the
    road (`terrain`, flat for max_grade 0)."""
    parts = []
    for side in (-1, 1):  # facades at y = +-12 m with depth steps
        x = rng.uniform(-20, 320, n // 3)
        y = side * (12 + 2 * np.floor(np.mod(x, 40) / 20))
        parts.append(np.stack([x, y, rng.uniform(-1.5, 4, x.size)], 1))
    poles = rng.uniform(-20, 320, 80)
    for i, px in enumerate(poles):
        py = (-1) ** i * rng.uniform(4, 9)
        a = rng.uniform(0, 2 * np.pi, 150)
        parts.append(np.stack([px + 0.2 * np.cos(a), py + 0.2 * np.sin(a), rng.uniform(-1.5, 3, 150)], 1))
    pts = np.concatenate(parts)
    if max_grade:
        pts[:, 2] += terrain(pts[:, 0], max_grade)[0]
    return pts


def trajectory(n: int, dt: float = 0.1, speed: float = 8.0, yaw_rate: float = 0.05, *,
               period_s: float | None = 20.0, pitch_rate: float = 0.0, max_grade: float = 0.0) -> list[np.ndarray]:
    """Poses T_world_radar along the street: constant speed, yaw rate yaw_rate * cos(2 pi t / period_s), so the
    heading swings by +-yaw_rate * period_s / (2 pi) and the path stays in the street (period_s None: constant);
    pitch rate pitch_rate * sin(2 pi t / period_s) (rad/s, nose down positive), a crest or dip each half period.
    With `max_grade`, the platform follows the `terrain`'s hills instead: height h(x), pitch along and roll
    across its heading from the grade (the horizontal path is the same)."""
    poses, T = [], np.eye(4)
    for k in range(n):
        poses.append(T.copy())
        phase = 2 * np.pi * k * dt / period_s if period_s is not None else 0.0
        rate = yaw_rate if period_s is None else yaw_rate * np.cos(phase)
        pitch = pitch_rate * (np.sin(phase) if period_s is not None else 1.0)
        T = T @ make_pose(Rotation.from_euler("ZY", [rate * dt, pitch * dt]).as_matrix(), [speed * dt, 0, 0])
    if max_grade:
        for P in poses:
            yaw = np.arctan2(P[1, 0], P[0, 0])
            h, grade = terrain(P[0, 3], max_grade)
            tilt = [yaw, -np.arctan(grade * np.cos(yaw)), np.arctan(-grade * np.sin(yaw))]  # nose up uphill
            P[:3, :3] = Rotation.from_euler("ZYX", tilt).as_matrix()
            P[2, 3] = h
    return poses


def scans(n: int = 60, *, seed: int = 0, points: int = 250, noise_m: float = 0.05, with_rrv: bool = False,
          movers: int = 0, dt: float = 0.1, speed: float = 8.0, pitch_rate: float = 0.0, max_grade: float = 0.0
          ) -> tuple[list[RadarScan], list[np.ndarray]]:
    """Scans (sensor frame, ~`points` each, 70 deg half FoV, 60 m range) and their true poses T_world_radar;
    `max_grade` > 0: a hilly street (`terrain`), the platform following its slopes."""
    rng = np.random.default_rng(seed)
    world = world_points(rng, max_grade=max_grade)
    poses = trajectory(n, dt, speed, pitch_rate=pitch_rate, max_grade=max_grade)
    out = []
    for k, T in enumerate(poses):
        local = transform_points(invert(T), world)
        r = np.linalg.norm(local, axis=1)
        az = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
        vis = np.flatnonzero((r > 2) & (r < 60) & (np.abs(az) < 70))
        pick = rng.choice(vis, size=min(points, vis.size), replace=False)
        xyz = local[pick] + rng.normal(scale=noise_m, size=(pick.size, 3))
        rrv = None
        if with_rrv:
            v_sensor = np.array([speed, 0.0, 0.0])
            u = xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
            rrv = -u @ v_sensor + rng.normal(scale=0.05, size=pick.size)
            if movers:
                mx = rng.uniform(10, 30, (movers, 1))
                mover_xyz = np.hstack([mx, rng.uniform(-3, 3, (movers, 1)), rng.uniform(-1, 1, (movers, 1))])
                u_m = mover_xyz / np.linalg.norm(mover_xyz, axis=1, keepdims=True)
                mover_v = np.array([-10.0, 0.0, 0.0])  # oncoming traffic
                xyz = np.vstack([xyz, mover_xyz])
                rrv = np.concatenate([rrv, u_m @ (mover_v - v_sensor)])
        out.append(RadarScan(stamp_ns=1_000_000_000 + int(k * dt * 1e9), frame_id="radar", xyz=xyz, rrv=rrv))
    return out, poses


def record(path, n: int = 200, *, seed: int = 0, with_rrv: bool = True, movers: int = 10
           ) -> tuple[list[RadarScan], list[np.ndarray]]:
    """Write a rosbag2 MCAP with /radar/points (x, y, z[, v_r]) and /ground_truth/odom (odom -> radar);
    returns the scans and true poses written."""
    radar, truth = scans(n, seed=seed, with_rrv=with_rrv, movers=movers)
    with BagWriter(path) as writer:
        factory = RosbagsFactory(writer.typestore)
        for scan, T in zip(radar, truth):
            writer.write("/radar/points", scan_to_pointcloud2(scan, factory), scan.stamp_ns)
            writer.write("/ground_truth/odom", build_odometry(T, scan.stamp_ns, "odom", "radar", factory),
                         scan.stamp_ns)
    return radar, truth
