"""Bag replay: publish recorded messages at recorded timing (lossless at 1x: reliable KEEP_ALL, waits for
subscribers before the first message and for acknowledgements before exiting)."""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from super4dr_core.errors import BagError
from super4dr_core.io.bags import BagReader, ros1_to_ros2


@dataclass
class ReplayOptions:
    rate: float = 1.0
    topics: list[str] | None = None
    start_s: float = 0.0
    duration_s: float | None = None
    loop: bool = False
    wait_subscribers_s: float = 10.0
    min_subscribers: int = 1
    every_topic: bool = False  # min_subscribers on every topic (each node has its own topics), not on some one
    settle_s: float = 1.0  # after the first match, how long the matched subscribers must stay the same


def _msg_class(msgtype: str) -> type:
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def replay(bag_path: str | Path, options: ReplayOptions, *, log: Callable[[str], None] | None = None) -> int:
    """Publish the bag; returns the number of messages published. Needs rclpy initialised by the caller."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    log = log or logging.getLogger(__name__).info

    if options.rate <= 0:
        raise BagError(f"--rate must be positive, got {options.rate}")
    node = rclpy.create_node("super4dr_replay")
    published = 0
    try:
        with BagReader(bag_path) as bag:
            topics = options.topics or [t.name for t in bag.topics()]
            types = {t: bag.topic_type(t) for t in topics}
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
            pubs = {}
            for topic, msgtype in types.items():
                try:
                    pubs[topic] = node.create_publisher(_msg_class(msgtype), topic, qos)
                except (ImportError, AttributeError) as err:
                    log(f"replay: skipping {topic}: message type {msgtype} is not installed ({err})")
            if not pubs:
                raise BagError("replay: nothing to publish")
            _wait_for_subscribers(node, pubs, options, log)
            while True:
                published += _play_once(bag, pubs, options)
                if not options.loop:
                    break
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=10.0))
    finally:
        node.destroy_node()
    return published


def _wait_for_subscribers(node: Any, pubs: dict[str, Any], options: ReplayOptions,
                          log: Callable[[str], None]) -> None:
    """Until some topic (`every_topic`: every topic) has `min_subscribers` matched and, for `settle_s`, every
    subscriber the graph knows of has been matched with no new one appearing (else, with two nodes on one topic,
    the later-discovered one would miss the first messages: discovery of a fresh process takes a moment)."""
    if options.min_subscribers <= 0:
        return
    deadline = time.monotonic() + options.wait_subscribers_s
    since, last = None, None
    enough = all if options.every_topic else any
    while time.monotonic() < deadline:
        matched = {t: p.get_subscription_count() for t, p in pubs.items()}
        ok = (enough(m >= options.min_subscribers for m in matched.values())
              and all(matched[t] >= node.count_subscribers(t) for t in pubs))
        if ok and matched == last:
            if time.monotonic() - since >= options.settle_s:
                return
        else:
            since, last = (time.monotonic(), matched) if ok else (None, None)
        time.sleep(0.02)
    log(f"replay: no subscriber after {options.wait_subscribers_s:.1f} s; publishing anyway")


def _play_once(bag: BagReader, pubs: dict[str, Any], options: ReplayOptions) -> int:
    start_ns = bag.reader.start_time + int(options.start_s * 1e9)
    stop_ns = None
    if options.duration_s is not None:
        stop_ns = start_ns + int(options.duration_s * 1e9)
    ros2_types = None  # set for ROS 1 bags, whose messages are converted
    if bag.is_ros1:
        from rosbags.typesys import Stores, get_typestore

        ros2_types = get_typestore(Stores.ROS2_JAZZY)
    t0_wall = time.monotonic()
    count = 0
    conns = [c for c in bag.reader.connections if c.topic in pubs]
    for conn, t_ns, raw in bag.reader.messages(connections=conns, start=start_ns, stop=stop_ns):
        target = t0_wall + (t_ns - start_ns) * 1e-9 / options.rate
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if ros2_types is not None:
            msg = ros1_to_ros2(bag.reader.deserialize(raw, conn.msgtype), ros2_types)
            raw = ros2_types.serialize_cdr(msg, conn.msgtype)
        pubs[conn.topic].publish(bytes(raw))  # serialized CDR: no decode/encode round trip
        count += 1
    return count
