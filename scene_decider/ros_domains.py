"""ROS_DOMAIN_IDs unique among all processes on this machine that use this module (ROS-free).

The tests' ``ros_domain`` fixture and ``closed_loop`` (without ``--domain-id``) hold their domain by an
exclusive ``flock(2)`` on ``<tmp>/scene_decider-ros-domains/<id>.lock`` for as long as they run, so two
pytest runs at once (two clones' ``.ci/run``, CI beside a developer's run) or a closed loop beside a test
run never share a domain and their nodes never see each other. The kernel drops the
lock when its file descriptor closes, also when the process dies (SIGKILL included): no stale locks.
A busy id is skipped, the next is tried, until one is free.

Ids: 1..101 (valid for Fast DDS's default port formula, ROS_DOMAIN_ID 0..101 on Linux) without
0 (the ROS default: any ROS process started without ROS_DOMAIN_ID) and 42 (the domain docs/ros.md
gives for watching ``closed_loop`` in Foxglove/RViz).
"""
from __future__ import annotations

import fcntl
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

LOCK_DIR = Path(tempfile.gettempdir()) / "scene_decider-ros-domains"
RESERVED = frozenset({0, 42})
DOMAINS = tuple(d for d in range(0, 102) if d not in RESERVED)


@dataclass
class DomainLease:
    """A domain id held (locked) until :meth:`release` or the end of the process."""

    domain: int
    fd: int

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # closing the only descriptor drops the flock
            self.fd = -1


def _lock_dir(path: Path) -> Path:
    if not path.is_dir():
        try:
            path.mkdir(parents=True)
            os.chmod(path, 0o1777)  # shared by every user's runs, like /tmp itself
        except FileExistsError:
            pass  # another process made it first
    return path


def lease_domain(start: int = 0, lock_dir: Path = LOCK_DIR, domains: tuple[int, ...] = DOMAINS) -> DomainLease:
    """The first free id of ``domains`` from index ``start`` on (cyclically), locked for this process.

    Raises RuntimeError naming the lock directory when every id is held by other processes.
    """
    lock_dir = _lock_dir(Path(lock_dir))
    for i in range(len(domains)):
        domain = domains[(start + i) % len(domains)]
        # read-only is enough for flock, and opens a lock file another user created (mode 644)
        fd = os.open(lock_dir / f"{domain}.lock", os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return DomainLease(domain, fd)
    raise RuntimeError(f"all {len(domains)} ROS domain ids are in use by other processes "
                       f"(flock on the files in {lock_dir}); wait for the other runs to end")
