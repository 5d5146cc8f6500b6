"""The learned estimator at inference: the network's step T_prev_curr scan by scan, GRU state carried.

Imports torch (through the network): only loaded when a model is configured.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from super4dr_core.odometry.config import ModelConfig
from super4dr_core.odometry.scans import build_target, prepare_scan
from super4dr_core.types import RadarScan

__all__ = ["LearnedMotion"]


class LearnedMotion:
    """Scan-by-scan inference of a trained network (`from_network` for one already loaded)."""

    def __init__(self, config: ModelConfig) -> None:
        import torch  # deferred: torch

        from super4dr_core.odometry.checkpoint import load_checkpoint  # deferred: torch

        if config.threads:
            torch.set_num_threads(config.threads)
        net, checkpoint = load_checkpoint(config.path)
        self._setup(net, checkpoint)

    @classmethod
    def from_network(cls, net) -> LearnedMotion:
        """Inference with a network in memory (e.g. validation during training)."""
        self = cls.__new__(cls)
        self._setup(net, None)
        return self

    def _setup(self, net, checkpoint: dict | None) -> None:
        import torch  # deferred: torch

        self.net, self.checkpoint = net, checkpoint
        self._torch = torch
        self.reset()

    def reset(self) -> None:
        # (PreparedScan, T_odom_scan, its (F, H) encoding)
        self._history: deque = deque(maxlen=self.net.config.target_scans)
        self._last: np.ndarray | None = None
        self._hidden = None
        self._rng = np.random.default_rng(0)
        self.last_confidence: np.ndarray | None = None

    def step(self, scan: RadarScan, prior: np.ndarray | None = None, velocity_mps: np.ndarray | None = None
             ) -> np.ndarray:
        """T_prev_curr (4, 4) from the previous scan to this one, starting from `prior` (a motion guess, e.g.
        constant velocity; None: the network's last step); identity for the first. The target is built from
        the last scans posed by the network's own steps. `velocity_mps`: the sensor's ego velocity, when known,
        for the Doppler residual feature (otherwise estimated from this scan alone)."""
        cur = prepare_scan(scan.xyz, scan.rrv, scan.rcs, self.net.config, self._rng, scan.stamp_ns, velocity_mps)
        return self.step_prepared(cur, prior)

    def step_prepared(self, cur, prior: np.ndarray | None = None) -> np.ndarray:
        """`step` for a scan already through `prepare_scan` (a PreparedScan)."""
        from super4dr_core.odometry.network import batch_scans, gather_encodings  # deferred: torch

        torch = self._torch
        T = np.eye(4)
        with torch.inference_mode():
            if not self._history:  # the first scan: only encoded, for the next step's target
                self._history.append((cur, T, self.net.encode(*batch_scans([cur]))[:2]))
                return T
            guess = self._last if prior is None else prior
            guess_t = None if guess is None else (torch.as_tensor(guess[None, :3, :3], dtype=torch.float32),
                                                   torch.as_tensor(guess[None, :3, 3], dtype=torch.float32))
            scans, poses, encodings = zip(*self._history)
            target, idx = build_target(list(scans), list(poses), self.net.config, self._rng)
            encoding = gather_encodings(list(encodings), torch.from_numpy(idx)[None])
            out = self.net(batch_scans([cur]), batch_scans([target]), self._hidden, guess_t, encoding)
        self._hidden = out.hidden
        self.last_confidence = out.confidence[0].numpy()  # W of the scan's points (PreparedScan order)
        T[:3, :3] = out.R[0].double().numpy()
        T[:3, 3] = out.t[0].double().numpy()
        u, _, vt = np.linalg.svd(T[:3, :3])  # float32 -> exactly orthonormal
        T[:3, :3] = u @ vt
        self._last = T
        self._history.append((cur, poses[-1] @ T, (out.features_source, out.clusters_source)))
        return T
