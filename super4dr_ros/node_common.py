"""What both nodes share: the input QoS choice and the spin/shutdown wrapper of their main()."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from super4dr_core.errors import Super4DRError
from super4dr_ros.params import wants_help


def input_qos(kind: str, latest_only: bool = False) -> QoSProfile:
    """`sensor_data`: best effort, depth 5 (the sensor drivers' usual), depth 1 with `latest_only` (a node that
    falls behind gets the newest message, not a queue); `reliable`: reliable, keep all (replay: nothing lost however
    far the node falls behind; a keep-last reader overwrites its oldest unread samples, reliable or not)."""
    if kind == "reliable":
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    if latest_only:
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                          durability=qos_profile_sensor_data.durability)
    return qos_profile_sensor_data


def latched_qos() -> QoSProfile:
    """Transient local, reliable, depth 1: the last message (a map) reaches a subscriber that joins later."""
    return QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)


class SkipCounter:
    """Counts the messages a subscription never delivered, from the gaps in the publishers' sequence numbers
    (rmw MessageInfo `publication_sequence_number`), per source (e.g. the cloud's frame_id: one publisher each); a
    sequence number that goes back is a new publisher, not a gap."""

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self.received = 0
        self.skipped = 0

    def update(self, source: str, info: dict | None) -> int:
        """Count one delivered message; returns how many were skipped just before it."""
        self.received += 1
        seq = None if info is None else info.get("publication_sequence_number")
        if not seq:
            return 0
        last = self._last.get(source)
        self._last[source] = seq
        gap = seq - last - 1 if last is not None and seq > last else 0
        self.skipped += gap
        return gap


class HeapTrimmer:
    """Hands the C heap's free pages back to the system (glibc's `malloc_trim`) at most once per `period_s`, and
    only when the resident set has grown by `min_growth_mb` since the last trim.

    A node's per-scan arrays of 0.1-5 MB come from glibc's heap once its dynamic mmap threshold has risen past
    them (it does after the first large array is freed), and the freed holes between live blocks stay resident:
    in the 10-minute learned soak of 5,000-point scans odom_node's [heap] grew 182 -> 243 MB and its RSS +60 MB;
    trimmed once a second, [heap] 154-190 MB with no trend and RSS +23 MB (the longest trim 13.7 ms). It keeps the
    speed of the heap (a fixed mmap threshold of 64 kB held the heap too but put 10 ms on the median scan: every
    array an mmap). A trim is not free: the pages it returns fault back in on the next scans, which on VoD's
    300-point scans put 3 ms on the learned node's p99 when it trimmed every second; with a flat resident set
    there is nothing to return, so it does not trim. A no-op where the C library has no `malloc_trim` (musl,
    macOS) or `period_s` is 0; `min_growth_mb` 0: every period."""

    def __init__(self, period_s: float = 1.0, min_growth_mb: float = 16.0,
                 rss_mb: Callable[[], float] | None = None) -> None:
        self.period_s = period_s
        self.min_growth_mb = min_growth_mb
        self._trim = _malloc_trim() if period_s > 0 else None
        self._rss_mb = rss_mb or resident_mb
        self._last = time.monotonic()
        self._floor_mb = self._rss_mb() if self._trim is not None else 0.0  # RSS after the last trim (or start)
        self.calls = 0
        self.max_ms = 0.0

    @property
    def available(self) -> bool:
        return self._trim is not None

    def maybe_trim(self) -> bool:
        """Trim when `period_s` has passed since the last check and RSS has grown by `min_growth_mb` since the
        last trim; returns whether it did."""
        now = time.monotonic()
        if self._trim is None or now - self._last < self.period_s:
            return False
        self._last = now
        if self._rss_mb() - self._floor_mb < self.min_growth_mb:
            return False
        self._trim(0)
        self._last = time.monotonic()
        self._floor_mb = self._rss_mb()
        self.calls += 1
        self.max_ms = max(self.max_ms, 1e3 * (self._last - now))
        return True


_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def resident_mb() -> float:
    """This process's resident set size in MB (/proc/self/statm; 0 where there is no /proc)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        fn = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None
    if fn is not None:
        fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


class StridedHistory:
    """At most `max_items` items spread over the whole history (0: no bound): every item until it is full, then
    every other one is dropped and only every 2nd (4th, ...) new one is kept; `items()` always ends with the newest.
    For the published path: a Path of 9,000 poses (10 min at 15 Hz) took 105 ms to serialize, once a second."""

    def __init__(self, max_items: int) -> None:
        self.max_items = max_items
        self.clear()

    def clear(self) -> None:
        self._kept: list[Any] = []
        self._seen = 0
        self.stride = 1
        self._newest: Any = None

    def append(self, item: Any) -> None:
        self._newest = item
        if self._seen % self.stride == 0:
            self._kept.append(item)
            if self.max_items and len(self._kept) > self.max_items:
                self._kept = self._kept[::2]
                self.stride *= 2
        self._seen += 1

    def items(self) -> list[Any]:
        if self._kept and self._kept[-1] is not self._newest:
            return [*self._kept, self._newest]
        return list(self._kept)


FALLBACKS = ("skipped", "motion_model")  # step statuses whose pose the motion model carried


class ScanHealth:
    """What the odometry's once-a-second diagnostic says about the scans since the last report: the level
    (0 OK, 1 WARN, 2 ERROR, as diagnostic_msgs) and the reasons: no input, falling behind, registration failing
    (motion-model fallbacks and skipped scans), Doppler rejected (scans with radial velocities and no ego velocity).
    """

    def __init__(self, no_input_s: float = 2.0) -> None:
        self.no_input_s = no_input_s
        self.last_scan: float | None = None  # time.monotonic() of the last scan
        self._reset_window()

    def _reset_window(self) -> None:
        self.scans = self.failed = self.doppler_scans = self.doppler_rejected = 0

    def add(self, status: str, has_doppler: bool, doppler_ok: bool, now: float) -> None:
        self.last_scan = now
        self.scans += 1
        self.failed += status in FALLBACKS
        self.doppler_scans += has_doppler
        self.doppler_rejected += has_doppler and not doppler_ok

    def report(self, skipped_per_s: int, now: float, topic: str) -> tuple[int, list[str]]:
        """Level and reasons of the window that ends now; starts the next window."""
        level, why = 0, []
        if self.last_scan is None or now - self.last_scan > self.no_input_s:
            level = 1
            why.append(f"no input on {topic}" + ("" if self.last_scan is None
                                                  else f" for {now - self.last_scan:.0f} s"))
        if skipped_per_s:
            level = 1
            why.append(f"falling behind: skipping {skipped_per_s}/s")
        if self.failed:
            level = max(level, 2 if self.failed == self.scans and self.scans >= 3 else 1)
            why.append(f"registration failing on {self.failed} of {self.scans} scans (motion model)")
        if self.doppler_rejected and 2 * self.doppler_rejected >= self.doppler_scans:
            level = max(level, 1)
            why.append(f"Doppler velocity rejected on {self.doppler_rejected} of {self.doppler_scans} scans")
        self._reset_window()
        return level, why


def spin_node(make: Callable[[], Any], name: str, args: list[str] | None = None, help_text: str = "") -> None:
    """Init, build the node, spin until Ctrl-C; a configuration error stops it with one line and exit code 2.
    With -h/--help among its own arguments it prints `help_text` and returns (exit code 0) instead."""
    if help_text and wants_help(args):
        print(help_text)
        return
    rclpy.init(args=args)
    node = None
    try:
        node = make()
        rclpy.spin(node)
    except Super4DRError as err:
        rclpy.logging.get_logger(name).fatal(str(err))
        raise SystemExit(2) from None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # rclpy's RCLError
        # Ctrl-C's handler shuts the context down from its own thread; when that lands while the executor builds its
        # wait set, rclpy raises "failed to initialize wait set: the given context is not valid" (ros2/rclpy#398):
        # a normal stop. Anything else, or with the context still up, is a real error
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            getattr(node, "on_shutdown", lambda: None)()  # e.g. stop a running job
            node.destroy_node()
        rclpy.try_shutdown()


def decode_scan(node: Any, msg: Any, fields: Any) -> Any | None:
    """PointCloud2 -> RadarScan, or None (logged) when the cloud cannot be read. A cloud without a header stamp
    (0: some drivers, e.g. TI's ti_mmwave_rospkg in the RIO demo recording) is stamped on arrival by the node's
    clock, with one warning per node."""
    from dataclasses import replace

    from msg_adapters import pointcloud2_to_scan

    try:
        scan = pointcloud2_to_scan(msg, fields)
    except Super4DRError as err:
        node.get_logger().error(f"dropping a radar cloud: {err}")
        return None
    if scan.stamp_ns == 0:
        if not getattr(node, "_warned_zero_stamp", False):
            node._warned_zero_stamp = True
            node.get_logger().warning("radar clouds carry no header stamp (0): stamped on arrival by this node")
        scan = replace(scan, stamp_ns=node.get_clock().now().nanoseconds)
    return scan
