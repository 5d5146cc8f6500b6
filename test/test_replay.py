"""The replay's start condition: some topic, or every topic, matched with its subscribers."""

from __future__ import annotations

import time

from super4dr_ros.replay import ReplayOptions, _wait_for_subscribers


class _Pub:
    def __init__(self, matched: int) -> None:
        self.matched = matched

    def get_subscription_count(self) -> int:
        return self.matched


class _Graph:
    def __init__(self, pubs: dict[str, _Pub]) -> None:
        self.pubs = pubs

    def count_subscribers(self, topic: str) -> int:  # the graph knows of the matched ones only
        return self.pubs[topic].matched


def _wait(pubs: dict[str, _Pub], **options) -> tuple[float, list[str]]:
    logged: list[str] = []
    t = time.monotonic()
    _wait_for_subscribers(_Graph(pubs), pubs, ReplayOptions(wait_subscribers_s=1.0, settle_s=0.1, **options),
                          logged.append)
    return time.monotonic() - t, logged


def test_replay_starts_once_some_topic_is_matched_by_default():
    took, logged = _wait({"/radar/points": _Pub(1), "/camera/image_raw": _Pub(0)})
    assert took < 0.9 and not logged


def test_replay_with_every_topic_waits_for_the_topic_nobody_took_yet():
    took, logged = _wait({"/radar/points": _Pub(1), "/camera/image_raw": _Pub(0)}, every_topic=True)
    assert took >= 1.0 and logged and "publishing anyway" in logged[0]
    took, logged = _wait({"/radar/points": _Pub(1), "/camera/image_raw": _Pub(1)}, every_topic=True)
    assert took < 0.9 and not logged


def test_replay_needs_the_count_on_one_topic_unless_every_topic():
    pubs = {"/radar/points": _Pub(2), "/camera/image_raw": _Pub(1)}
    assert not _wait(pubs, min_subscribers=2)[1]
    assert _wait(pubs, min_subscribers=2, every_topic=True)[1]
