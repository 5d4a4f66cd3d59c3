"""scene_decider/ros_domains.py: concurrent processes never get the same ROS_DOMAIN_ID, and a killed holder's id
is free again (flock), checked with real separate processes."""
from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from scene_decider.ros_domains import DOMAINS, LOCK_DIR, RESERVED

HERE = Path(__file__).resolve().parent

#: a process that leases one domain from argv's lock dir and id list, prints it, and holds it until stdin closes
HOLDER = """
import sys
sys.path.insert(0, sys.argv[1])
from scene_decider.ros_domains import lease_domain
try:
    lease = lease_domain(0, sys.argv[2], tuple(int(d) for d in sys.argv[3].split(",")))
except RuntimeError as exc:
    print("ERROR", exc, flush=True)
    sys.exit(3)
print(lease.domain, flush=True)
sys.stdin.read()
"""


def _holder(lock_dir: Path, domains: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(HERE), str(lock_dir), domains],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return proc, proc.stdout.readline().strip()


def _stop(*procs: subprocess.Popen) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)


def test_two_processes_get_different_domains_and_a_killed_holders_domain_is_free_again(tmp_path):
    a, got_a = _holder(tmp_path, "5,6")
    b, got_b = _holder(tmp_path, "5,6")
    try:
        assert {got_a, got_b} == {"5", "6"}  # both searched from 5: the second got the other one
        c, got_c = _holder(tmp_path, "5,6")
        assert c.wait(timeout=30) == 3 and got_c.startswith("ERROR all 2 ROS domain ids are in use")
        assert str(tmp_path) in got_c
        a.send_signal(signal.SIGKILL)  # no cleanup runs: the kernel drops the lock with the process
        a.wait(timeout=10)
        d, got_d = _holder(tmp_path, "5,6")
        try:
            assert got_d == got_a
        finally:
            _stop(d)
    finally:
        _stop(a, b)


def test_the_ros_domain_fixture_holds_its_domain_for_the_test(ros_domain):
    """Another process cannot lock the fixture's domain while the test runs (it could before: no lock)."""
    probe = ("import fcntl, os, sys\n"
             "fd = os.open(sys.argv[1], os.O_RDONLY)\n"
             "try:\n    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)\nexcept BlockingIOError:\n    sys.exit(7)\n")
    lock = LOCK_DIR / f"{ros_domain}.lock"
    assert lock.exists()
    assert subprocess.run([sys.executable, "-c", probe, str(lock)], timeout=30).returncode == 7


def test_a_released_domain_can_be_locked_again(tmp_path):
    from scene_decider.ros_domains import lease_domain

    lease = lease_domain(0, tmp_path, (9,))
    with pytest.raises(RuntimeError, match="in use by other processes"):
        lease_domain(0, tmp_path, (9,))  # a second descriptor in the same process is refused too
    lease.release()
    again = lease_domain(0, tmp_path, (9,))
    assert again.domain == 9
    again.release()
    fd = os.open(tmp_path / "9.lock", os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # nothing left holding it
    finally:
        os.close(fd)


def test_the_ids_are_valid_and_skip_the_reserved_ones():
    assert DOMAINS and min(DOMAINS) >= 1 and max(DOMAINS) <= 101
    assert not RESERVED & set(DOMAINS) and {0, 42} <= RESERVED
