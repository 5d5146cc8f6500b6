"""The learned estimator at inference: the network's step T_prev_curr scan by scan, GRU state carried.

Imports torch (through the network): only loaded when a model is configured.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from super4dr_core.odometry.config import ModelConfig
from super4dr_core.types import RadarScan

__all__ = ["LearnedMotion"]


class LearnedMotion:
    def __init__(self, config: ModelConfig) -> None:
        import torch

        from super4dr_core.odometry.train import load_checkpoint

        self.config = config
        if config.threads:
            torch.set_num_threads(config.threads)
        self.net, self.checkpoint = load_checkpoint(config.path)
        self._torch = torch
        self.reset()

    def reset(self) -> None:
        # (PreparedScan, T_odom_scan, its (F, H) encoding)
        self._history: deque = deque(maxlen=self.net.config.target_scans)
        self._last: np.ndarray | None = None
        self._hidden = None
        self._encoding = None  # the last scan's (F, H)
        self._rng = np.random.default_rng(0)

    def step(self, scan: RadarScan, prior: np.ndarray | None = None) -> np.ndarray:
        """T_prev_curr (4, 4) from the previous scan to this one, starting from `prior` (a motion guess, e.g.
        constant velocity; None: the network's last step); identity for the first. The target is built from
        the last scans posed by the network's own steps."""
        from super4dr_core.odometry.network import batch_scans, build_target, gather_encodings, prepare_scan

        config = self.net.config
        cur = prepare_scan(scan.xyz, scan.rrv, scan.rcs, config, self._rng, scan.stamp_ns)
        T = np.eye(4)
        if self._history:
            torch = self._torch
            guess = self._last if prior is None else prior
            guess_t = None if guess is None else (torch.as_tensor(guess[None, :3, :3], dtype=torch.float32),
                                                   torch.as_tensor(guess[None, :3, 3], dtype=torch.float32))
            scans, poses, encodings = zip(*self._history)
            target, idx = build_target(list(scans), list(poses), config, self._rng)
            encoding = gather_encodings(list(encodings), torch.from_numpy(idx)[None])
            with torch.no_grad():
                out = self.net(batch_scans([cur]), batch_scans([target]), self._hidden, guess_t, encoding)
            self._hidden = out.hidden
            self._encoding = (out.features_source, out.clusters_source)
            T[:3, :3] = out.R[0].double().numpy()
            T[:3, 3] = out.t[0].double().numpy()
            u, _, vt = np.linalg.svd(T[:3, :3])  # float32 -> exactly orthonormal
            T[:3, :3] = u @ vt
            self._last = T
        if self._history:
            pose = self._history[-1][1] @ T
        else:  # the first scan: encode it for the next step's target
            pose = np.eye(4)
            with self._torch.no_grad():
                xyz, feats, labels = batch_scans([cur])
                self._encoding = self.net.encode(xyz, feats, labels)[:2]
        self._history.append((cur, pose, self._encoding))
        return T
