"""The demo report: trajectory and map figures plus a markdown page of the metrics (matplotlib, Agg backend)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from super4dr_core.eval.trajectory import associate
from super4dr_core.geometry import invert
from super4dr_core.types import Trajectory

__all__ = ["drift_vs_distance", "plot_maps", "plot_trajectory", "write_report"]


def _plt():
    import matplotlib  # deferred: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: matplotlib

    return plt


def drift_vs_distance(gt: Trajectory, est: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """(distance travelled along the ground truth (K,), position error (K,)) with both starting at the same pose."""
    g, e = associate(gt, est)
    e = (g[0] @ invert(e[0])) @ e
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(g[:, :3, 3], axis=0), axis=1))])
    return dist, np.linalg.norm(e[:, :3, 3] - g[:, :3, 3], axis=1)


def plot_trajectory(gt: Trajectory, est: Trajectory, path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(gt.positions[:, 0], gt.positions[:, 1], "k-", label="ground truth")
    ax.plot(est.positions[:, 0], est.positions[:, 1], "r--", label="super4dr (odom_node)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_drift(gt: Trajectory, est: Trajectory, path: Path) -> None:
    plt = _plt()
    dist, err = drift_vs_distance(gt, est)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(dist, err, "r-")
    ax.set_xlabel("distance travelled [m]")
    ax.set_ylabel("position error [m]")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"drift from the start pose: {err[-1]:.2f} m after {dist[-1]:.0f} m")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_maps(maps: dict[str, tuple[np.ndarray, np.ndarray | None]], reference: np.ndarray | None,
              trajectory: Trajectory | None, top_path: Path, perspective_path: Path) -> None:
    """Top view and a perspective view (from behind and above the start) of each named map (points, colours)."""
    plt = _plt()
    n = len(maps)
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 6), squeeze=False)
    for ax, (name, (pts, cols)) in zip(axes[0], maps.items(), strict=True):
        if reference is not None:
            ax.scatter(reference[::20, 0], reference[::20, 1], s=0.2, c="0.85", label="reference")
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c=cols if cols is not None else "tab:blue")
        if trajectory is not None:
            ax.plot(trajectory.positions[:, 0], trajectory.positions[:, 1], "k-", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{name}: {len(pts)} points (top view)")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.tight_layout()
    fig.savefig(top_path, dpi=110)
    plt.close(fig)

    from super4dr_core.camera import Camera  # deferred: torch

    # an orbit view of the first map's centre from behind the start, 30 deg above, the map's extent away
    first = next(iter(maps.values()))[0]
    lo, hi = np.percentile(first, [5, 95], axis=0) if len(first) else (np.zeros(3), np.ones(3))
    centre = (lo + hi) / 2
    start = trajectory.positions[0] if trajectory is not None and len(trajectory) else lo
    back = np.r_[(centre - start)[:2], 0.0]
    back = back / max(np.linalg.norm(back), 1e-9) if np.linalg.norm(back) > 1e-9 else np.array([1.0, 0, 0])
    dist = 0.75 * float(np.linalg.norm(hi - lo))
    eye = centre - back * dist * np.cos(np.radians(30)) + np.array([0, 0, dist * np.sin(np.radians(30))])
    fwd = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    Tc = np.eye(4)
    Tc[:3, :3] = np.stack([right, down, fwd], 1)
    Tc[:3, 3] = eye
    W, H = 960, 540
    cam = Camera.from_pose(np.array([[600.0, 0, W / 2], [0, 600.0, H / 2], [0, 0, 1]]), Tc, W, H)
    fig, axes = plt.subplots(1, n, figsize=(6.4 * n, 3.8), squeeze=False)
    for ax, (name, (pts, cols)) in zip(axes[0], maps.items(), strict=True):
        uv, z, ok = cam.in_view(pts, far=4.0 * dist)
        order = np.argsort(-z[ok])  # far first: near points drawn on top
        c = (cols[ok][order] if cols is not None else "tab:blue")
        ax.scatter(uv[ok][order, 0], uv[ok][order, 1], s=np.clip(0.3 * dist / z[ok][order], 0.1, 4), c=c)
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{name} (perspective)")
    fig.tight_layout()
    fig.savefig(perspective_path, dpi=110)
    plt.close(fig)


def _fmt(v: Any, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def write_report(out: Path, *, recording: str, gt: Trajectory, est: Trajectory, odometry: dict[str, Any],
                 maps: dict[str, tuple[np.ndarray, np.ndarray | None]], map_metrics: dict[str, dict[str, Any]],
                 reference: np.ndarray | None, job_dir: Path | None, job_metrics: dict[str, Any] | None,
                 timings: dict[str, float]) -> Path:
    """Figures and out/report.md; returns the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    plot_trajectory(gt, est, out / "trajectory.png", f"t_rel {odometry['t_rel']:.3f} m/m, r_rel "
                                                     f"{odometry['r_rel']:.3f} deg/m, ATE {odometry['ate_rmse_m']:.2f} m")
    _plot_drift(gt, est, out / "error_vs_distance.png")
    plot_maps(maps, reference, est, out / "maps_top.png", out / "maps_perspective.png")
    renders = []
    if job_dir is not None and (job_dir / "renders").exists():
        (out / "renders").mkdir(exist_ok=True)
        for p in sorted((job_dir / "renders").glob("*.png"))[:4]:
            shutil.copy(p, out / "renders" / p.name)
            renders.append(f"renders/{p.name}")
    lines = [
        "# Super4DR demo report", "",
        f"Recording: {recording}", "",
        ("The recording was replayed through `odom_node` (radar odometry) and `map_optimizer_node` (keyframes "
         "gathered while the odometry ran); then `~/optimize` was called and the dense map came back on "
         "`~/optimized_map`."), "",
        "## Odometry", "",
        "| t_rel (m/m) | r_rel (deg/m) | ATE RMSE (m) | path (m) | scans |", "|---|---|---|---|---|",
        (f"| {odometry['t_rel']:.4f} | {odometry['r_rel']:.4f} | {odometry['ate_rmse_m']:.3f} | "
         f"{odometry['path_length_m']:.1f} | {odometry['frames']} |"), "",
        "![trajectory](trajectory.png)", "", "![error vs distance](error_vs_distance.png)", "",
        "## Maps", "",
        ("Against the recording's reference surface (cropped to what the keyframes see), threshold "
         f"{next(iter(map_metrics.values()), {}).get('threshold_m', 0.3)} m."), "",
        "| map | points | F-score | precision | recall | Chamfer (m) | MHD (m) |", "|---|---|---|---|---|---|---|",
    ]
    for name, m in map_metrics.items():
        lines.append(f"| {name} | {m['points']} | {m['fscore']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} | "
                     f"{m['chamfer_m']:.3f} | {m['mhd_m']:.3f} |")
    lines += ["", "![maps, top view](maps_top.png)", "", "![maps, perspective](maps_perspective.png)", ""]
    if job_metrics is not None:
        lines += ["## Map optimization", "",
                  (f"{job_metrics.get('keyframes')} keyframes ({job_metrics.get('train_views')} trained, "
                   f"{job_metrics.get('test_views')} held out), {job_metrics.get('radar_points')} radar points -> "
                   f"{job_metrics.get('gaussians')} gaussians; priors: {json.dumps(job_metrics.get('priors'))}."), "",
                  (f"Held-out views: PSNR {_fmt(job_metrics.get('test_psnr_db'), 2)} dB, SSIM "
                   f"{_fmt(job_metrics.get('test_ssim'))} at their given poses"
                   + (f"; {_fmt(job_metrics['test_psnr_aligned_db'], 2)} dB, SSIM "
                      f"{_fmt(job_metrics.get('test_ssim_aligned'))} with each view's pose aligned to its image "
                      "(the map frozen)" if "test_psnr_aligned_db" in job_metrics else "")
                   + ". Each image below: rendered at the given pose (left) | real (right)."), ""]
        lines += [f"![render]({r})" for r in renders]
        lines += ["", f"Outputs (gaussians PLY in the 3DGS layout, dense map PLY, renders): `{job_dir}`", ""]
    lines += ["## Timings", "", "| step | seconds |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in timings.items()]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
