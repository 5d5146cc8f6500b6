"""Self-supervised training of the odometry network from bags (no labels: ground truth, where a validation bag
has it, is only used to report t_rel / r_rel after each epoch).

Sequences are cut into segments of `segment_length` scans (L_cm needs three steps); a batch holds
`batch_size` segments; each segment runs step by step with the GRU state carried; augmentation by reversed
segments and one random translation (+-1 m per axis) per segment. Adam, lr 1e-3, x0.9 per epoch. Checkpoints hold
only tensors and plain types (`torch.load(..., weights_only=True)` reads them); `resume` continues one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from super4dr_core.errors import ConfigError
from super4dr_core.eval.training_curve import curve_path, plot_training_curve
from super4dr_core.eval.trajectory import evaluate_odometry
from super4dr_core.io.bags import BagReader
from super4dr_core.odometry.checkpoint import build_checkpoint, read_checkpoint
from super4dr_core.odometry.config import NetworkConfig
from super4dr_core.odometry.losses import LossConfig, SelfSupervisedObjective
from super4dr_core.odometry.network import RadarOdometryNet, batch_scans, gather_encodings
from super4dr_core.odometry.scans import PreparedScan, build_target, prepare_scan
from super4dr_core.odometry.teacher import TeacherConfig, teacher_poses
from super4dr_core.types import Trajectory

__all__ = ["Sequence", "TrainConfig", "best_checkpoint_path", "load_sequence", "prepare_sequence", "save_untrained",
           "teacher_of", "train"]

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    epochs: int = 20
    batch_size: int = 8
    segment_length: int = 5
    segment_stride: int = 2
    lr: float = 1e-3
    lr_decay: float = 0.9
    translation_aug_m: float = 1.0
    reverse_prob: float = 0.5
    seed: int = 0
    threads: int = 0  # torch threads (0: torch's default)
    # with validation sequences: stop after this many epochs without a better validation t_rel (0: never) and
    # write the best epoch's checkpoint beside the last one (<out>.best.pt)
    patience: int = 0
    network: NetworkConfig = field(default_factory=NetworkConfig)
    losses: LossConfig = field(default_factory=LossConfig)
    # the geometric odometry's poses of the training sequences (L_tg's steps, the submap targets' poses)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)

    def validate(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.segment_length < 2 or self.segment_stride < 1:
            raise ConfigError("train: epochs, batch_size >= 1, segment_length >= 2, segment_stride >= 1")


@dataclass
class Sequence:
    name: str
    scans: list[PreparedScan]
    gt: object | None = None  # Trajectory of the ground truth, only for validation


def prepare_sequence(name: str, scans: Iterable, config: NetworkConfig, *, gt=None, seed: int = 0,
                     teacher: TeacherConfig | bool = False) -> Sequence:
    """Prepare radar scans (RadarScan, in time order: height filter, DBSCAN, FPS) into a Sequence; with
    `teacher` (True: the default TeacherConfig, causal), the geometric odometry's pose of every scan (for L_tg and
    the submap targets, no labels). `gt` (a Trajectory) is only for validation."""
    rng = np.random.default_rng(seed)
    scans = list(scans)
    prepared = [prepare_scan(s.xyz, s.rrv, s.rcs, config, rng, s.stamp_ns) for s in scans]
    if teacher is not False:
        poses = teacher_poses(scans, TeacherConfig() if teacher is True else teacher)
        for p, pose in zip(prepared, poses, strict=True):
            p.teacher_pose = pose
    return Sequence(name, prepared, gt)


def load_sequence(bag: str | Path, config: NetworkConfig, *, topic: str = "/radar/points",
                  gt_topic: str | None = "/ground_truth/odom", seed: int = 0,
                  teacher: TeacherConfig | bool = False) -> Sequence:
    """`prepare_sequence` of every scan of a bag, with the bag's ground truth when it has one (validation only)."""
    with BagReader(bag) as reader:
        gt = None
        if gt_topic and gt_topic in {t.name for t in reader.topics()}:
            gt = Trajectory(*reader.odometry(gt_topic))
        return prepare_sequence(Path(bag).name, reader.radar_scans(topic), config, gt=gt, seed=seed, teacher=teacher)


def teacher_of(config: TrainConfig) -> TeacherConfig | bool:
    """What `load_sequence(teacher=...)` needs for this training: its TeacherConfig when it uses the geometric
    odometry's poses of every scan (the L_tg teacher, posing submap targets; no labels either way), else False."""
    needed = config.losses.teacher == "odometry" or config.network.target_scans > 1
    return config.teacher if needed else False


def _segments(seqs: list[Sequence], length: int, stride: int) -> list[tuple[int, int]]:
    return [(i, s) for i, seq in enumerate(seqs) for s in range(0, len(seq.scans) - length + 1, stride)]


def _augment(frames: list[PreparedScan], rng: np.random.Generator, cfg: TrainConfig) -> list[PreparedScan]:
    if rng.random() < cfg.reverse_prob:
        frames = frames[::-1]
    shift = rng.uniform(-cfg.translation_aug_m, cfg.translation_aug_m, 3).astype(np.float32)
    # points x + shift in every frame = every frame moved by -shift: teacher poses P Tr(-shift)
    back = np.eye(4)
    back[:3, 3] = -shift
    return [PreparedScan(f.xyz + shift, f.features, f.labels, f.stamp_ns,
                         None if f.teacher_pose is None else f.teacher_pose @ back) for f in frames]


def _teacher_steps(prev: list[PreparedScan], cur: list[PreparedScan]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(R, t) of the teacher's step T_prev_cur for a batch, when every frame has a teacher pose."""
    if any(p.teacher_pose is None for p in prev + cur):
        return None
    steps = np.stack([np.linalg.inv(a.teacher_pose) @ b.teacher_pose for a, b in zip(prev, cur)])
    return (torch.as_tensor(steps[:, :3, :3], dtype=torch.float32),
            torch.as_tensor(steps[:, :3, 3], dtype=torch.float32))


def _window(config: TrainConfig) -> int:
    """Scans per training window: the segment plus the history the first step's target needs."""
    return config.segment_length + config.network.target_scans - 1


def run_segment_batch(net: RadarOdometryNet, objective: SelfSupervisedObjective, batch: list[list[PreparedScan]],
                      epoch: int, rng: np.random.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of a batch of windows (each a list of scans in time order), GRU carried along each window. With
    M = target_scans, step k (k >= M) registers scan k to the target of scans k-M..k-1, posed by their teacher
    poses (the geometric odometry: no labels)."""
    M = net.config.target_scans
    W = len(batch[0])
    rng = rng if rng is not None else np.random.default_rng(0)
    frames = [batch_scans([seg[k] for seg in batch]) for k in range(W)]
    encodings = [net.encode(*frame) for frame in frames]  # each scan once, as source and in targets
    hidden = None
    prior = None  # the first step starts from no motion, the others from the last prediction (constant velocity)
    total = torch.zeros(())
    sums: dict[str, float] = {}
    Rs, ts = [], []
    L = W - M + 1
    for k in range(M, W):
        src = frames[k]
        targets = [build_target(seg[k - M:k], [f.teacher_pose for f in seg[k - M:k]], net.config, rng)
                   for seg in batch]
        tgt = batch_scans([t for t, _ in targets])
        idx = torch.as_tensor(np.stack([i for _, i in targets]))
        out = net(src, tgt, hidden, prior, gather_encodings([e[:2] for e in encodings[k - M:k]], idx),
                  encodings[k])
        hidden = out.hidden
        prior = (out.R.detach(), out.t.detach())
        teacher = _teacher_steps([seg[k - 1] for seg in batch], [seg[k] for seg in batch])
        loss, terms = objective.pair(out.R, out.t, src[0], tgt[0], out.features_source, out.features_target,
                                     src[2], tgt[2], teacher)
        total = total + loss / (L - 1)
        for name, v in terms.items():
            sums[name] = sums.get(name, 0.0) + v / (L - 1)
        Rs.append(out.R)
        ts.append(out.t)
    cm, cm_terms = objective.segment(Rs, ts, epoch)
    sums.update(cm_terms)
    return total + cm, sums


def infer_sequence(net: RadarOdometryNet, scans: list[PreparedScan]) -> np.ndarray:
    """Poses (K, 4, 4) of a whole sequence, first = identity, as the learned estimator runs it (GRU state
    carried, each step from the last one, targets posed by the network's own steps)."""
    from super4dr_core.odometry.learned import LearnedMotion  # deferred: the network (torch)

    net.eval()
    motion = LearnedMotion.from_network(net)
    poses = [np.eye(4)]
    for k, scan in enumerate(scans):
        step = motion.step_prepared(scan)
        if k:
            poses.append(poses[-1] @ step)
    return np.asarray(poses)


def validate_sequences(net: RadarOdometryNet, seqs: list[Sequence]) -> dict[str, float]:
    """Mean t_rel, r_rel over the sequences with ground truth."""
    t_rel, r_rel = [], []
    for seq in seqs:
        if seq.gt is None:
            continue
        est = Trajectory(np.array([s.stamp_ns for s in seq.scans], dtype=np.int64), infer_sequence(net, seq.scans))
        m = evaluate_odometry(seq.gt, est)
        t_rel.append(m.t_rel)
        r_rel.append(m.r_rel)
    return {"t_rel": float(np.mean(t_rel)), "r_rel": float(np.mean(r_rel))} if t_rel else {}


def save_untrained(config: TrainConfig, out: str | Path) -> None:
    """Write the network as initialised (seeded; its learned terms at zero: a soft trimmed ICP) as a checkpoint,
    the reference of what training adds."""
    torch.manual_seed(config.seed)
    net = RadarOdometryNet(config.network)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.lr_decay)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    torch.save(build_checkpoint(net, optimizer, scheduler, config, -1, []), out)


def train(train_seqs: list[Sequence], config: TrainConfig, out: str | Path, *, val_seqs: list[Sequence] = (),
          resume: bool = False, progress: bool = False) -> list[dict]:
    """Train and write the checkpoint to `out` after every epoch, and the curve of the run so far beside it
    (`<out stem>.curve.png`: every loss term per batch, validation t_rel / r_rel per epoch); returns the
    per-epoch history (each epoch's terms also per batch, under "batches")."""
    config.validate()
    torch.manual_seed(config.seed)
    if config.threads:
        torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    net = RadarOdometryNet(config.network)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.lr_decay)
    objective = SelfSupervisedObjective(config.losses)
    history: list[dict] = []
    start = 0
    out = Path(out)
    if resume and out.exists():
        ckpt = read_checkpoint(out)
        net.load_state_dict(ckpt["state_dict"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        history, start = list(ckpt["history"]), int(ckpt["epoch"]) + 1
        rng = np.random.default_rng([config.seed, start])
        log.info("resuming %s at epoch %d", out, start)
    window = _window(config)
    segments = _segments(train_seqs, window, config.segment_stride)
    if not segments:
        raise ConfigError(f"no training windows of {window} scans in the given sequences")
    if config.network.target_scans > 1 and any(s.teacher_pose is None for q in train_seqs for s in q.scans):
        raise ConfigError("network.target_scans > 1 poses its targets by the geometric odometry: load the "
                          "training sequences with teacher=True")
    out.parent.mkdir(parents=True, exist_ok=True)
    for epoch in range(start, config.epochs):
        net.train()
        order = rng.permutation(len(segments))
        t0 = time.perf_counter()
        sums: dict[str, float] = {}
        trace: dict[str, list[float]] = {}  # every batch's terms, for the training curve
        n_batches = 0
        bar = tqdm(range(0, len(order), config.batch_size), desc=f"epoch {epoch + 1}/{config.epochs}",
                   unit="batch", disable=not progress)
        for b0 in bar:
            batch = []
            for j in order[b0:b0 + config.batch_size]:
                seq_i, s = segments[j]
                batch.append(_augment(train_seqs[seq_i].scans[s:s + window], rng, config))
            loss, terms = run_segment_batch(net, objective, batch, epoch, rng)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            optimizer.step()
            terms["loss"] = float(loss.detach())
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
                trace.setdefault(k, []).append(float(v))
            n_batches += 1
            bar.set_postfix({k: f"{v / n_batches:.3f}" for k, v in sums.items()})
        scheduler.step()
        record = {"epoch": epoch, "seconds": time.perf_counter() - t0,
                  **{k: v / max(n_batches, 1) for k, v in sums.items()}, "batches": trace}
        if val_seqs:
            record.update({f"val_{k}": v for k, v in validate_sequences(net, list(val_seqs)).items()})
        history.append(record)
        log.info("epoch %d: %s", epoch, {k: v for k, v in record.items() if k != "batches"})
        ckpt = build_checkpoint(net, optimizer, scheduler, config, epoch, history)
        torch.save(ckpt, out)
        plot_training_curve(history, curve_path(out))
        if "val_t_rel" in record:
            scores = [h["val_t_rel"] for h in history if "val_t_rel" in h]
            if record["val_t_rel"] <= min(scores):
                torch.save(ckpt, best_checkpoint_path(out))
            elif config.patience and len(scores) - 1 - int(np.argmin(scores)) >= config.patience:
                log.info("no better validation t_rel for %d epochs: stopping", config.patience)
                break
    return history


def best_checkpoint_path(out: str | Path) -> Path:
    """Where `train` keeps the checkpoint of the epoch with the best validation t_rel."""
    out = Path(out)
    return out.with_name(out.stem + ".best" + out.suffix)
