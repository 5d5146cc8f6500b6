"""Compile the numba kernels ahead of use, into numba's on-disk cache beside the installed modules.

numba compiles a `cache=True` kernel on its first call and stores it in the module's `__pycache__`; a later
process loads it in milliseconds. The first call on a fresh install takes 10 s to 2 min per kernel set, which must not
happen inside a node's start-up: `make setup` runs `super4dr warm-up` after installing the package, and the nodes
call `warm_up(["odometry"])` after they have advertised their topics (a no-op load when the cache is warm).

Each set is warmed by running the real code path on tiny inputs, so that exactly the signatures (dtypes, array
layouts) used at run time are compiled.
"""

from __future__ import annotations

import importlib
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["KERNEL_SETS", "kernel_dispatchers", "kernels_cached", "warm_up"]


def _odometry() -> None:
    # deferred: loading the kernels (compiling them on a first start) is what a warm-up does, set by set
    from super4dr_core.odometry import _kernels
    from super4dr_core.odometry.nn_grid import build_grid, query_grid

    rng = np.random.default_rng(0)
    pts = rng.uniform(-5.0, 5.0, (64, 3))
    grid = build_grid(pts, 1.0)
    query_grid(grid, pts[:8], 1.0)
    _kernels.icp(pts[:16], grid.points, grid.cell_start, grid.origin, grid.cell_m, grid.dims, np.eye(4),
                 1.0, 1, 0.01, 3)
    _kernels.farthest_points(pts, 8, 0)  # the learned estimator's sampling and neighbour search
    _kernels.knn_grid(pts[None, :8], pts[None], 4)
    _kernels.knn_brute(pts[None, :8], pts[None], 4)  # its reference: every kernel of the set is cached
    _kernels.dbscan(pts, 3.0, 3)  # its cluster labels
    cols = np.ascontiguousarray(pts.T)  # the Doppler ego velocity's RANSAC and refinement
    _kernels.doppler_fit(cols, cols[0].copy(), pts[:9].reshape(3, 3, 3), pts[:3], 0.5, 1)
    for dtype in (np.float32, np.float64):  # the point budget's voxels, on scans of either precision
        _kernels.voxel_first(pts.astype(dtype), dtype(0.5))
    _odometry_pipeline(rng)


def _odometry_pipeline(rng: np.random.Generator, scans: int = 8) -> None:
    """The geometric odometry's own path over a few scans of a random static scene: the signatures that only its
    state makes compile here too (the local map's window is a read-only float64 view, a type of its own to numba,
    first handed to the grid kernels at the fifth scan: compiled there, it stalled a cold node by seconds)."""
    # deferred: the pipeline, only when the odometry set is warmed up
    from super4dr_core.pipeline import OdometryPipeline
    from super4dr_core.types import RadarScan

    world = rng.uniform((-10.0, -15.0, -1.0), (60.0, 15.0, 3.0), (3000, 3))
    pipeline = OdometryPipeline()
    velocity = np.array([5.0, 0.0, 0.0])  # m/s along x, one scan each 0.1 s
    for k in range(scans):
        xyz = world - velocity * 0.1 * k
        xyz = xyz[(xyz[:, 0] > 0.5) & (np.linalg.norm(xyz, axis=1) < 50.0)]
        rrv = -(xyz @ velocity) / np.linalg.norm(xyz, axis=1)  # static points seen from the moving radar
        pipeline.process(RadarScan(stamp_ns=(k + 1) * 100_000_000, frame_id="radar", xyz=xyz, rrv=rrv,
                                   rcs=np.full(len(xyz), 10.0)))


def _render() -> None:
    # deferred: torch and the render kernels, only when this set is warmed up
    import torch

    from super4dr_core.mapping.render import Camera, render

    for dtype in (torch.float32, torch.float64):  # the optimizer runs float32, the tests float64
        g = torch.Generator().manual_seed(0)
        n = 8
        means = (torch.randn(n, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 4.0])).to(dtype)
        params = [means, torch.randn(n, 4, generator=g).to(dtype), torch.full((n, 3), 0.2, dtype=dtype),
                  torch.full((n,), 0.5, dtype=dtype), torch.rand(n, 3, generator=g).to(dtype)]
        params = [p.requires_grad_(True) for p in params]
        camera = Camera(np.array([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]]), np.eye(4), 16, 12)
        out = render(*params, camera, backend="numba")
        (out.rgb.sum() + out.depth.sum() + out.normal.sum() + out.alpha.sum()).backward()


def _simulator() -> None:
    # deferred: the simulator's kernels, only when this set is warmed up
    from super4dr_core.sim.config import CameraConfig, SimConfig
    from super4dr_core.sim.record import record

    with tempfile.TemporaryDirectory() as tmp:
        record(SimConfig(scene="street", seconds=0.3, camera=CameraConfig(width=32, height=24)), Path(tmp) / "rec")


# name -> (the modules whose kernels it compiles, the function that runs them)
KERNEL_SETS: dict[str, tuple[tuple[str, ...], Callable[[], None]]] = {
    "odometry": (("super4dr_core.odometry._kernels",), _odometry),
    "render": (("super4dr_core.mapping.render._kernels", "super4dr_core.mapping.render._projection_kernels"),
               _render),
    "simulator": (("super4dr_core.sim._raycast", "super4dr_core.sim._shade"), _simulator),
}


# how long each set takes to compile on this project's 2-core machine (render: rasterizer and projection, both dtypes)
COMPILE_TIME = {"odometry": "10-40 s", "render": "1-2 min", "simulator": "10-40 s"}


def kernel_dispatchers(name: str) -> Iterator[tuple[str, Any]]:
    """("module.name", numba dispatcher) of every kernel of the set `name` (importing its modules)."""
    from numba.core.registry import CPUDispatcher  # deferred: numba, and the kernel modules by name below

    for module_name in KERNEL_SETS[name][0]:
        for attr, obj in vars(importlib.import_module(module_name)).items():
            if isinstance(obj, CPUDispatcher):
                yield f"{module_name}.{attr}", obj


def kernels_cached(name: str) -> bool:
    """Whether every kernel of the set `name` has a compiled entry in numba's cache that matches its source
    (False when a kernel has never been compiled, or its source changed since)."""
    for _, obj in kernel_dispatchers(name):
        if obj._cache is None:
            continue
        if obj.targetoptions.get("inline") == "always":  # inlined into its callers: no cache entry of its own
            continue
        try:
            if not obj._cache._cache_file._load_index():
                return False
        except (OSError, AttributeError):  # a numba without these internals: assume it must compile
            return False
    return True


def _run_set(name: str) -> float:
    """Run the set `name`; seconds it took (in a worker process of `warm_up(jobs=...)`)."""
    t0 = time.perf_counter()
    KERNEL_SETS[name][1]()
    return time.perf_counter() - t0


def warm_up(names: Iterable[str] = tuple(KERNEL_SETS), log: Callable[[str], None] | None = None,
            jobs: int = 1) -> dict[str, float]:
    """Compile (or load from the cache) the kernel sets `names`; seconds each took. `log` is told, before a set
    that is not cached yet, that it is compiling (once per install: `COMPILE_TIME`). With `jobs` > 1 the sets
    compile in that many worker processes at once (numba compiles a kernel on one core; the render set, the
    longest, goes first), and the kernels land in the same on-disk cache."""
    names = list(names)
    for name in names:
        if name not in KERNEL_SETS:
            raise KeyError(f"unknown kernel set '{name}' (known: {', '.join(KERNEL_SETS)})")
    pending = [name for name in names if not kernels_cached(name)]  # reads the cache's index files: milliseconds
    if log is not None:
        for name in pending:
            log(f"compiling the {name} kernels (numba; first start after an install only, {COMPILE_TIME[name]})")
    jobs = min(int(jobs), len(pending))
    if jobs < 2:
        return {name: _run_set(name) for name in names}
    import multiprocessing  # deferred: only a parallel warm-up starts processes
    from concurrent.futures import ProcessPoolExecutor

    order = sorted(pending, key=lambda name: name != "render")  # the longest (render) first, the others as named
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {name: pool.submit(_run_set, name) for name in order}
        took = {name: futures[name].result() for name in order}
    # the cached ones load in this process (milliseconds), so that every set named is usable here afterwards
    return {name: took[name] if name in took else _run_set(name) for name in names}
