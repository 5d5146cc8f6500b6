"""Loopback-only DDS settings (the project's own copy; see config/fastdds_loopback.xml)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

PROFILE_NAME = "fastdds_loopback.xml"
# Removed: ROS_LOCALHOST_ONLY is superseded, static peers still multicast, Fast DDS 2.14 ignores the other name.
_UNSET = ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "FASTDDS_DEFAULT_PROFILES_FILE")
_SET = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID")


def profile_path() -> Path:
    """The Fast DDS profile: source tree's config/ first, then <prefix>/share/super4dr_ros/config/."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / PROFILE_NAME,
                  Path(sys.prefix) / "share" / "super4dr_ros" / "config" / PROFILE_NAME]
    for c in candidates:
        if c.exists():
            return c
    raise FileNotFoundError(f"{PROFILE_NAME} not found in {[str(c) for c in candidates]}")


def loopback_env(domain_id: int = 77, base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of `base` (default os.environ) with DDS discovery limited to this host."""
    env = dict(os.environ if base is None else base)
    for key in _UNSET:
        env.pop(key, None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile_path())
    env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def apply_loopback_env(domain_id: int = 77) -> None:
    """Set the loopback settings in this process (before rclpy.init)."""
    env = loopback_env(domain_id)
    for key in _UNSET:
        os.environ.pop(key, None)
    os.environ.update({k: env[k] for k in _SET})
