"""Subprocess helpers: every process in its own group, loopback env from conftest, stopped by group id; nodes are
waited for by their own readiness line (super4dr_ros.procs)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from super4dr_ros.procs import log_tail, start, stop, wait_ready

__all__ = ["BIN", "exe", "log_tail", "run", "start", "start_node", "stop", "wait_ready"]

BIN = Path(sys.prefix) / "bin"
NODE_READY_TIMEOUT_S = 180.0  # a first start on a fresh install may compile the kernels


def exe(name: str) -> str:
    path = BIN / name
    assert path.exists(), f"{path} missing: run `make setup`"
    return str(path)


def start_node(cmd: list[str], log_path: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start a node and return once it has logged that it is ready (NodeNotReady, with its log, otherwise)."""
    proc = start(cmd, log_path, env)
    try:
        wait_ready(proc, log_path, Path(cmd[0]).name, NODE_READY_TIMEOUT_S)
    except BaseException:
        stop(proc)
        raise
    return proc


def run(cmd: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
