"""Shared pytest fixtures.

ROS tests: every test that talks DDS gets its own ROS_DOMAIN_ID (``ros_domain``, held by a lock file
for the test's lifetime so no other process using scene_decider/ros_domains.py gets it: concurrent pytest
runs on one machine never share a domain) and localhost-only discovery, so concurrent tests and
other processes on the machine never see each other. Use
``ros_env`` as the ``env=`` of subprocesses, and ``ros_context`` for an rclpy context inside the
test process on the same domain.
"""
from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

import pytest

from scene_decider.ros_domains import lease_domain
from scene_decider.ros_env import ros_environment

REPO = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent

# The test process itself joins DDS only through ros_context; these apply to it too.
os.environ.update({k: v for k, v in ros_environment().items()
                   if k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE")})

_domains = itertools.count()


@pytest.fixture
def ros_domain():
    """A domain id no other test, in this or any concurrent run on the machine, holds meanwhile.

    Successive tests start the search at successive ids, so a test does not reuse the domain of the
    test just before it (whose children may still be shutting down).
    """
    lease = lease_domain(start=os.getpid() * 7 + next(_domains))
    try:
        yield lease.domain
    finally:
        lease.release()


@pytest.fixture
def ros_env(ros_domain, tmp_path) -> dict[str, str]:
    env = ros_environment(ros_domain)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


@pytest.fixture
def ros_context(ros_domain):
    """An initialized rclpy Context on the test's domain; shut down afterwards."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope="module")
def sumo_cache(tmp_path_factory):
    """Point SCENE_DECIDER_CACHE (generated SUMO networks) at a temporary directory for one module."""
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("sumo_cache")
    mp.setenv("SCENE_DECIDER_CACHE", str(path))
    yield path
    mp.undo()
