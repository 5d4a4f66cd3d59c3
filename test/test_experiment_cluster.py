"""`scene-decider experiment --address`: a tiny experiment on a real two-node Ray cluster on this machine.

The cluster is started the way docs/evaluation.md ("Running on a Ray cluster") tells a user to: a head
with ``ray start --head`` and a second node with ``ray start --address <head>``, each with one CPU, its
own ports and its own temp dir. The second node gets its own loopback address (127.0.0.2), so Ray
Tune's per-trial ``node_ip`` tells the nodes apart: with two one-CPU trials on two one-CPU nodes, one
trial must run on each. Ray 2.60's ``ray start --head`` enables token authentication; the test gives
every process (both nodes and the driver) a fresh token through ``RAY_AUTH_TOKEN``.

Clean-up stops only this cluster's processes (by pid: those whose command line names this test's temp
dir or head address, and their children), never ``ray stop``, which would stop every Ray on the machine.
"""
from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from test_experiment import tiny_dataset

REPO = Path(__file__).resolve().parent.parent
RAY = str(Path(sys.executable).parent / "ray")
WORKER_IP = "127.0.0.2"  # the second node's own loopback address (all of 127/8 is loopback on Linux)


def _free_ports(k: int) -> list[int]:
    socks = [socket.socket() for _ in range(k)]
    try:
        for s in socks:
            s.bind(("", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _cluster_pids(markers: list[str]) -> set[int]:
    """Processes whose command line matches one of the marker regexes, and all their descendants."""
    cmd, parent = {}, {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd[int(p.name)] = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            parent[int(p.name)] = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    found = {pid for pid, c in cmd.items() if any(re.search(m, c) for m in markers) and pid != os.getpid()}
    grew = True
    while grew:
        more = {pid for pid, pp in parent.items() if pp in found} - found
        found |= more
        grew = bool(more)
    return found


def _stop_cluster(markers: list[str], timeout: float = 20.0) -> None:
    """SIGTERM this cluster's processes, SIGKILL those left after ``timeout`` s (what ``ray stop`` does)."""
    pids = _cluster_pids(markers)
    for sig, wait in ((signal.SIGTERM, timeout), (signal.SIGKILL, 5.0)):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.time() + wait
        while time.time() < deadline:
            pids = {pid for pid in pids if Path(f"/proc/{pid}").exists()
                    and "zombie" not in Path(f"/proc/{pid}/status").read_text(errors="replace").lower()}
            if not pids:
                return
            time.sleep(0.2)


_NODES = """
import json, ray
ray.init(address={address!r}, log_to_driver=False)
print(json.dumps([n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]]))
"""


@pytest.mark.timeout(400)
def test_tiny_experiment_runs_on_a_two_node_ray_cluster(tmp_path):
    root = Path(tempfile.mkdtemp(prefix="sdray", dir="/tmp"))  # short: Ray's unix socket paths must fit 107 bytes
    port, head_nm, head_om, client, dash, head_agent, nm, om, agent = _free_ports(9)
    address = f"127.0.0.1:{port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(32),
               RAY_USAGE_STATS_ENABLED="0")
    env.pop("RAY_ADDRESS", None)
    markers = [re.escape(str(root)), rf":{port}\b"]  # the temp dirs, the head address
    try:
        head = subprocess.run(
            [RAY, "start", "--head", "--port", str(port), "--temp-dir", str(root / "head"), "--num-cpus", "1",
             "--include-dashboard=false", "--dashboard-port", str(dash), "--dashboard-agent-listen-port",
             str(head_agent), "--node-manager-port", str(head_nm), "--object-manager-port", str(head_om),
             "--ray-client-server-port", str(client), "--disable-usage-stats"],
            env=env, capture_output=True, text=True, timeout=120)
        assert head.returncode == 0, head.stdout[-3000:] + head.stderr[-3000:]
        worker = subprocess.run(
            [RAY, "start", "--address", address, "--node-ip-address", WORKER_IP, "--temp-dir", str(root / "worker"),
             "--num-cpus", "1", "--node-manager-port", str(nm), "--object-manager-port", str(om),
             "--dashboard-agent-listen-port", str(agent), "--disable-usage-stats"],
            env=env, capture_output=True, text=True, timeout=120)
        assert worker.returncode == 0, worker.stdout[-3000:] + worker.stderr[-3000:]
        nodes = subprocess.run([sys.executable, "-c", _NODES.format(address=address)], env=env,
                               capture_output=True, text=True, timeout=120)
        assert nodes.returncode == 0, nodes.stderr[-3000:]
        ips = json.loads(nodes.stdout.strip().splitlines()[-1])
        assert len(ips) == 2 and WORKER_IP in ips, ips  # two live nodes, one of them the second node

        data = tiny_dataset(tmp_path / "data")
        cmd = [sys.executable, "-m", "scene_decider.cli", "experiment", "--dataset", str(data),
               "--variants", "deepsets,vbin", "--configs", "paper", "--seeds", "0", "--steps", "400",
               "--checkpoint-every", "100", "--n", "30", "--scenarios", "2", "--episode-steps", "3",
               "--storage", str(tmp_path / "exp"), "--name", "cluster", "--address", address]
        out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
        exp_dir = tmp_path / "exp" / "cluster"
        trials = pd.read_csv(exp_dir / "trials.csv")
        assert sorted(trials["trial"]) == ["deepsets-c00-seed0", "vbin-c00-seed0"]
        assert (trials["steps"] == 400).all() and trials["eval_mean_speed"].notna().all()
        res = pd.read_csv(exp_dir / "results.csv")
        assert len(res) == 2 * 2 and set(res["training_run"]) == set(trials["trial"])
        # Ray Tune records where each trial ran: one trial per node
        ran_on = {}
        for name in trials["trial"]:
            rows = [json.loads(line) for line in (exp_dir / name / "result.json").read_text().splitlines() if line]
            assert rows and rows[-1].get("done") is True
            ran_on[name] = {r["node_ip"] for r in rows}
        assert all(len(v) == 1 for v in ran_on.values()), ran_on
        assert set().union(*ran_on.values()) == set(ips), (ran_on, ips)
    finally:
        _stop_cluster(markers)
        shutil.rmtree(root, ignore_errors=True)
    assert not _cluster_pids(markers), "the test cluster's processes are still running"
