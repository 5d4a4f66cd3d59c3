"""Environment for ROS 2 processes started by scene_decider tools and tests (no rclpy import).

`ros_environment(domain_id)` returns os.environ plus: the DDS domain, localhost-only discovery
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), Fast DDS as middleware, and the fast-discovery profile
shipped in config/fastdds_localhost.xml (unless the caller already set one).
"""
from __future__ import annotations

import os
from pathlib import Path

_PROFILE_CANDIDATES = (
    Path(__file__).resolve().parent.parent / "config" / "fastdds_localhost.xml",  # source / editable
)


def fastdds_profile() -> Path | None:
    """The shipped Fast DDS profile, from the source tree or the ament share directory."""
    for cand in _PROFILE_CANDIDATES:
        if cand.is_file():
            return cand
    try:  # installed with colcon / ros2
        from ament_index_python.packages import get_package_share_directory

        cand = Path(get_package_share_directory("scene_decider")) / "config" / "fastdds_localhost.xml"
        return cand if cand.is_file() else None
    except Exception:
        return None


def ros_environment(domain_id: int | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        if not 0 <= domain_id <= 101:
            raise ValueError(f"ROS_DOMAIN_ID must be in [0, 101], got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    profile = fastdds_profile()
    if profile is not None:
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env
