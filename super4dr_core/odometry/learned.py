"""The learned estimator at inference: the network's step T_prev_curr scan by scan, GRU state carried.

Imports torch (through the network): only loaded when a model is configured.
"""

from __future__ import annotations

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
        self._prev = None
        self._hidden = None
        self._rng = np.random.default_rng(0)

    def step(self, scan: RadarScan) -> np.ndarray:
        """T_prev_curr (4, 4) from the previous scan to this one; identity for the first."""
        from super4dr_core.odometry.network import batch_scans, prepare_scan

        cur = prepare_scan(scan.xyz, scan.rrv, scan.rcs, self.net.config, self._rng, scan.stamp_ns)
        T = np.eye(4)
        if self._prev is not None:
            with self._torch.no_grad():
                out = self.net(batch_scans([cur]), batch_scans([self._prev]), self._hidden)
            self._hidden = out.hidden
            T[:3, :3] = out.R[0].double().numpy()
            T[:3, 3] = out.t[0].double().numpy()
            u, _, vt = np.linalg.svd(T[:3, :3])  # float32 -> exactly orthonormal
            T[:3, :3] = u @ vt
        self._prev = cur
        return T
