"""Worker processes die with a SIGKILLed parent (`train`, `collect`): no headless writer goes on.

Oracle: the kernel's process table (/proc): the parent's children seen while it ran are gone (or
zombies) shortly after a SIGKILL of the parent alone, not of its process group.
"""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_training import synthetic_dataset

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")


def _children(pid):
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid):
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


def test_training_workers_die_with_a_killed_parent(tmp_path):
    data = synthetic_dataset(tmp_path / "data")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "scene_decider.cli", "train", "--dataset", str(data), "--arch", "deepsets",
           "--steps", "1000000", "--seeds", "0", "1", "--processes", "2", "--seeds-per-process", "1",
           "--out", str(out), "--no-progress", "--chunk-steps", "16", "--log-every", "10"]
    parent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 120
        while not all(list(out.glob(f"seed-{s}/tb/*")) for s in (0, 1)) and time.time() < deadline:
            time.sleep(0.2)
        workers = [c for c in _children(parent.pid)
                   if "spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")]
        assert len(workers) == 2, _children(parent.pid)
        os.kill(parent.pid, signal.SIGKILL)  # the parent only, not its group
        parent.wait()
        deadline = time.time() + 20
        while any(_alive(w) for w in workers) and time.time() < deadline:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "workers kept running after their parent was killed"
    finally:
        try:
            os.killpg(parent.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_die_with_parent_exits_when_the_parent_is_already_gone():
    code = ("import os; from scene_decider.parent_death import die_with_parent; "
            "die_with_parent(os.getppid() + 1000000); print('still running')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "still running" not in r.stdout


def test_collect_workers_die_with_a_killed_parent(tmp_path):
    """Killed while the workers are in their first shard (10,000 transitions, tens of seconds): before
    PR_SET_PDEATHSIG they finished and wrote it, and only the next result's broken pipe stopped them."""
    out = tmp_path / "data"
    cmd = [sys.executable, "-m", "scene_decider.cli", "collect", "--scenario", "fast_lanes", "--transitions", "20000",
           "--episode-length", "50", "--episodes-per-shard", "200", "--workers", "2", "--out", str(out), "--no-progress"]
    parent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        workers, deadline = [], time.time() + 120
        while len(workers) < 2 and time.time() < deadline:
            time.sleep(0.2)
            workers = [c for c in _children(parent.pid)
                       if "spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")]
        assert len(workers) == 2, _children(parent.pid)
        time.sleep(5.0)  # the workers are collecting
        assert not list(out.glob("shard-*.npz"))
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.time() + 10
        while any(_alive(w) for w in workers) and time.time() < deadline:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "collect workers kept running after their parent was killed"
        assert not list(out.glob("shard-*.npz"))  # nothing was written after the kill
    finally:
        try:
            os.killpg(parent.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
