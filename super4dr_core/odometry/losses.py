"""The six self-supervised losses of the paper (Sec. III-C) and their combination.

Shapes: source/target points (B, N, 3); predicted T as R (B, 3, 3), t (B, 3) mapping source into target.
Every loss returns a scalar (the batch mean) and is differentiable in R and t.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from super4dr_core.errors import ConfigError
from super4dr_core.odometry.kabsch import transform, weighted_kabsch

__all__ = [
    "LossConfig",
    "SelfSupervisedObjective",
    "cauchy_schwarz_divergence",
    "cluster_distance_loss",
    "column_occupancy_loss",
    "continuous_motion_loss",
    "feature_contrast_loss",
    "gmm_alignment_loss",
    "rotmat_to_euler",
    "teacher_guidance_loss",
]


def _nn(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Squared distance (B, Na) from each a to its nearest b, and that b's index."""
    d2 = torch.cdist(a, b).square()
    best = d2.min(dim=-1)
    return best.values, best.indices


def _density(x: torch.Tensor, radius: float) -> torch.Tensor:
    """Neighbours within radius (the point itself excluded), (B, N)."""
    return (torch.cdist(x, x) < radius).sum(-1) - 1


def _cluster_weights(labels: torch.Tensor | None, n: int, like: torch.Tensor) -> torch.Tensor:
    """Per point n_c / N, the relative size of its cluster (ones without labels)."""
    if labels is None:
        return torch.ones_like(like)
    L = int(labels.max().item()) + 1
    counts = torch.zeros(labels.shape[0], L, dtype=like.dtype, device=like.device)
    counts.scatter_add_(1, labels, torch.ones_like(like))
    return torch.gather(counts, 1, labels) / n


def cluster_distance_loss(src_moved: torch.Tensor, tgt: torch.Tensor, labels_src: torch.Tensor | None = None,
                          labels_tgt: torch.Tensor | None = None, *, epsilon: float = 0.05,
                          density_radius_m: float = 1.0, min_density: int = 1) -> torch.Tensor:
    """L_cd (Eq. 7-8): bidirectional nearest-neighbour squared distances, epsilon-hinged, points of low local
    density gated out, each point weighted by its cluster's relative size n_c / N.

    Eq. 8 as printed, sum_c (n_c / N)(1 / n_c) sum_i d_i, reduces to the plain mean; its stated intent is to
    favour large clusters, so points are weighted by n_c / N and the weighted mean is taken (labels None: mean).
    """
    def one_way(a, b, labels):
        d2, _ = _nn(a, b)
        d = torch.clamp(d2 - epsilon, min=0.0) * (_density(a, density_radius_m) >= min_density)
        w = _cluster_weights(labels, a.shape[1], d)
        return ((w * d).sum(-1) / w.sum(-1).clamp(min=1e-9)).mean()

    return one_way(src_moved, tgt, labels_src) + one_way(tgt, src_moved, labels_tgt)


def soft_column_occupancy(x: torch.Tensor, n_rings: int, n_sectors: int, r_max: float, sharpness: float = 1.0
                          ) -> torch.Tensor:
    """(B, n_rings, n_sectors) occupancy in [0, 1): 1 - exp(-sum_i a_ik b_il), with a_ik, b_il Gaussian soft
    assignments of point i to ring k and sector l (width = one bin / sharpness): a differentiable relaxation of
    the binary S(k, l) of Eq. 10."""
    r = torch.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2 + 1e-12)
    theta = torch.atan2(x[..., 1], x[..., 0])  # Eq. 9's +90 deg offset only relabels the sectors
    dr = r_max / n_rings
    dt = 2 * torch.pi / n_sectors
    rings = (torch.arange(n_rings, device=x.device, dtype=x.dtype) + 0.5) * dr
    sectors = -torch.pi + (torch.arange(n_sectors, device=x.device, dtype=x.dtype) + 0.5) * dt
    a = torch.exp(-0.5 * ((r.unsqueeze(-1) - rings) / (dr / sharpness)) ** 2)  # (B, N, Nr)
    dth = torch.remainder(theta.unsqueeze(-1) - sectors + torch.pi, 2 * torch.pi) - torch.pi
    b = torch.exp(-0.5 * (dth / (dt / sharpness)) ** 2)  # (B, N, Ns)
    return 1.0 - torch.exp(-torch.einsum("bnk,bnl->bkl", a, b))


def column_occupancy_loss(src_moved: torch.Tensor, tgt: torch.Tensor, *, n_rings: int = 20, n_sectors: int = 60,
                          r_max: float = 50.0, min_column: float = 0.05) -> torch.Tensor:
    """L_co (Eq. 9-11): 1 - mean cosine similarity of the occupancy columns (rings along a sector) of the two
    clouds over the columns occupied in both."""
    s = soft_column_occupancy(src_moved, n_rings, n_sectors, r_max)
    t = soft_column_occupancy(tgt, n_rings, n_sectors, r_max)
    ns, nt = s.norm(dim=1), t.norm(dim=1)  # (B, Ns)
    valid = (ns > min_column) & (nt > min_column)
    cos = (s * t).sum(1) / (ns * nt).clamp(min=1e-9)
    per = (cos * valid).sum(-1) / valid.sum(-1).clamp(min=1)
    return 1.0 - per.mean()


def cauchy_schwarz_divergence(a: torch.Tensor, b: torch.Tensor, sigma: float = 0.5) -> torch.Tensor:
    """CS divergence (B,) between equal-weight isotropic GMMs on the points a (B, Na, 3) and b (B, Nb, 3):
    -log int pq + 0.5 log int p^2 + 0.5 log int q^2, closed form with Gaussian kernels of variance 2 sigma^2."""
    def cross(x, y):
        return torch.exp(-torch.cdist(x, y).square() / (4 * sigma**2)).mean(dim=(-1, -2))

    return -torch.log(cross(a, b) + 1e-12) + 0.5 * torch.log(cross(a, a)) + 0.5 * torch.log(cross(b, b))


def gmm_alignment_loss(src_moved: torch.Tensor, tgt: torch.Tensor, sigma: float = 0.5) -> torch.Tensor:
    """L_ga: the CS divergence of the transformed source and the target GMMs."""
    return cauchy_schwarz_divergence(src_moved, tgt, sigma).mean()


@torch.no_grad()
def teacher_pose(R: torch.Tensor, t: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor, iterations: int = 1
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """T_tg = dT . T by distance-weighted Kabsch (Eq. 12-13) from the prediction; no gradient."""
    R_tg, t_tg = R.detach(), t.detach()
    for _ in range(iterations):
        moved = transform(R_tg, t_tg, src)
        d2, idx = _nn(moved, tgt)
        d = d2.sqrt()
        d_max = d.max(dim=-1, keepdim=True).values.clamp(min=1e-9)
        w = (d_max - d) / d_max
        nn_pts = torch.gather(tgt, 1, idx.unsqueeze(-1).expand(-1, -1, 3))
        dR, dt = weighted_kabsch(moved, nn_pts, w)
        R_tg, t_tg = dR @ R_tg, (dR @ t_tg.unsqueeze(-1)).squeeze(-1) + dt
    return R_tg, t_tg


def teacher_guidance_loss(R: torch.Tensor, t: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor, *,
                          sigma: float = 0.5, iterations: int = 1,
                          teacher: tuple[torch.Tensor, torch.Tensor] | None = None, rotation_weight: float = 1.0,
                          selection: str = "cs") -> tuple[torch.Tensor, torch.Tensor]:
    """L_tg (Eq. 12-15): L1 to the teacher pose where the teacher aligns the GMMs better (mask M); returns
    (loss, M (B,)) so that L_ga can take over where M = 0. The teacher is the distance-weighted Kabsch refinement
    of the prediction (the paper), or a given pose (`teacher`, e.g. from the geometric odometry of the sequence).
    `rotation_weight` scales the rotation's L1 (1: Eq. 15; a lever arm in metres puts both in metres at range).
    `selection` "always": M = 1 (a teacher known to be better than the student's own alignment, e.g. non-causal)."""
    R_tg, t_tg = teacher if teacher is not None else teacher_pose(R, t, src, tgt, iterations)
    with torch.no_grad():
        g_pred = cauchy_schwarz_divergence(transform(R, t, src), tgt, sigma)
        g_tg = cauchy_schwarz_divergence(transform(R_tg, t_tg, src), tgt, sigma)
        M = (g_pred > g_tg).to(R.dtype) if selection == "cs" else torch.ones_like(g_pred)
    l1 = rotation_weight * (R - R_tg).abs().sum(dim=(-1, -2)) + (t - t_tg).abs().sum(-1)
    return (M * l1).mean(), M


def feature_contrast_loss(src_moved: torch.Tensor, tgt: torch.Tensor, f_src: torch.Tensor, f_tgt: torch.Tensor,
                          tau: float = 0.1) -> torch.Tensor:
    """L_fc (Eq. 16-17): InfoNCE with the nearest target point as positive and the farthest as negative."""
    d = torch.cdist(src_moved, tgt)
    pos = d.argmin(-1)
    neg = d.argmax(-1)
    fs = torch.nn.functional.normalize(f_src, dim=-1)
    ft = torch.nn.functional.normalize(f_tgt, dim=-1)
    def take(idx):
        return torch.gather(ft, 1, idx.unsqueeze(-1).expand(-1, -1, ft.shape[-1]))
    s_pos = (fs * take(pos)).sum(-1) / tau
    s_neg = (fs * take(neg)).sum(-1) / tau
    return -(s_pos - torch.logsumexp(torch.stack([s_pos, s_neg], -1), -1)).mean()


def rotmat_to_euler(R: torch.Tensor) -> torch.Tensor:
    """ZYX Euler angles (yaw, pitch, roll) in rad, (..., 3)."""
    yaw = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    pitch = torch.asin(torch.clamp(-R[..., 2, 0], -1.0 + 1e-7, 1.0 - 1e-7))
    roll = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    return torch.stack([yaw, pitch, roll], -1)


def continuous_motion_loss(steps_R: list[torch.Tensor], steps_t: list[torch.Tensor], *, eps_rot: float = 0.01,
                           eps_trans: float = 0.1, weight: float = 1.0) -> torch.Tensor:
    """L_cm (Eq. 18-19) over a buffered segment of relative poses T_0..T_{L-1}: with alpha_k = T_k - T_{k-1}
    (rotation in Euler angles), hinge the L1 change of alpha (constant acceleration) at eps."""
    if len(steps_R) < 3:
        return torch.zeros((), dtype=steps_t[0].dtype if steps_t else torch.float32)
    e = torch.stack([rotmat_to_euler(R) for R in steps_R], 1)  # (B, L, 3)
    t = torch.stack(steps_t, 1)
    a_r, a_t = e[:, 1:] - e[:, :-1], t[:, 1:] - t[:, :-1]
    j_r = (a_r[:, 1:] - a_r[:, :-1]).abs().sum(-1)
    j_t = (a_t[:, 1:] - a_t[:, :-1]).abs().sum(-1)
    return weight * (torch.clamp(j_r - eps_rot, min=0.0) + torch.clamp(j_t - eps_trans, min=0.0)).mean()


@dataclass
class LossConfig:
    """One switch per term and one for the cluster cues (the paper's loss ablation); equal weights."""

    cd: bool = True
    co: bool = True
    tg: bool = True
    ga: bool = True
    fc: bool = True
    cm: bool = True
    clusters: bool = True  # cluster weighting in L_cd
    epsilon_cd: float = 0.05
    sigma_gmm: float = 0.5
    tau: float = 0.1
    teacher_iterations: int = 1
    # "kabsch": refine the prediction by one (or teacher_iterations) weighted Kabsch steps (the paper);
    # "odometry": the step of the geometric scan-to-map odometry over the training sequence (a stronger
    # geometric teacher; still no labels), where the sequences provide it
    teacher: str = "kabsch"
    tg_rotation_weight: float = 1.0  # x the rotation's L1 in L_tg (1: the paper's Eq. 15)
    # where L_tg applies: "cs", where the teacher aligns the GMMs better than the prediction (the paper's mask M,
    # L_ga elsewhere); "always", every step (for a teacher better than the student's alignment, e.g. non-causal)
    tg_selection: str = "cs"
    cm_weight: float = 1.0
    cm_decay: float = 0.9  # per epoch
    eps_rot: float = 0.01
    eps_trans: float = 0.1
    weights: dict[str, float] = field(default_factory=dict)  # optional per-term multipliers

    def validate(self) -> None:
        if self.teacher not in ("kabsch", "odometry") or self.tg_selection not in ("cs", "always"):
            raise ConfigError(f"losses: teacher must be kabsch or odometry ({self.teacher!r}), tg_selection cs or "
                              f"always ({self.tg_selection!r})")


class SelfSupervisedObjective:
    """Sum of the enabled terms for one step (pair), plus L_cm over a segment; reports each term."""

    def __init__(self, config: LossConfig | None = None) -> None:
        self.config = config or LossConfig()

    def _w(self, name: str) -> float:
        return float(self.config.weights.get(name, 1.0))

    def pair(self, R, t, src, tgt, f_src, f_tgt, labels_src=None, labels_tgt=None, teacher=None
             ) -> tuple[torch.Tensor, dict[str, float]]:
        c = self.config
        moved = transform(R, t, src)
        terms: dict[str, torch.Tensor] = {}
        if c.cd:
            ls, lt = (labels_src, labels_tgt) if c.clusters else (None, None)
            terms["cd"] = cluster_distance_loss(moved, tgt, ls, lt, epsilon=c.epsilon_cd)
        if c.co:
            terms["co"] = column_occupancy_loss(moved, tgt)
        M = torch.zeros(R.shape[0], dtype=R.dtype)
        if c.tg:
            terms["tg"], M = teacher_guidance_loss(R, t, src, tgt, sigma=c.sigma_gmm,
                                                   iterations=c.teacher_iterations,
                                                   teacher=teacher if c.teacher == "odometry" else None,
                                                   rotation_weight=c.tg_rotation_weight,
                                                   selection=c.tg_selection)
        if c.ga:
            g = cauchy_schwarz_divergence(moved, tgt, c.sigma_gmm)
            terms["ga"] = ((1.0 - M) * g).mean() if c.tg else g.mean()
        if c.fc:
            terms["fc"] = feature_contrast_loss(moved, tgt, f_src, f_tgt, c.tau)
        total = sum(self._w(k) * v for k, v in terms.items()) if terms else torch.zeros(())
        return total, {k: float(v.detach()) for k, v in terms.items()}

    def segment(self, steps_R, steps_t, epoch: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        c = self.config
        if not c.cm:
            return torch.zeros(()), {}
        loss = continuous_motion_loss(steps_R, steps_t, eps_rot=c.eps_rot, eps_trans=c.eps_trans,
                                      weight=c.cm_weight * c.cm_decay**epoch)
        return self._w("cm") * loss, {"cm": float(loss.detach())}
