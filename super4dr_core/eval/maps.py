"""Map metrics between an estimated and a reference point cloud: L1 Chamfer distance, modified Hausdorff distance
(Dubuisson & Jain), precision / recall / F-score at a distance threshold."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from super4dr_core.errors import EvaluationError

__all__ = ["MapMetrics", "crop_to_views", "evaluate_map", "evaluate_maps_in_views"]


@dataclass
class MapMetrics:
    chamfer_m: float  # (mean d(est->ref) + mean d(ref->est)) / 2
    mhd_m: float  # max(mean d(est->ref), mean d(ref->est))
    precision: float
    recall: float
    fscore: float
    threshold_m: float
    points: int
    reference_points: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def evaluate_map(estimate: np.ndarray, reference: np.ndarray, *, threshold_m: float = 0.3) -> MapMetrics:
    est = np.asarray(estimate, np.float64).reshape(-1, 3)
    ref = np.asarray(reference, np.float64).reshape(-1, 3)
    if len(est) == 0 or len(ref) == 0:
        raise EvaluationError(f"map metrics need points on both sides (estimate {len(est)}, reference {len(ref)})")
    d_er, _ = cKDTree(ref).query(est, k=1, workers=-1)  # every core: the same distances
    d_re, _ = cKDTree(est).query(ref, k=1, workers=-1)
    p = float((d_er < threshold_m).mean())
    r = float((d_re < threshold_m).mean())
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return MapMetrics(float((d_er.mean() + d_re.mean()) / 2), float(max(d_er.mean(), d_re.mean())), p, r, f,
                      float(threshold_m), len(est), len(ref))


def crop_to_views(points: np.ndarray, cameras, *, max_depth_m: float = 40.0) -> np.ndarray:
    """The points inside at least one camera's frustum within max_depth_m (what the images could show)."""
    pts = np.asarray(points, np.float64)
    seen = np.zeros(len(pts), bool)
    for cam in cameras:  # each camera tests only the points no camera before it saw (the same set, less work)
        unseen = np.flatnonzero(~seen)
        if not len(unseen):
            break
        seen[unseen[cam.in_view(pts[unseen], far=max_depth_m)[2]]] = True
    return pts[seen]


def evaluate_maps_in_views(estimates: dict[str, np.ndarray], reference: np.ndarray, cameras, *,
                           max_depth_m: float = 40.0, threshold_m: float = 0.3,
                           reference_cropped: bool = False) -> dict[str, MapMetrics]:
    """Metrics of each estimate against the reference, every cloud cropped alike to what the cameras show (a
    point beyond the crop counts on neither side). Estimates with no point in the views are left out.
    `reference_cropped`: the reference is `crop_to_views` of these cameras already (not cropped again)."""
    ref = reference if reference_cropped else crop_to_views(reference, cameras, max_depth_m=max_depth_m)
    out: dict[str, MapMetrics] = {}
    if not len(ref):
        return out
    for name, pts in estimates.items():
        est = crop_to_views(pts, cameras, max_depth_m=max_depth_m) if len(pts) else pts
        if len(est):
            out[name] = evaluate_map(est, ref, threshold_m=threshold_m)
    return out
