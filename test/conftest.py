"""Test setup: loopback-only DDS for every ROS process, paths to ../shared/data, small helpers."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# `make test` tests the installed package (SUPER4DR_TEST_INSTALLED=1: `make setup` has just installed this tree and
# compiled its numba kernels into the installed cache; the source tree's own cache is empty on a fresh clone, and
# the suite compiled every kernel set again, serially: about 3-4 min of a CI run); by hand, the source tree
if os.environ.get("SUPER4DR_TEST_INSTALLED") != "1":
    sys.path.insert(0, str(ROOT))

from super4dr_ros.loopback import apply_loopback_env  # noqa: E402

# a fixed private domain; SUPER4DR_TEST_DOMAIN_ID gives a second suite run on this host its own (the graphs of two
# runs on one domain mix: each would see the other's nodes and messages)
TEST_DOMAIN_ID = int(os.environ.get("SUPER4DR_TEST_DOMAIN_ID", "77"))
apply_loopback_env(TEST_DOMAIN_ID)  # before anything imports rclpy
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
# the nodes' default output locations and ROS's logs are under $ROS_HOME (~/.ros): a suite of its own
ROS_HOME = os.environ["ROS_HOME"] = tempfile.mkdtemp(prefix="super4dr_test_ros_home_")


def pytest_sessionfinish(session, exitstatus):
    """The suite's ROS_HOME is removed after a passing run and kept after a failing one (the nodes' logs)."""
    if exitstatus == 0:
        shutil.rmtree(ROS_HOME, ignore_errors=True)
    else:
        print(f"\nROS logs of this run: {ROS_HOME}", file=sys.stderr)


SHARED_DATA = ROOT.parent / "shared" / "data"
VOD_BAGS = SHARED_DATA / "vod_radar_xyz"
VOD_EXAMPLE = SHARED_DATA / "vod_example_set" / "example_set"
RAFLOW = SHARED_DATA / "raflow_demo"
RADARSCENES = SHARED_DATA / "radarscenes" / "seq105"
TI_MMWAVE = SHARED_DATA / "ti_mmwave_rio"


def require(path: Path) -> Path:
    """Skip the calling test when a real recording from ../shared/data is absent."""
    if not path.exists():
        pytest.skip(f"real data not available: {path} (../shared/data is absent on this machine)")
    return path


@pytest.fixture
def vod_bag() -> Path:
    return require(VOD_BAGS / "vod_delft_23")


@pytest.fixture
def vod_example() -> Path:
    return require(VOD_EXAMPLE)


@pytest.fixture
def ros_probe():
    """An rclpy node in the test process (own context) to record topics and call services."""
    from super4dr_ros.probe import RosProbe

    probe = RosProbe("super4dr_test_probe")
    yield probe
    probe.close()


@pytest.fixture(scope="session")
def street_recording(tmp_path_factory):
    """A factory of simulated street recordings (160x120 camera at 5 Hz): street_recording(seconds, seed) records
    once per (seconds, seed) in the session and returns the rosbag2 folder."""
    from super4dr_core.sim.config import CameraConfig, SimConfig
    from super4dr_core.sim.record import record

    made: dict[tuple[float, int], Path] = {}

    def make(seconds: float, seed: int) -> Path:
        if (seconds, seed) not in made:
            out = tmp_path_factory.mktemp(f"street_{seconds:g}s_seed{seed}") / "rec"
            record(SimConfig(scene="street", seconds=seconds, seed=seed,
                             camera=CameraConfig(width=160, height=120, rate_hz=5.0)), out)
            made[(seconds, seed)] = out
        return made[(seconds, seed)]

    return make
