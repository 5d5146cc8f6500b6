"""The cluster-aware radar odometry network of the paper (Sec. III-B), sized for a CPU.

Input: two prepared scans (source = current, target = previous), each N points with features and DBSCAN
cluster labels (`prepare_scan`). Point-cluster feature encoder: two set-conv layers (FlowNet3D) at two
neighbourhood sizes, concatenated (F); the cluster feature generator (Eq. 2-3: cluster means of F and of the
coordinates, two 1x1 convolutions, redistributed to the points: H); a cluster-aware cost volume (Eq. 4:
MLP(f_i, f_j, h_i, h_j, x_i - x_j) over the target neighbours of each source point, then aggregated over the
source patch, PointPWC-Net style: M). Ego-motion decoder: max-pooled global motion feature, a GRU cell over time,
per-point confidence W = softmax(Conv(F, M)) (Eq. 5), a quaternion and a translation head on sum_i W_i M_hat_i
(Eq. 6). Output T maps source points into the target frame (the odometry step T_prev_curr).

torch is imported here: import this module only where the learned estimator is used. Nothing runs at import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from super4dr_core.errors import ConfigError

__all__ = ["NetworkConfig", "PreparedScan", "RadarOdometryNet", "batch_scans", "prepare_scan", "quat_to_rotmat"]


@dataclass
class NetworkConfig:
    n_points: int = 256
    use_features: bool = False  # RRV and RCS as point features (the shared VoD bags have xyz only)
    use_clusters: bool = True  # the cluster feature generator and cluster-aware cost volume
    width: int = 32  # channels of the first set-conv scale (the second has twice as many)
    k_small: int = 8  # set-conv neighbourhoods
    k_large: int = 16
    k_cost: int = 12  # target neighbours per source point in the cost volume
    k_patch: int = 8  # source neighbours aggregated per point (patch-to-patch)
    dbscan_eps_m: float = 3.0  # the paper: 3 m and 3 points for VoD
    dbscan_min_samples: int = 3
    min_height_m: float = -3.0
    max_height_m: float = 3.0

    def validate(self) -> None:
        if self.n_points < 16 or self.width < 4:
            raise ConfigError("network: n_points >= 16 and width >= 4")
        if min(self.k_small, self.k_large, self.k_cost, self.k_patch) < 1:
            raise ConfigError("network: neighbourhood sizes must be >= 1")

    @property
    def feature_dim(self) -> int:
        return 2 if self.use_features else 0


@dataclass
class PreparedScan:
    """N points (after the height filter, FPS), their features (N, 2: RRV, RCS, or (N, 0)) and cluster labels
    (N,) in 0..L-1 (DBSCAN noise points are clusters of their own)."""

    xyz: np.ndarray
    features: np.ndarray
    labels: np.ndarray
    stamp_ns: int = 0
    teacher_pose: np.ndarray | None = None  # T_odom_radar of a geometric odometry (training only)


def farthest_point_sampling(xyz: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n points by FPS from a random start; fewer points than n: all, then repeats (random)."""
    m = len(xyz)
    if m <= n:
        extra = rng.choice(m, n - m, replace=True) if m else np.zeros(0, int)
        return np.concatenate([np.arange(m), extra]).astype(np.int64)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = rng.integers(m)
    d = np.linalg.norm(xyz - xyz[chosen[0]], axis=1)
    for k in range(1, n):
        chosen[k] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(xyz - xyz[chosen[k]], axis=1))
    return chosen


def prepare_scan(xyz: np.ndarray, rrv: np.ndarray | None, rcs: np.ndarray | None, config: NetworkConfig,
                 rng: np.random.Generator, stamp_ns: int = 0) -> PreparedScan:
    """Height filter, DBSCAN cluster labels on the raw points, FPS to config.n_points."""
    from sklearn.cluster import DBSCAN

    keep = (xyz[:, 2] >= config.min_height_m) & (xyz[:, 2] <= config.max_height_m)
    pts = np.asarray(xyz[keep], dtype=np.float64)
    if len(pts) == 0:
        pts = np.zeros((1, 3))
        keep = np.zeros(len(xyz), dtype=bool)
    if config.use_features:
        cols = [np.zeros(len(xyz)) if a is None else np.asarray(a, np.float64) for a in (rrv, rcs)]
        feats = np.stack(cols, 1)[keep] if keep.any() else np.zeros((1, 2))
        feats = feats * np.array([0.1, 0.05])  # m/s and dBsm to order 1
    else:
        feats = np.zeros((len(pts), 0))
    labels = DBSCAN(eps=config.dbscan_eps_m, min_samples=config.dbscan_min_samples).fit_predict(pts)
    noise = labels < 0
    labels[noise] = labels.max(initial=-1) + 1 + np.arange(np.count_nonzero(noise))
    idx = farthest_point_sampling(pts, config.n_points, rng)
    _, dense = np.unique(labels[idx], return_inverse=True)
    return PreparedScan(pts[idx].astype(np.float32), feats[idx].astype(np.float32), dense.astype(np.int64),
                        stamp_ns)


def batch_scans(scans: list[PreparedScan], device: torch.device | str = "cpu"
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, N, 3) points, (B, N, Fd) features, (B, N) labels."""
    xyz = torch.as_tensor(np.stack([s.xyz for s in scans]), device=device)
    feats = torch.as_tensor(np.stack([s.features for s in scans]), device=device)
    labels = torch.as_tensor(np.stack([s.labels for s in scans]), device=device)
    return xyz, feats, labels


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, Nq, k) of the k nearest `ref` points of each `query` point."""
    d = torch.cdist(query, ref)
    return d.topk(min(k, ref.shape[1]), dim=-1, largest=False).indices


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, M, K) -> (B, M, K, C)."""
    B, M, K = idx.shape
    flat = idx.reshape(B, M * K)
    return torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1])).reshape(B, M, K, x.shape[-1])


def mlp(sizes: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.LeakyReLU(0.1))
    return nn.Sequential(*layers)


class SetConv(nn.Module):
    """FlowNet3D set convolution: max over neighbours of MLP(f_j, x_j - x_i)."""

    def __init__(self, c_in: int, c_out: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.mlp = mlp([c_in + 3, c_out, c_out])

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
        rel = gather(xyz, nbr) - xyz.unsqueeze(2)
        f = gather(feats, nbr) if feats.shape[-1] else rel[..., :0]
        return self.mlp(torch.cat([f, rel], -1)).max(dim=2).values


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
        return torch.gather(cluster, 1, labels.unsqueeze(-1).expand(-1, -1, cluster.shape[-1]))


class CostVolume(nn.Module):
    """Eq. 4 + patch-to-patch aggregation (PointPWC-Net): point-to-patch costs weighted by learned weights from
    the offsets, then a weighted sum over the source patch."""

    def __init__(self, c_feat: int, c_cluster: int, c_out: int, k_cost: int, k_patch: int) -> None:
        super().__init__()
        self.k_cost, self.k_patch = k_cost, k_patch
        self.cost = mlp([2 * c_feat + 2 * c_cluster + 3, c_out, c_out])
        self.w_cost = mlp([3, 8, 1], last_act=False)
        self.w_patch = mlp([3, 8, 1], last_act=False)

    def forward(self, xs, fs, hs, xt, ft, ht) -> torch.Tensor:
        nbr_t = knn(xs, xt, self.k_cost)  # (B, N, K) target neighbours of each source point
        rel = xs.unsqueeze(2) - gather(xt, nbr_t)
        parts = [fs.unsqueeze(2).expand(-1, -1, nbr_t.shape[-1], -1), gather(ft, nbr_t)]
        if hs is not None:
            parts += [hs.unsqueeze(2).expand(-1, -1, nbr_t.shape[-1], -1), gather(ht, nbr_t)]
        cost = self.cost(torch.cat(parts + [rel], -1))  # (B, N, K, C)
        point_cost = (torch.softmax(self.w_cost(rel), dim=2) * cost).sum(2)  # point-to-patch
        nbr_s = knn(xs, xs, self.k_patch)
        rel_s = gather(xs, nbr_s) - xs.unsqueeze(2)
        return (torch.softmax(self.w_patch(rel_s), dim=2) * gather(point_cost, nbr_s)).sum(2)  # patch-to-patch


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
        self.confidence = mlp([c_feat + c_motion, w, 1], last_act=False)
        self.rot_head = mlp([2 * c_motion, w, 4], last_act=False)
        self.trans_head = mlp([2 * c_motion, w, 3], last_act=False)
        with torch.no_grad():  # start at the identity rotation and no translation
            self.rot_head[-1].weight.mul_(0.01)
            self.rot_head[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))
            self.trans_head[-1].weight.mul_(0.01)
            self.trans_head[-1].bias.zero_()

    @property
    def hidden_size(self) -> int:
        return self.gru.hidden_size

    def encode(self, xyz: torch.Tensor, feats: torch.Tensor, labels: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
        c = self.config
        nbr_small = knn(xyz, xyz, c.k_small)
        nbr_large = knn(xyz, xyz, c.k_large)
        f = torch.cat([self.conv_small(xyz, feats, nbr_small), self.conv_large(xyz, feats, nbr_large)], -1)
        h = self.clusters(xyz, f, labels) if self.clusters is not None else None
        return f, h

    def forward(self, source: tuple[torch.Tensor, ...], target: tuple[torch.Tensor, ...],
                hidden: torch.Tensor | None = None) -> NetworkOutput:
        """source/target: (xyz (B, N, 3), features (B, N, Fd), labels (B, N)); hidden (B, D) or None."""
        xs, fs_in, ls = source
        xt, ft_in, lt = target
        # centre both clouds on the target's mean: the motion is unchanged, the inputs are better scaled
        centre = xt.mean(dim=1, keepdim=True)
        xs, xt = xs - centre, xt - centre
        fs, hs = self.encode(xs, fs_in, ls)
        ft, ht = self.encode(xt, ft_in, lt)
        motion = self.cost(xs, fs, hs, xt, ft, ht)  # (B, N, C)
        g = motion.max(dim=1).values
        hidden = self.gru(g, hidden)
        m_hat = torch.cat([motion, hidden.unsqueeze(1).expand_as(motion)], -1)
        weights = torch.softmax(self.confidence(torch.cat([fs, motion], -1)).squeeze(-1), dim=1)
        pooled = (weights.unsqueeze(-1) * m_hat).sum(1)
        R = quat_to_rotmat(self.rot_head(pooled))
        t_c = self.trans_head(pooled)
        # the heads predict the motion about the centre; back to the sensor origin: t = t_c + c - R c
        c0 = centre.squeeze(1)
        t = t_c + c0 - (R @ c0.unsqueeze(-1)).squeeze(-1)
        return NetworkOutput(R, t, hidden, fs, ft, weights)
