"""The cluster-aware radar odometry network of the paper (Sec. III-B), sized for a CPU.

Input: two prepared scans (source = current, target = previous, or a submap of the last scans: `build_target`),
each with features and DBSCAN cluster labels (`prepare_scan`). Point-cluster feature encoder: two set-conv layers
(FlowNet3D) at two neighbourhood sizes, concatenated (F); the cluster feature generator (Eq. 2-3: cluster means
of F and of the coordinates, two 1x1 convolutions, redistributed to the points: H); a cluster-aware cost volume
(Eq. 4: MLP(f_i, f_j, h_i, h_j, x_i - x_j) over the target neighbours of each source point, then aggregated over
the source patch, PointPWC-Net style: M). Ego-motion decoder: max-pooled global motion feature and a GRU cell
over time, per-point confidence W = softmax(Conv(F, M, GRU state)) (Eq. 5).

Beyond the paper, the pose comes from correspondences rather than from regression alone: starting from a motion
prior (constant velocity), the source is warped, each point soft-matched among its target neighbours by the cost
volume (match logits = -d^2 / 2 sigma^2 + a learned term), and the W-weighted Kabsch step solved (yaw and x, y
for a ground vehicle: `planar`); `iterations` times. The learned terms start at zero, so the untrained network is
a soft trimmed ICP and training refines its matches and weights. The quaternion and translation heads of Eq. 6
(on sum_i W_i M_hat_i) add a residual when `residual_heads` is on (or alone with iterations = 0). Output T maps
source points into the target frame (the odometry step T_prev_curr).

torch is imported here: import this module only where the learned estimator is used. Nothing runs at import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from super4dr_core.errors import ConfigError
from super4dr_core.odometry.losses import transform, weighted_kabsch

__all__ = ["NetworkConfig", "PreparedScan", "RadarOdometryNet", "batch_scans", "build_target", "gather_encodings",
           "prepare_scan", "quat_to_rotmat"]


@dataclass
class NetworkConfig:
    n_points: int = 256
    use_features: bool = False  # RRV and RCS as point features (the shared VoD bags have xyz only)
    use_clusters: bool = True  # the cluster feature generator and cluster-aware cost volume
    width: int = 24  # channels of the first set-conv scale (the second has twice as many)
    k_small: int = 8  # set-conv neighbourhoods
    k_large: int = 16
    k_cost: int = 8  # target neighbours per source point in the cost volume
    k_patch: int = 8  # source neighbours aggregated per point (patch-to-patch)
    # correspondence steps: warp the source by the current estimate (from the motion prior), soft-match it to
    # its target neighbours by the cost volume, solve the confidence-weighted Kabsch step; 0: heads alone
    iterations: int = 2
    # the correspondence steps solve yaw and x, y only (a ground vehicle: a radar's narrow elevation leaves
    # height, pitch and roll weakly observed); those follow the prior and the heads' residual
    planar: bool = True
    # the Eq. 6 regression heads add a residual after the correspondence steps (always used when iterations is
    # 0); off by default: on held-out VoD sequences their per-step noise made the rotation drift (see README)
    residual_heads: bool = False
    # the target: the last `target_scans` scans, posed into the previous scan's frame and sampled (FPS) to
    # `target_points` (a scan-to-submap step; 1: the paper's scan-to-scan, the previous scan as it is)
    target_scans: int = 1
    target_points: int = 1024
    dbscan_eps_m: float = 3.0  # the paper: 3 m and 3 points for VoD
    dbscan_min_samples: int = 3
    min_height_m: float = -3.0
    max_height_m: float = 3.0

    def validate(self) -> None:
        if self.n_points < 16 or self.width < 4:
            raise ConfigError("network: n_points >= 16 and width >= 4")
        if min(self.k_small, self.k_large, self.k_cost, self.k_patch) < 1:
            raise ConfigError("network: neighbourhood sizes must be >= 1")
        if self.iterations < 0:
            raise ConfigError("network: iterations must be >= 0")
        if self.target_scans < 1 or self.target_points < 16:
            raise ConfigError("network: target_scans >= 1 and target_points >= 16")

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


def farthest_point_sampling(xyz: np.ndarray, n: int, rng: np.random.Generator, backend: str = "numba"
                            ) -> np.ndarray:
    """Indices of n points by FPS from a random start, in FPS order (so that every prefix is an FPS sample of
    its own size); fewer points than n: all (in FPS order), then random repeats. backend "numba" (the compiled
    kernel) or "python" (this numpy loop, the reference)."""
    m = len(xyz)
    if m == 0:
        return np.zeros(n, dtype=np.int64) if n else np.zeros(0, np.int64)
    if m < n:  # all points, in FPS order (every prefix is an even sample), then random repeats
        return np.concatenate([farthest_point_sampling(xyz, m, rng, backend),
                               rng.choice(m, n - m, replace=True)]).astype(np.int64)
    first = int(rng.integers(m))
    if backend == "numba":
        from super4dr_core.odometry._kernels import farthest_points

        return farthest_points(np.ascontiguousarray(xyz, dtype=np.float64), n, first)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = first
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


def build_target(scans: list[PreparedScan], poses: list[np.ndarray], config: NetworkConfig,
                 rng: np.random.Generator) -> tuple[PreparedScan, np.ndarray]:
    """The network's target from the last scans (oldest first) and their poses T_odom_scan: every scan moved
    into the last one's frame, cluster labels kept apart per scan, config.target_points points (an equal FPS
    prefix of every scan). Returns it and
    the indices of its points in the scans' concatenated points (to gather their encodings). One scan: that scan
    unchanged (the paper's scan-to-scan target)."""
    if len(scans) == 1:
        return scans[0], np.arange(len(scans[0].xyz))
    from super4dr_core.geometry import invert

    to_last = invert(poses[-1])
    parts, feats, labels = [], [], []
    offset = 0
    for scan, pose in zip(scans, poses):
        T = to_last @ pose
        parts.append(scan.xyz @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32))
        feats.append(scan.features)
        labels.append(scan.labels + offset)
        offset += int(scan.labels.max(initial=-1)) + 1
    # the first target_points / M points of every scan: scans are stored in FPS order, so each prefix is an
    # even sample of its scan (no second FPS over the union)
    xyz = np.concatenate(parts)
    per = -(-config.target_points // len(scans))
    starts = np.cumsum([0] + [len(p) for p in parts[:-1]])
    idx = np.concatenate([start + np.arange(min(per, len(p))) for start, p in zip(starts, parts)])
    if len(idx) < config.target_points:  # short scans: fill from the rest of the points
        rest = np.setdiff1d(np.arange(len(xyz)), idx)
        idx = np.concatenate([idx, rng.choice(rest if len(rest) else idx, config.target_points - len(idx))])
    idx = idx[:config.target_points]
    _, dense = np.unique(np.concatenate(labels)[idx], return_inverse=True)
    target = PreparedScan(xyz[idx].astype(np.float32), np.concatenate(feats)[idx], dense.astype(np.int64),
                          scans[-1].stamp_ns, scans[-1].teacher_pose)
    return target, idx


def gather_encodings(encodings: list[tuple[torch.Tensor, torch.Tensor | None]], idx: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The target's (F, H) from its scans' own encodings ((B, N_j, C) each, oldest first) and the target points'
    indices (B, T) into their concatenation (`build_target`). Each scan is encoded once, in its own frame: the
    encoding is translation-invariant and changes little under the few degrees between nearby scans."""
    f = torch.cat([e[0] for e in encodings], 1)
    f = torch.gather(f, 1, idx.unsqueeze(-1).expand(-1, -1, f.shape[-1]))
    if encodings[0][1] is None:
        return f, None
    h = torch.cat([e[1] for e in encodings], 1)
    return f, torch.gather(h, 1, idx.unsqueeze(-1).expand(-1, -1, h.shape[-1]))


def batch_scans(scans: list[PreparedScan], device: torch.device | str = "cpu"
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B, N, 3) points, (B, N, Fd) features, (B, N) labels."""
    xyz = torch.as_tensor(np.stack([s.xyz for s in scans]), device=device)
    feats = torch.as_tensor(np.stack([s.features for s in scans]), device=device)
    labels = torch.as_tensor(np.stack([s.labels for s in scans]), device=device)
    return xyz, feats, labels


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, Nq, k) of the k nearest `ref` points of each `query` point, nearest first (no gradient: on
    the CPU a numba kernel, elsewhere cdist + topk)."""
    k = min(k, ref.shape[1])
    if query.device.type == "cpu":
        from super4dr_core.odometry._kernels import knn_brute

        q = query.detach().to(torch.float64).numpy()
        r = ref.detach().to(torch.float64).numpy()
        return torch.from_numpy(knn_brute(q, r, k))
    return torch.cdist(query, ref).topk(k, dim=-1, largest=False).indices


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

    def forward(self, xs, fs, hs, xt, ft, ht, nbr_s) -> tuple[torch.Tensor, ...]:
        """nbr_s (B, N, k_patch): each source point's source neighbours (rigid motion keeps them). Returns (patch
        costs (B, N, C), match logits (B, N, K), target neighbour indices (B, N, K), squared distance to the
        nearest target point (B, N))."""
        nbr_t = knn(xs, xt, self.k_cost)  # (B, N, K) target neighbours of each source point
        rel = xs.unsqueeze(2) - gather(xt, nbr_t)
        parts = [fs.unsqueeze(2).expand(-1, -1, nbr_t.shape[-1], -1), gather(ft, nbr_t)]
        if hs is not None:
            parts += [hs.unsqueeze(2).expand(-1, -1, nbr_t.shape[-1], -1), gather(ht, nbr_t)]
        cost = self.cost(torch.cat(parts + [rel], -1))  # (B, N, K, C)
        point_cost = (torch.softmax(self.w_cost(rel), dim=2) * cost).sum(2)  # point-to-patch
        rel_s = gather(xs, nbr_s) - xs.unsqueeze(2)
        patch = (torch.softmax(self.w_patch(rel_s), dim=2) * gather(point_cost, nbr_s)).sum(2)  # patch-to-patch
        d2 = rel.square().sum(-1)  # (B, N, K)
        proximity = -d2 / (2 * torch.exp(2 * self.log_sigma))
        return patch, proximity + self.match(cost).squeeze(-1), nbr_t, d2.min(-1).values


def planar_kabsch(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Weighted Kabsch about z: R (B, 3, 3) a yaw, t (B, 3) with t_z = 0, minimising the weighted squared xy
    distances of R src + t to dst (closed form: yaw = atan2 of the cross-covariance's skew over its trace)."""
    w = w / w.sum(-1, keepdim=True).clamp(min=1e-12)
    a, b = src[..., :2], dst[..., :2]
    mu_a, mu_b = (w.unsqueeze(-1) * a).sum(1), (w.unsqueeze(-1) * b).sum(1)
    H = torch.einsum("bn,bni,bnj->bij", w, a - mu_a.unsqueeze(1), b - mu_b.unsqueeze(1))
    yaw = torch.atan2(H[:, 0, 1] - H[:, 1, 0], H[:, 0, 0] + H[:, 1, 1])
    c, s = torch.cos(yaw), torch.sin(yaw)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    R = torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(-1, 3, 3)
    t2 = mu_b - (R[:, :2, :2] @ mu_a.unsqueeze(-1)).squeeze(-1)
    return R, torch.cat([t2, zero.unsqueeze(-1)], -1)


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
        self.confidence = mlp([c_feat + 2 * c_motion, w, 1], last_act=False)
        self.log_sigma_confidence = nn.Parameter(torch.tensor(float(np.log(0.5))))
        self.rot_head = mlp([2 * c_motion, w, 4], last_act=False)
        self.trans_head = mlp([2 * c_motion, w, 3], last_act=False)
        with torch.no_grad():  # start as a soft trimmed ICP: learned terms zero, heads at the identity
            for head in (self.rot_head, self.trans_head, self.cost.match, self.confidence):
                head[-1].weight.zero_()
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
        f = torch.cat([self.conv_small(xyz, feats, nbr[..., :c.k_small]),
                       self.conv_large(xyz, feats, nbr[..., :c.k_large])], -1)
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
        for _ in range(max(c.iterations, 1)):
            moved = transform(R, t, xs)
            motion, logits, nbr, d2 = self.cost(moved, fs, hs, xt, ft, ht, patch)
            # Eq. 5 with the GRU state of the sequence as context, plus a prior that starts the confidence like a
            # trimmed ICP (far from any target point: low)
            prior_logit = -d2 / (2 * torch.exp(2 * self.log_sigma_confidence))
            logit_w = self.confidence(torch.cat([fs, motion, state], -1)).squeeze(-1)
            weights = torch.softmax(logit_w + prior_logit, dim=1)
            if c.iterations == 0:
                break
            # soft correspondence among the target neighbours, then the weighted Kabsch step
            matched = (torch.softmax(logits, dim=-1).unsqueeze(-1) * gather(xt, nbr)).sum(2)
            dR, dt = (planar_kabsch if c.planar else weighted_kabsch)(moved, matched, weights)
            R, t = dR @ R, (dR @ t.unsqueeze(-1)).squeeze(-1) + dt
        hidden = self.gru(motion.max(dim=1).values, hidden)  # max-pooled global motion feature, over time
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
