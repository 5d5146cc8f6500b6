"""One optimization job in a worker thread: spool in, output folder out, progress readable at any time.

The map-optimizer node starts one per `~/optimize` call; the thread only reads the spool (a snapshot of the
keyframes and scans present when it starts), so gathering goes on while it runs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from copy import deepcopy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from super4dr_core.errors import Super4DRError
from super4dr_core.mapping.config import MapOptimizerConfig
from super4dr_core.mapping.optimizer import Progress
from super4dr_core.mapping.spool import KeyframeSpool

__all__ = ["JobStatus", "MapJob"]

log = logging.getLogger(__name__)


@dataclass
class JobStatus:
    job_id: str
    state: str = "starting"  # starting, loading, optimizing, exporting, done, cancelled, failed
    iteration: int = 0
    iterations: int = 0
    loss: float = float("nan")
    psnr_db: float = float("nan")
    gaussians: int = 0
    its_per_s: float = 0.0
    eta_s: float = float("nan")
    elapsed_s: float = 0.0
    keyframes: int = 0
    radar_points: int = 0
    message: str = ""
    output_dir: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class MapJob:
    """`MapJob(...).start()`; `status()` any time; `cancel()` stops it at the next iteration (what it has is
    still exported); `result` holds the dense map and metrics once `finished`."""

    def __init__(self, job_id: str, spool: KeyframeSpool, config: MapOptimizerConfig, out_dir: str | Path, *,
                 voxel_size_m: float = 0.3, max_keyframes: int = 0,
                 prepare: Callable[[], None] | None = None) -> None:
        """`prepare`: called first in the job's thread (the node passes the render kernels' warm-up, which
        compiles them on a first start after an install that skipped `make setup`'s)."""
        self.job_id = job_id
        self.prepare = prepare
        self.spool = spool
        self.config = deepcopy(config)
        self.out_dir = Path(out_dir)
        self.voxel_size_m = voxel_size_m
        self.max_keyframes = max_keyframes
        self._status = JobStatus(job_id, iterations=config.iterations, output_dir=str(self.out_dir))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"map-job-{job_id}", daemon=True)
        self._t0 = 0.0
        self.dense_points: np.ndarray | None = None
        self.dense_colors: np.ndarray | None = None
        self.metrics: dict[str, Any] | None = None

    def start(self) -> MapJob:
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._stop.set()

    @property
    def finished(self) -> bool:
        return self._status.state in ("done", "cancelled", "failed")

    def join(self, timeout_s: float | None = None) -> bool:
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def status(self) -> JobStatus:
        with self._lock:
            st = JobStatus(**self._status.as_dict())
        st.elapsed_s = time.monotonic() - self._t0 if self._t0 else 0.0
        return st

    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self._status, k, v)

    def _progress(self, p: Progress) -> None:
        self._set(iteration=p.iteration, loss=p.loss, psnr_db=p.psnr, gaussians=p.gaussians, its_per_s=p.its_per_s,
                  eta_s=p.eta_s)

    def _run(self) -> None:
        from super4dr_core.mapping.run import optimize_and_export  # deferred: torch

        try:
            self._set(state="loading")
            if self.prepare is not None:
                self.prepare()
            inp = self.spool.load(voxel_size_m=self.voxel_size_m, max_keyframes=self.max_keyframes)
            self._set(state="optimizing", keyframes=len(inp.keyframes), radar_points=len(inp.points))
            log.info("job %s: %d keyframes, %d radar points", self.job_id, len(inp.keyframes), len(inp.points))
            metrics, result = optimize_and_export(inp, self.config, self.out_dir, progress=self._progress,
                                                  should_stop=self._stop.is_set)
            self.dense_points, self.dense_colors = result.dense_points, result.dense_colors
            self.metrics = metrics
            cancelled = bool(metrics.get("cancelled"))
            written = ", ".join(sorted(p.name for p in self.out_dir.iterdir() if p.is_file()))
            self._set(state="cancelled" if cancelled else "done",
                      message=f"{'cancelled; ' if cancelled else ''}{len(self.dense_points)} map points in "
                              f"{self.out_dir}: {written}")
        except (Super4DRError, OSError, ValueError, RuntimeError) as err:
            log.error("job %s failed: %s", self.job_id, err)
            self._set(state="failed", message=str(err))
