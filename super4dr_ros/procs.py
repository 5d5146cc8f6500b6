"""Node processes for the demo, the tests and the benchmarks: start in a process group, wait for the node's own
readiness line, stop by group id. No rclpy here.

Readiness is the node's signal, never a guess: each node ends its start-up log line with `; ready` once its
topics and services exist and its kernels are loaded. `wait_ready` waits for that line with a generous bound,
fails at once when the process exits, and puts the node's last log lines in the error.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["READY", "NodeNotReady", "is_ready", "log_tail", "start", "stop", "wait_ready"]

READY = "ready"  # the last word of a node's start-up log line


class NodeNotReady(RuntimeError):
    """A node process exited, or did not log that it is ready, within the bound."""


def _prctl():
    """libc's prctl, resolved once here in the parent (the child, after fork, must not import anything)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the parent dies, so that a killed demo or test (a timeout's
    SIGKILL runs no cleanup) leaves no node behind on the ROS domain."""
    _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGTERM))


def start(cmd: list[str], log_path: str | Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start `cmd` in its own process group, stdout and stderr to `log_path`; on Linux it is ended when this
    process dies."""
    log = open(log_path, "wb")  # noqa: SIM115 (the child keeps it; closed with the process)
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env if env is not None else dict(os.environ),
                            start_new_session=True, preexec_fn=_die_with_parent if _PRCTL is not None else None)


def stop(proc: subprocess.Popen | None, timeout_s: float = 20.0) -> int | None:
    """SIGINT to the process group, SIGKILL after timeout_s; the exit code."""
    if proc is None:
        return None
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def log_tail(log_path: str | Path, lines: int = 15) -> str:
    try:
        text = Path(log_path).read_text(errors="replace")
    except OSError as err:
        return f"(no log: {err})"
    return "\n".join(text.splitlines()[-lines:]) or "(the log is empty)"


def is_ready(log_path: str | Path) -> bool:
    """Whether the node has logged its readiness line to log_path."""
    try:
        text = Path(log_path).read_text(errors="replace")
    except OSError:
        return False
    return any(line.rstrip().endswith(f"; {READY}") for line in text.splitlines())


def wait_ready(proc: subprocess.Popen, log_path: str | Path, name: str, timeout_s: float = 180.0) -> float:
    """Block until the node logs its readiness line; seconds it took. NodeNotReady with the node's last log
    lines when it exits first or timeout_s passes (a first start after an install may compile kernels)."""
    log_path = Path(log_path)
    t0 = time.monotonic()
    while True:
        if is_ready(log_path):
            return time.monotonic() - t0
        code = proc.poll()
        if code is not None:
            raise NodeNotReady(f"{name} exited with code {code} before it was ready; its last log lines "
                               f"({log_path}):\n{log_tail(log_path)}")
        if time.monotonic() - t0 > timeout_s:
            raise NodeNotReady(f"{name} did not log that it is ready in {timeout_s:.0f} s; its last log lines "
                               f"({log_path}):\n{log_tail(log_path)}")
        time.sleep(0.05)
