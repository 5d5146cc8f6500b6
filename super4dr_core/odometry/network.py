"""The cluster-aware radar odometry network of the paper (Sec. III-B), sized for a CPU.

Input: two prepared scans (source = current, target = previous, or a submap of the last scans: `build_target`),
each with features and DBSCAN cluster labels (`prepare_scan`). Point-cluster feature encoder: two set-conv layers
(FlowNet3D) at two neighbourhood sizes, concatenated (F); the cluster feature generator (Eq. 2-3: cluster means
of F and of the coordinates, two 1x1 convolutions, redistributed to the points: H); a cluster-aware cost volume
(Eq. 4: MLP(f_i, f_j, h_i, h_j, x_i - x_j) over the target neighbours of each source point, then aggregated over
the source patch, PointPWC-Net style: M). Ego-motion decoder: max-pooled global motion feature and a GRU cell
over time, per-point confidence W = softmax(Conv(F, M, GRU state)) (Eq. 5), plus priors on the distance to the
target and, with point features, on the Doppler residual.

Beyond the paper, the pose comes from correspondences rather than from regression alone: starting from a motion
prior (constant velocity), the source is warped, each point soft-matched among its target neighbours by the cost
volume (match logits = -d^2 / 2 sigma^2 + a learned term), and the W-weighted Kabsch step solved (yaw and x, y
for a ground vehicle: `planar`); `iterations` times. The learned terms start near zero (their last layers at a
tenth of the default initialisation, so that gradients reach every layer), so the untrained network is close to a
soft trimmed ICP and training refines its matches and weights. The quaternion and translation heads of Eq. 6
(on sum_i W_i M_hat_i) add a residual when `residual_heads` is on (or alone with iterations = 0). Output T maps
source points into the target frame (the odometry step T_prev_curr).

torch is imported here: import this module only where the learned estimator is used. Nothing runs at import.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import islice

import numpy as np
import torch
from torch import nn

from super4dr_core.odometry.config import NetworkConfig
from super4dr_core.odometry.kabsch import planar_kabsch, transform, weighted_kabsch
from super4dr_core.odometry.scans import PreparedScan

INIT_SCALE = 0.1  # the learned logit terms' last layers at a tenth of PyTorch's default initialisation
DOPPLER_SIGMA = 0.25  # the Doppler prior's initial sigma, in the residual feature's units (2 m/s): 0.5 m/s

__all__ = ["RadarOdometryNet", "batch_scans", "gather_encodings", "quat_to_rotmat"]


def gather_encodings(encodings: list[tuple[torch.Tensor, torch.Tensor | None]], idx: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The target's (F, H) from its scans' own encodings ((B, N_j, C) each, oldest first) and the target points'
    indices (B, T) into their concatenation (`build_target`). Each scan is encoded once, in its own frame: the
    encoding is translation-invariant and changes little under the few degrees between nearby scans."""
    f = gather(torch.cat([e[0] for e in encodings], 1), idx.unsqueeze(-1)).squeeze(2)
    if encodings[0][1] is None:
        return f, None
    return f, gather(torch.cat([e[1] for e in encodings], 1), idx.unsqueeze(-1)).squeeze(2)


def batch_scans(scans: list[PreparedScan], device: torch.device | str = "cpu"
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, N, 3) points, (B, N, Fd) features, (B, N) labels."""
    xyz = torch.as_tensor(np.stack([s.xyz for s in scans]), device=device)
    feats = torch.as_tensor(np.stack([s.features for s in scans]), device=device)
    labels = torch.as_tensor(np.stack([s.labels for s in scans]), device=device)
    return xyz, feats, labels


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, Nq, k) of the k nearest `ref` points of each `query` point, nearest first (no gradient: on
    the CPU a numba kernel over a 2-D grid that gives the brute force's indices; elsewhere cdist + topk)."""
    k = min(k, ref.shape[1])
    if query.device.type == "cpu":
        from super4dr_core.odometry._kernels import knn_grid  # deferred: numba kernels

        q = query.detach().to(torch.float64).numpy()
        r = ref.detach().to(torch.float64).numpy()
        return torch.from_numpy(knn_grid(q, r, k))
    return torch.cdist(query, ref).topk(k, dim=-1, largest=False).indices


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, M, K) -> (B, M, K, C) (rows by index_select over the flattened batch: on the CPU
    several times faster than torch.gather with an expanded index)."""
    B, M, K = idx.shape
    if B == 1:  # inference: no batch offsets
        return x[0].index_select(0, idx.reshape(-1)).reshape(1, M, K, x.shape[-1])
    N = x.shape[1]
    flat = (idx + (torch.arange(B, device=idx.device) * N).view(B, 1, 1)).reshape(-1)
    return x.reshape(B * N, -1).index_select(0, flat).reshape(B, M, K, x.shape[-1])


def mlp(sizes: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.LeakyReLU(0.1, inplace=True))  # on its Linear's own output: no copy
    return nn.Sequential(*layers)


class SetConv(nn.Module):
    """FlowNet3D set convolution: max over neighbours of MLP(f_j, x_j - x_i)."""

    def __init__(self, c_in: int, c_out: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.mlp = mlp([c_in + 3, c_out, c_out])

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, nbr: torch.Tensor,
                rel: torch.Tensor | None = None) -> torch.Tensor:
        """rel: the neighbours' offsets (B, N, k, 3) when known (`offsets`)."""
        if rel is None:
            rel = offsets(xyz, nbr)
        x = torch.cat([gather(feats, nbr), rel], -1) if feats.shape[-1] else rel
        return self.mlp(x).amax(dim=2)


def offsets(xyz: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
    """x_j - x_i (B, N, k, 3) of each point's neighbours nbr (B, N, k)."""
    return gather(xyz, nbr) - xyz.unsqueeze(2)


def scatter_mean(x: torch.Tensor, labels: torch.Tensor, n_clusters: int) -> torch.Tensor:
    """Per-cluster means (B, L, C) of x (B, N, C) by labels (B, N)."""
    B, _, C = x.shape
    sums = torch.zeros(B, n_clusters, C, dtype=x.dtype, device=x.device)
    sums.scatter_add_(1, labels.unsqueeze(-1).expand(-1, -1, C), x)
    counts = torch.zeros(B, n_clusters, 1, dtype=x.dtype, device=x.device)
    counts.scatter_add_(1, labels.unsqueeze(-1), torch.ones_like(x[..., :1]))
    return sums / counts.clamp(min=1.0)


class ClusterFeatureGenerator(nn.Module):
    """Eq. 2-3: cluster means of point features and coordinates, two 1x1 convolutions, back to the points."""

    def __init__(self, c_feat: int, c_out: int) -> None:
        super().__init__()
        self.convs = mlp([c_feat + 3, c_out, c_out])

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        n_clusters = int(labels.max().item()) + 1
        cluster = self.convs(torch.cat([scatter_mean(feats, labels, n_clusters),
                                        scatter_mean(xyz, labels, n_clusters)], -1))
        return gather(cluster, labels.unsqueeze(-1)).squeeze(2)


class CostVolume(nn.Module):
    """Eq. 4 + patch-to-patch aggregation (PointPWC-Net): point-to-patch costs weighted by learned weights from
    the offsets, then a weighted sum over the source patch. Also scores each (source point, target neighbour)
    pair as a match (logits over the neighbours)."""

    def __init__(self, c_feat: int, c_cluster: int, c_out: int, k_cost: int, k_patch: int) -> None:
        super().__init__()
        self.k_cost, self.k_patch = k_cost, k_patch
        self.cost = mlp([2 * c_feat + 2 * c_cluster + 3, c_out, c_out])
        self.w_cost = mlp([3, 8, 1], last_act=False)
        self.w_patch = mlp([3, 8, 1], last_act=False)
        self.match = mlp([c_out, c_out // 2, 1], last_act=False)
        # match logits start as a soft nearest neighbour, -d^2 / (2 sigma^2), sigma = 0.3 m (learned)
        self.log_sigma = nn.Parameter(torch.tensor(float(np.log(0.3))))

    def project(self, fs, hs, ft, ht) -> tuple[torch.Tensor, torch.Tensor]:
        """The first cost layer's terms of the source and target points ((B, N, C), (B, T, C)): that layer is
        linear in the concatenation (f_i, f_j, h_i, h_j, x_i - x_j), so its per-point parts are computed once per
        point, not once per pair, and serve every iteration (same parameters and result as applying it to the
        concatenation)."""
        first = self.cost[0]
        c_feat, c_cluster = fs.shape[-1], 0 if hs is None else hs.shape[-1]
        w_fs, w_ft, w_hs, w_ht, _ = first.weight.split([c_feat, c_feat, c_cluster, c_cluster, 3], dim=1)
        a_s, a_t = fs @ w_fs.T + first.bias, ft @ w_ft.T
        if hs is not None:
            a_s, a_t = a_s + hs @ w_hs.T, a_t + ht @ w_ht.T
        return a_s, a_t

    def forward(self, xs, xt, projected, nbr_s) -> tuple[torch.Tensor, ...]:
        """projected: `project`'s per-point terms; nbr_s (B, N, k_patch): each source point's source neighbours
        (rigid motion keeps them). Returns (patch costs (B, N, C), match logits (B, N, K), the K nearest
        target points (B, N, K, 3), squared distance to the nearest target point (B, N))."""
        a_s, a_t = projected
        nbr_t = knn(xs, xt, self.k_cost)  # (B, N, K) target neighbours of each source point
        neighbours = gather(xt, nbr_t)
        rel = xs.unsqueeze(2) - neighbours
        w_rel = self.cost[0].weight[:, -3:]
        cost = a_s.unsqueeze(2) + gather(a_t, nbr_t) + rel @ w_rel.T
        for layer in islice(self.cost, 1, None):  # (B, N, K, C): the rest of the cost MLP
            cost = layer(cost)
        point_cost = (torch.softmax(self.w_cost(rel), dim=2) * cost).sum(2)  # point-to-patch
        patch = (torch.softmax(self.w_patch(offsets(xs, nbr_s)), dim=2) * gather(point_cost, nbr_s)).sum(2)
        d2 = rel.square().sum(-1)  # (B, N, K)
        proximity = -d2 / (2 * torch.exp(2 * self.log_sigma))
        return patch, proximity + self.match(cost).squeeze(-1), neighbours, d2.amin(-1)


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) w x y z (normalised here) -> (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(q.shape[:-1] + (3, 3))


@dataclass
class NetworkOutput:
    R: torch.Tensor  # (B, 3, 3)
    t: torch.Tensor  # (B, 3)
    hidden: torch.Tensor  # (B, D) GRU state to carry to the next step
    features_source: torch.Tensor  # (B, N, C) F of the source (for the feature contrast loss)
    features_target: torch.Tensor
    confidence: torch.Tensor  # (B, N) W
    clusters_source: torch.Tensor | None = None  # (B, N, w) H of the source (its encoding, with F, for reuse)


class RadarOdometryNet(nn.Module):
    def __init__(self, config: NetworkConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or NetworkConfig()
        c.validate()
        w = c.width
        self.conv_small = SetConv(c.feature_dim, w, c.k_small)
        self.conv_large = SetConv(c.feature_dim, 2 * w, c.k_large)
        c_feat = 3 * w
        self.clusters = ClusterFeatureGenerator(c_feat, w) if c.use_clusters else None
        c_motion = 2 * w
        self.cost = CostVolume(c_feat, w if c.use_clusters else 0, c_motion, c.k_cost, c.k_patch)
        self.gru = nn.GRUCell(c_motion, c_motion)
        # Eq. 5's confidence from F and M (and the GRU state), plus the point's own features (Doppler residual,
        # RCS) where the scans have them: cues the registration does not use
        self.confidence = mlp([c_feat + c.feature_dim + 2 * c_motion, w, 1], last_act=False)
        self.log_sigma_confidence = nn.Parameter(torch.tensor(float(np.log(0.5))))
        # with point features, a second prior: a point whose radial velocity disagrees with the scan's ego velocity
        # (its Doppler residual, the first feature: movers, ghosts) starts with a low confidence, like the geometric
        # estimator's Doppler mover check; sigma learned. Without it the trained confidence ranked RadarScenes'
        # road users above the static points (AUROC 0.23-0.55) although the residual alone separates them at
        # 0.90-0.99 (docs/odometry.md)
        self.register_parameter("log_sigma_doppler", nn.Parameter(torch.tensor(float(np.log(DOPPLER_SIGMA))))
                                if c.use_features else None)
        self.rot_head = mlp([2 * c_motion, w, 4], last_act=False)
        self.trans_head = mlp([2 * c_motion, w, 3], last_act=False)
        with torch.no_grad():
            # the regression heads (a residual, off by default) start at the identity
            for head in (self.rot_head, self.trans_head):
                head[-1].weight.zero_()
                head[-1].bias.zero_()
            # the learned match and confidence terms start near zero, not at zero: the untrained network is a soft
            # trimmed ICP, and the gradient still reaches every layer below them from the first step (a zero last
            # layer passes none)
            for head in (self.cost.match, self.confidence):
                head[-1].weight.mul_(INIT_SCALE)
                head[-1].bias.zero_()
            self.rot_head[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))

    @property
    def hidden_size(self) -> int:
        return self.gru.hidden_size

    def encode(self, xyz: torch.Tensor, feats: torch.Tensor, labels: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """F (B, N, 3w), H (B, N, w) and the k_patch nearest neighbours (B, N, k_patch) of one scan; unchanged by
        a translation of the scan (set convolutions on offsets, cluster centroids about the scan's mean), so a
        scan's encoding serves as source and target."""
        c = self.config
        nbr = knn(xyz, xyz, max(c.k_small, c.k_large, c.k_patch))  # nearest first: each size is a prefix
        rel = offsets(xyz, nbr)
        f = torch.cat([self.conv_small(xyz, feats, nbr[..., :c.k_small], rel[:, :, :c.k_small]),
                       self.conv_large(xyz, feats, nbr[..., :c.k_large], rel[:, :, :c.k_large])], -1)
        h = None
        if self.clusters is not None:
            h = self.clusters(xyz - xyz.mean(dim=1, keepdim=True), f, labels)
        return f, h, nbr[..., :c.k_patch]

    def forward(self, source: tuple[torch.Tensor, ...], target: tuple[torch.Tensor, ...],
                hidden: torch.Tensor | None = None, prior: tuple[torch.Tensor, torch.Tensor] | None = None,
                target_encoding: tuple[torch.Tensor, torch.Tensor | None] | None = None,
                source_encoding: tuple[torch.Tensor, torch.Tensor | None, torch.Tensor] | None = None
                ) -> NetworkOutput:
        """source/target: (xyz (B, N, 3), features (B, N, Fd), labels (B, N)); hidden (B, D) or None; prior:
        (R (B, 3, 3), t (B, 3)) a motion guess for this step (e.g. constant velocity), identity when None;
        target_encoding: the target's (F, H) when known (the last step's source encoding, or `gather_encodings`);
        source_encoding: the source's `encode` when known."""
        c = self.config
        xs, fs_in, ls = source
        xt, ft_in, lt = target
        B = xs.shape[0]
        # centre both clouds on the target's mean: the motion is unchanged, the inputs are better scaled
        centre = xt.mean(dim=1, keepdim=True)
        xs, xt = xs - centre, xt - centre
        c0 = centre.squeeze(1)
        if prior is None:
            R = torch.eye(3, dtype=xs.dtype, device=xs.device).expand(B, 3, 3)
            t = torch.zeros(B, 3, dtype=xs.dtype, device=xs.device)
        else:  # the prior about the sensor origin -> about the centre: t_c = t + R c - c
            R = prior[0].to(xs.dtype)
            t = prior[1].to(xs.dtype) + (R @ c0.unsqueeze(-1)).squeeze(-1) - c0
        if hidden is None:
            hidden = torch.zeros(B, self.hidden_size, dtype=xs.dtype, device=xs.device)
        fs, hs, patch = source_encoding if source_encoding is not None else self.encode(xs, fs_in, ls)
        ft, ht = target_encoding if target_encoding is not None else self.encode(xt, ft_in, lt)[:2]
        state = hidden.unsqueeze(1).expand(-1, xs.shape[1], -1)
        projected = self.cost.project(fs, hs, ft, ht)
        doppler_logit = 0.0 if self.log_sigma_doppler is None else \
            -fs_in[..., 0].square() / (2 * torch.exp(2 * self.log_sigma_doppler))
        for _ in range(max(c.iterations, 1)):
            moved = transform(R, t, xs)
            motion, logits, neighbours, d2 = self.cost(moved, xt, projected, patch)
            # Eq. 5 with the GRU state of the sequence as context, plus a prior that starts the confidence like a
            # trimmed ICP (far from any target point: low)
            prior_logit = -d2 / (2 * torch.exp(2 * self.log_sigma_confidence)) + doppler_logit
            logit_w = self.confidence(torch.cat([fs, fs_in, motion, state], -1)).squeeze(-1)
            weights = torch.softmax(logit_w + prior_logit, dim=1)
            if c.iterations == 0:
                break
            # soft correspondence among the target neighbours, then the weighted Kabsch step
            matched = (torch.softmax(logits, dim=-1).unsqueeze(-1) * neighbours).sum(2)
            dR, dt = (planar_kabsch if c.planar else weighted_kabsch)(moved, matched, weights)
            R, t = dR @ R, (dR @ t.unsqueeze(-1)).squeeze(-1) + dt
        hidden = self.gru(motion.amax(dim=1), hidden)  # max-pooled global motion feature, over time
        if c.residual_heads or c.iterations == 0:
            # Eq. 6 heads on sum_i W_i M_hat_i: a residual motion about the centre after the correspondence steps
            m_hat = torch.cat([motion, hidden.unsqueeze(1).expand_as(motion)], -1)
            pooled = (weights.unsqueeze(-1) * m_hat).sum(1)
            q, t_res = self.rot_head(pooled), self.trans_head(pooled)
            if c.planar:  # a yaw and x, y
                q = q * torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=q.dtype, device=q.device)
                t_res = t_res * torch.tensor([1.0, 1.0, 0.0], dtype=q.dtype, device=q.device)
            R_res = quat_to_rotmat(q)
            R, t = R_res @ R, (R_res @ t.unsqueeze(-1)).squeeze(-1) + t_res
        # back to the sensor origin: x' = R (x - c) + t + c  ->  t_origin = t + c - R c
        t = t + c0 - (R @ c0.unsqueeze(-1)).squeeze(-1)
        return NetworkOutput(R, t, hidden, fs, ft, weights, hs)
