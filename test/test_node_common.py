"""Node helpers without a running graph: the strided history behind the published path."""

from __future__ import annotations

from super4dr_ros.node_common import StridedHistory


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
