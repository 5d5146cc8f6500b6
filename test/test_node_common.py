"""Node helpers without a running graph: the strided history behind the published path, the heap trimmer, the
stop of spin_node."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from super4dr_ros.node_common import StridedHistory, resident_mb


def test_strided_history_is_bounded_spans_the_whole_run_and_ends_with_the_newest():
    h = StridedHistory(100)
    for i in range(10_000):
        h.append(i)
        items = h.items()
        assert len(items) <= 101 and items[-1] == i
    items = h.items()
    assert items[0] == 0 and len(items) >= 50  # thinned evenly, never below half the bound
    steps = {b - a for a, b in zip(items[:-2], items[1:-1])}
    assert steps == {h.stride}  # evenly spaced (the newest is appended after the last kept one)
    h.clear()
    assert h.items() == []


def test_strided_history_unbounded_keeps_everything():
    h = StridedHistory(0)
    for i in range(500):
        h.append(i)
    assert h.items() == list(range(500))


def test_heap_trimmer_returns_freed_holes_of_the_heap_and_keeps_its_period():
    import numpy as np
    import pytest

    from super4dr_ros.node_common import HeapTrimmer

    # no growth gate here (that has its own test below): how much the RSS grew depends on what the tests before left
    # free in the heap, and this test is about what a trim gives back
    trimmer = HeapTrimmer(period_s=3600.0, min_growth_mb=0.0)
    if not trimmer.available:
        pytest.skip("the C library has no malloc_trim (not glibc)")
    assert not trimmer.maybe_trim()  # within its period
    # 100 kB arrays come from the heap (below glibc's mmap threshold); every 10th is kept, so the freed ones are
    # holes between live blocks that free() alone does not give back
    arrays = [np.ones(12_500) for _ in range(600)]
    kept = arrays[::10]
    del arrays
    before = resident_mb()
    trimmer.period_s = 0.0
    assert trimmer.maybe_trim() and trimmer.calls == 1 and trimmer.max_ms >= 0.0
    after = resident_mb()
    assert before - after > 15.0, (before, after)  # 54 MB of holes; 27 MB came back here
    assert all(a.sum() == 12_500 for a in kept)  # live blocks untouched


def test_heap_trimmer_trims_only_when_the_resident_set_has_grown():
    import pytest

    from super4dr_ros.node_common import HeapTrimmer

    rss = [500.0]
    trimmer = HeapTrimmer(period_s=1.0, min_growth_mb=16.0, rss_mb=lambda: rss[0])
    trimmer.period_s = 0.0  # every call is past its period
    if not trimmer.available:
        pytest.skip("the C library has no malloc_trim (not glibc)")
    assert not trimmer.maybe_trim()  # flat since the start: nothing to give back, no trim (and no refaults)
    rss[0] = 510.0
    assert not trimmer.maybe_trim() and trimmer.calls == 0  # 10 MB < 16
    rss[0] = 520.0
    assert trimmer.maybe_trim() and trimmer.calls == 1  # 20 MB: trimmed, and 520 is the new floor
    rss[0] = 530.0
    assert not trimmer.maybe_trim()
    rss[0] = 540.0
    assert trimmer.maybe_trim() and trimmer.calls == 2
    every = HeapTrimmer(period_s=1.0, min_growth_mb=0.0, rss_mb=lambda: 500.0)
    every.period_s = 0.0
    assert every.maybe_trim() and every.maybe_trim() and every.calls == 2  # 0: every period


# a node whose spin meets the shutdown race of Ctrl-C: the context is shut down (as rclpy's signal handler does from
# its own thread) and the executor then builds its wait set on it, which raises rclpy's RCLError
_SHUTDOWN_RACE = """
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from super4dr_ros.node_common import spin_node

class Probe(Node):
    def __init__(self):
        super().__init__("super4dr_shutdown_race")

    def on_shutdown(self):
        print("on_shutdown ran")

def racing_spin(node):
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    node.context.shutdown()
    executor.spin_once(timeout_sec=0.1)

rclpy.spin = racing_spin
spin_node(Probe, "super4dr_shutdown_race", [])
print("returned")
"""


def test_a_stop_that_races_the_executor_ends_cleanly():
    """The map optimizer node once exited with a traceback (exit code 1) on a test's SIGINT: the signal handler had
    shut the context down while the executor built its wait set. spin_node takes that as the stop it is."""
    # (this process's environment: the conftest's loopback-only DDS settings)
    done = subprocess.run([sys.executable, "-c", _SHUTDOWN_RACE], capture_output=True, text=True, timeout=60,
                          cwd=Path(__file__).parents[1])
    assert done.returncode == 0, done.stderr[-2000:]
    assert "on_shutdown ran" in done.stdout and "returned" in done.stdout
