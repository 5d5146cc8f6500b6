"""The ROS probe as a pytest fixture (loopback env is set by conftest before rclpy is imported)."""

from __future__ import annotations

import pytest

from super4dr_ros.probe import RosProbe


@pytest.fixture
def ros_probe():
    probe = RosProbe("super4dr_test_probe")
    yield probe
    probe.close()
