"""The README's main command: ``closed_loop`` runs bridge, decider and gate as processes over DDS, the ego
changes lanes through the gate, and the rule-based comparison runs on the same scenario."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import make_policy
from scene_decider.deployed_policy import shipped_policy

DURATION = 200.0  # [s] simulated per run


def test_closed_loop_runs_and_the_ego_changes_lanes(ros_env, ros_domain, tmp_path):
    policy = shipped_policy()  # the product: the shipped DeepScene-Q policy
    out = tmp_path / "metrics.json"
    proc = subprocess.run([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--duration", str(DURATION),
                           "--n-vehicles", "40", "--seed", "2", "--policy", str(policy), "--domain-id",
                           str(ros_domain), "--keep-logs", str(tmp_path / "logs"), "--json", str(out)],
                          env=ros_env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for label in ("mean speed [m/s]", "time on fast lanes [%]", "lane changes", "gate rejections",
                  "decision latency p99 [ms]", "rule-based (LC2013)"):
        assert label in proc.stdout, proc.stdout
    result = json.loads(out.read_text())
    learned, rule = result["learned"], result["rule_based"]
    assert learned["decisions"] == DURATION / 2 and rule["decisions"] == DURATION / 2
    assert learned["sim_time_s"] == DURATION and rule["sim_time_s"] == DURATION
    # every period was answered by the gate in time: no sync timeouts, and the decider was alive throughout
    assert learned["sync_timeouts"] == 0 and learned["watchdog_keeps"] == 0, learned
    assert learned["latency_p99_ms"] is not None and rule["latency_p99_ms"] is None
    # lane changes went through the gate, and changed the ego's lane in SUMO
    assert learned["proposed_changes"] >= 1 and learned["approved_changes"] >= 1, learned
    assert learned["lane_changes"] >= 1, learned
    assert learned["proposed_changes"] == learned["approved_changes"] + learned["gate_rejections"]
    assert learned["ego_collisions"] == 0
    assert 0.0 < learned["mean_speed_mps"] <= 10.5 and 0.0 < rule["mean_speed_mps"] <= 10.5
    assert 0.0 <= learned["fast_lane_share"] <= 1.0


def test_realtime_mode_and_scene_graph_markers(ros_env, ros_domain, ros_context, tmp_path):
    """Real-time pacing (10x), commands applied as they arrive; the bridge publishes the scene graph."""
    import time

    from visualization_msgs.msg import Marker, MarkerArray

    from node_harness import RosPeer, start, stop

    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    out = tmp_path / "metrics.json"
    peer = RosPeer(ros_context, "marker_listener", inputs={})
    markers: list = []
    peer.node.create_subscription(MarkerArray, "/sumo_bridge/output/markers", markers.append, 10)
    t0 = time.monotonic()
    proc = start([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--mode", "realtime", "--realtime-factor",
                  "10", "--duration", "40", "--no-baseline", "--n-vehicles", "40", "--seed", "2", "--policy",
                  str(policy), "--action-mask", "none", "--domain-id", str(ros_domain), "--json", str(out)],
                 ros_env, tmp_path / "closed_loop.log")
    try:
        peer.wait_for("closed_loop to finish", lambda: proc.poll() is not None, 300.0)
    finally:
        stop(proc)
        peer.close()
    wall = time.monotonic() - t0
    assert proc.returncode == 0, (tmp_path / "closed_loop.log").read_text()[-3000:]
    learned = json.loads(out.read_text())["learned"]
    assert learned["decisions"] == 20 and learned["sim_time_s"] == 40.0
    assert wall >= 40.0 / 10  # paced: never faster than 10x real time
    assert learned["approved_changes"] + learned["gate_rejections"] == learned["proposed_changes"] >= 15
    assert learned["lane_changes"] >= 1
    assert markers, "no MarkerArray on /sumo_bridge/output/markers"
    m = markers[-1].markers
    assert m[0].action == Marker.DELETEALL
    boxes = [x for x in m if x.ns == "vehicles"]
    assert boxes and boxes[0].text == "ego" and all(x.type == Marker.CUBE for x in boxes)
    assert any(x.ns == "graph" and x.type == Marker.LINE_LIST and len(x.points) >= 2 for x in m)
    assert all(x.header.frame_id == "road" for x in m)


def test_vehicle_counts_outside_the_bridge_range_are_refused_up_front(ros_env):
    for n in ("0", "144"):
        res = subprocess.run([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--n-vehicles", n],
                             env=ros_env, capture_output=True, text=True, timeout=120)
        assert res.returncode == 2, res.stdout + res.stderr
        assert f"--n-vehicles must be in [1, 143] (the start slots of the ring), got {n}" in res.stderr
        assert "ROS_DOMAIN_ID" not in res.stdout  # nothing started


def test_closed_loop_options_need_no_rclpy():
    """closed_loop finds the default policy in the ROS-free core (scene_decider.deployed_policy)."""
    code = ("import sys; import scene_decider.nodes.closed_loop as c; c.parse_args([]); "
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_each_scenario_runs_its_own_shipped_policy_unless_told():
    from pathlib import Path

    from scene_decider.nodes.closed_loop import parse_args

    assert Path(parse_args([]).policy).name == "deepscene_q_fast_lanes"
    assert Path(parse_args(["--scenario", "highway"]).policy).name == "graph_q_highway"
    assert parse_args(["--scenario", "highway", "--policy", "x/y"]).policy == "x/y"


BAD_OPTIONS = [  # each refused before anything starts, with the option named (before: a node failed mid-start,
    # a traceback, or a wait without end)
    (["--seed", "-1"], "--seed must be in [0, 2147483647], got -1"),
    (["--seed", "2147483648"], "--seed must be in [0, 2147483647], got 2147483648"),
    (["--duration", "0"], "--duration must be > 0 and <= 1e+07 simulated seconds, got 0"),
    (["--duration", "-5"], "--duration must be > 0"),
    (["--duration", "nan"], "--duration must be > 0 and <= 1e+07 simulated seconds, got nan"),
    (["--duration", "inf"], "--duration must be > 0 and <= 1e+07 simulated seconds, got inf"),
    (["--duration", "2e7"], "--duration must be > 0 and <= 1e+07 simulated seconds, got 2e+07"),
    (["--realtime-factor", "1000"], "--realtime-factor must be in [0.01, 100], got 1000"),
    (["--realtime-factor", "nan"], "--realtime-factor must be in [0.01, 100], got nan"),
    (["--domain-id", "500"], "--domain-id must be in [0, 101] (ROS_DOMAIN_ID), got 500"),
    (["--startup-timeout", "-1"], "--startup-timeout must be in [0, 3600] s, got -1"),
    (["--sync-timeout", "0"], "--sync-timeout must be in [0.001, 600] s, got 0"),
    (["--sync-timeout", "inf"], "--sync-timeout must be in [0.001, 600] s, got inf"),
    (["--startup-timeout", "7200"], "--startup-timeout must be in [0, 3600] s, got 7200"),
    (["--timeout", "nan"], "--timeout must be a finite number of seconds > 0, got nan"),
    (["--foxglove", "70000"], "--foxglove port must be in [0, 65535] (0: any free port), got 70000"),
    (["--n-vehicles", "10000"], "--n-vehicles must be in [1, 143] (the start slots of the ring), got 10000"),
    (["--scenario", "nope"], "--scenario: invalid choice: 'nope'"),
]


def test_bad_options_are_one_line_and_exit_2_before_anything_starts(tmp_path, capsys):
    import pytest

    from scene_decider.nodes.closed_loop import parse_args

    (tmp_path / "a_file").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    paths = [(["--record", str(tmp_path / "a_file")], f"--record {tmp_path / 'a_file'}: exists and is not a directory"),
             (["--record", str(tmp_path / "a_file" / "bag")],
              f"--record {tmp_path / 'a_file' / 'bag'}: cannot be created: {tmp_path / 'a_file'} is not a directory"),
             (["--record", str(tmp_path / "full")], f"--record {tmp_path / 'full'}: exists and is not empty"),
             (["--keep-logs", str(tmp_path / "a_file")], "--keep-logs"),
             (["--json", str(tmp_path / "full")], f"--json {tmp_path / 'full'}: is a directory"),
             (["--json", str(tmp_path / "a_file" / "m.json")], "cannot be created")]
    for argv, text in BAD_OPTIONS + paths:
        with pytest.raises(SystemExit) as exc:
            parse_args(argv)
        err = capsys.readouterr().err
        line = err.strip().splitlines()[-1]
        assert exc.value.code == 2 and line.startswith("closed_loop: error: ") and text in line, (argv, err)
    assert parse_args(["--record", str(tmp_path / "new" / "bag"), "--json", str(tmp_path / "new" / "m.json")])


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (from /proc)."""
    from pathlib import Path

    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigterm_stops_every_node(ros_env, ros_domain, tmp_path):
    """SIGTERM (timeout, CI, docker stop, systemd) left decider, safety_gate and sumo_bridge running as
    orphans (review s9/install F3): now closed_loop stops them as on Ctrl-C and exits 128 + 15."""
    import signal
    import time

    logs = tmp_path / "logs"
    proc = subprocess.Popen([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--duration", "100000",
                             "--no-baseline", "--n-vehicles", "20", "--domain-id", str(ros_domain), "--keep-logs",
                             str(logs)], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    kids: list[int] = []
    try:
        deadline = time.monotonic() + 300.0
        bridge_log = logs / "sumo_bridge_external.log"
        while time.monotonic() < deadline and proc.poll() is None:  # until the bridge simulates
            if bridge_log.exists() and "controller external; t =" in bridge_log.read_text(errors="replace"):
                break
            time.sleep(0.2)
        kids = _children(proc.pid)
        assert proc.poll() is None and len(kids) == 3, (kids, proc.poll())  # decider, safety_gate, sumo_bridge
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        leftover = [k for k in kids if _alive(k)]
        for k in leftover:  # never leave orphans, even when the test fails
            import os

            os.killpg(k, signal.SIGKILL)
    assert not leftover, f"nodes still running after SIGTERM: {leftover}"
    assert proc.returncode == 128 + signal.SIGTERM, out[-2000:] + err[-2000:]
    assert "[closed_loop] terminated by SIGTERM; the nodes are stopped" in err and "Traceback" not in err, err


#: stand-in node for the stop-sequence tests: says it is ready, then takes 1.5 s to handle SIGINT (a node that
#: finalizes); the first stand-in being stopped sends signal argv[1] to closed_loop (argv[2]: the marker that makes
#: it the first), so that signal arrives exactly while a node is being stopped, however loaded the machine
_SLOW_STOPPER = ("import os, signal, sys, time\n"
                 "def first():\n"
                 "    try:\n"
                 "        os.close(os.open(sys.argv[2], os.O_CREAT | os.O_EXCL))\n"
                 "        return True\n"
                 "    except FileExistsError:\n"
                 "        return False\n"
                 "def on_sigint(*a):\n"
                 "    if first():\n"
                 "        os.kill(os.getppid(), int(sys.argv[1]))\n"
                 "    time.sleep(1.5)\n"
                 "    sys.exit(0)\n"
                 "signal.signal(signal.SIGINT, on_sigint)\n"
                 "print('ready', flush=True)\ntime.sleep(600)")


@pytest.mark.parametrize("case", ["sigterm_during_the_stop_after_a_run", "sigint_during_the_stop_after_sigterm"])
def test_a_signal_while_the_nodes_are_being_stopped_stops_them_all(case, monkeypatch, tmp_path, capsys):
    """A SIGTERM (or Ctrl-C) that arrived while closed_loop stopped the nodes aborted the stop sequence: the
    nodes after the one being stopped kept running, and closed_loop still said "the nodes are stopped"
    (review s9/diff M1). closed_loop's own main and node_processes.start/stop; stand-in nodes, no ROS."""
    import os
    import signal
    import time

    import scene_decider.nodes.closed_loop as cl
    from scene_decider.nodes import node_processes

    real_start, started = node_processes.start, []
    # the later signal: sent by the first stand-in node closed_loop stops, from its SIGINT handler
    later = signal.SIGTERM if case == "sigterm_during_the_stop_after_a_run" else signal.SIGINT

    def fake_start(cmd, env, log):
        started.append(real_start([sys.executable, "-c", _SLOW_STOPPER, str(int(later)), str(tmp_path / "first")],
                                  env, log))
        return started[-1]

    def fake_run_bridge(args, env, logs, controller, metrics_file, peers):
        deadline = time.monotonic() + 60.0  # until every stand-in has its SIGINT handler
        while not all(p.log_path.exists() and "ready" in p.log_path.read_text() for p in started):
            assert time.monotonic() < deadline, "stand-in nodes did not start"
            time.sleep(0.05)
        if case == "sigint_during_the_stop_after_sigterm":
            os.kill(os.getpid(), signal.SIGTERM)  # mid-run: raises Terminated here
            time.sleep(30.0)
            raise AssertionError("SIGTERM did not end the run")
        return dict(_METRICS)

    monkeypatch.setattr(node_processes, "start", fake_start)
    monkeypatch.setattr(cl, "run_bridge", fake_run_bridge)
    # Ctrl-C as in a fresh closed_loop process (Python's KeyboardInterrupt): earlier tests of this pytest
    # process may have left rclpy's SIGINT handler installed, which shuts contexts down instead of raising
    sigint_before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        rc = cl.main(["--no-baseline", "--duration", "10", "--keep-logs", str(tmp_path / "logs"), "--domain-id", "7"])
        left = [p.pid for p in started if p.poll() is None]
    finally:
        signal.signal(signal.SIGINT, sigint_before)
        for p in started:  # never leave a stand-in behind, even when the test fails
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    err = capsys.readouterr().err
    assert len(started) == 2 and not left, f"still running after closed_loop ended: {left}"  # decider, safety_gate
    if case == "sigterm_during_the_stop_after_a_run":
        assert rc == 128 + signal.SIGTERM and "[closed_loop] terminated by SIGTERM; the nodes are stopped" in err, err
    else:  # the later signal is the one closed_loop ends with
        assert rc == 130 and "[closed_loop] interrupted; the nodes are stopped" in err, err


#: closed_loop's own main with stand-in nodes (they say whether they inherited SIGINT ignored, then wait) and a
#: stand-in bridge run that says "running" once both stand-ins are up, then waits for the signal; no ROS
_CLOSED_LOOP_WITH_STAND_INS = """
import signal, sys, time
import scene_decider.nodes.closed_loop as cl
from scene_decider.nodes import node_processes
real_start, started = node_processes.start, []
STAND_IN = ("import signal, time\\n"
            "print('ready, SIGINT ignored:', signal.getsignal(signal.SIGINT) is signal.SIG_IGN, flush=True)\\n"
            "time.sleep(600)")
def fake_start(cmd, env, log):
    started.append(real_start([sys.executable, "-c", STAND_IN], env, log))
    print("pid", started[-1].pid, flush=True)
    return started[-1]
def fake_run_bridge(*args):
    deadline = time.monotonic() + 60.0
    while not all(p.log_path.exists() and "ready" in p.log_path.read_text() for p in started):
        if time.monotonic() > deadline:
            raise SystemExit("the stand-in nodes did not start")
        time.sleep(0.05)
    print("running", flush=True)
    time.sleep(120.0)
    raise SystemExit("SIGINT did not end the run")
node_processes.start, cl.run_bridge = fake_start, fake_run_bridge
sys.exit(cl.main(["--no-baseline", "--duration", "10", "--keep-logs", sys.argv[1], "--domain-id", "7"]))
"""


def test_sigint_stops_closed_loop_started_with_sigint_ignored(tmp_path):
    """`closed_loop ... &` from a non-interactive shell starts it with SIGINT ignored (bash does that to
    background jobs), and Python then installs no KeyboardInterrupt handler: SIGINT did nothing, and the nodes
    inherited the SIG_IGN. Now SIGINT stops it as Ctrl-C does: the nodes stopped, exit 130."""
    import os
    import signal

    logs = tmp_path / "logs"
    kids = []
    proc = subprocess.Popen([sys.executable, "-c", _CLOSED_LOOP_WITH_STAND_INS, str(logs)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        for line in proc.stdout:  # until both stand-in nodes run
            if line.startswith("pid "):
                kids.append(int(line.split()[1]))
            if line.strip() == "running":
                break
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            raise AssertionError("SIGINT did not stop closed_loop started with SIGINT ignored") from None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        leftover = [k for k in kids if _alive(k)]
        for kid in leftover:  # never leave a stand-in behind, even when the test fails
            os.killpg(kid, signal.SIGKILL)
    stand_ins = {log: (logs / f"{log}.log").read_text() for log in ("decider", "safety_gate")}
    assert len(kids) == 2 and not leftover, f"still running after closed_loop ended: {leftover}"
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert "[closed_loop] interrupted; the nodes are stopped" in err and "Traceback" not in err, err
    for log, text in stand_ins.items():  # the nodes got the default SIGINT, as from an interactive start
        assert "ready, SIGINT ignored: False" in text, (log, text)


def test_the_end_line_names_the_nodes_still_running(monkeypatch, tmp_path):
    """ "the nodes are stopped" is checked, not assumed: a process that outlived its stop is named with its pid."""
    from scene_decider.nodes import node_processes as cl

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    proc.log_path = tmp_path / "decider.log"
    monkeypatch.setattr(cl, "STARTED", [proc])
    try:
        assert cl.stopped_state() == f"still running (stop them by hand): decider (pid {proc.pid})"
    finally:
        proc.kill()
        proc.wait()
    assert cl.stopped_state() == "the nodes are stopped"


_METRICS = {"mean_speed_mps": 8.0, "fast_lane_share": 0.1, "lane_changes": 3, "proposed_changes": 4,
            "approved_changes": 4, "gate_rejections": 0, "sumo_refused": 0, "watchdog_keeps": 0,
            "fallback_keeps": 0, "sync_timeouts": 0, "decisions": 10, "latency_p50_ms": 1.0,
            "latency_p99_ms": 2.0, "ego_collisions": 0, "scenario": "fast_lanes", "n_vehicles": 5, "seed": 0,
            "sim_time_s": 20.0}


def test_no_baseline_prints_one_run_and_one_column(capsys):
    from scene_decider.nodes.closed_loop import print_table

    learned = dict(_METRICS)
    print_table(learned, {}, "p", "DeepScene-Q")
    out = capsys.readouterr().out
    assert "rule-based (LC2013)" not in out and "DeepScene-Q + gate" in out
    print_table(learned, dict(learned), "p", "DeepScene-Q")
    assert "rule-based (LC2013)" in capsys.readouterr().out


def test_without_domain_id_closed_loop_leases_a_domain_nobody_else_holds(monkeypatch, tmp_path, capsys):
    """Without --domain-id closed_loop takes its ROS_DOMAIN_ID from scene_decider.ros_domains (an flock held
    for the run): a domain a test run or another closed loop holds is skipped, and its own is held while
    the nodes run (it picked ``1 + pid * 7919 % 100``, which a concurrent test run could share)."""
    import os

    import scene_decider.nodes.closed_loop as cl
    from scene_decider import ros_domains
    from scene_decider.nodes import node_processes

    held = ros_domains.lease_domain(start=os.getpid())  # what closed_loop would take first, if free
    seen, real_start = {}, node_processes.start

    def fake_start(cmd, env, log):
        seen.setdefault("domains", set()).add(env["ROS_DOMAIN_ID"])
        return real_start([sys.executable, "-c", "import time; time.sleep(600)"], env, log)

    def fake_run_bridge(args, env, logs, controller, metrics_file, peers):
        domain = int(env["ROS_DOMAIN_ID"])
        with pytest.raises(RuntimeError):  # held by closed_loop while its nodes run
            ros_domains.lease_domain(domains=(domain,))
        return dict(_METRICS)

    monkeypatch.setattr(node_processes, "start", fake_start)
    monkeypatch.setattr(cl, "run_bridge", fake_run_bridge)
    try:
        assert cl.main(["--no-baseline", "--duration", "10", "--keep-logs", str(tmp_path / "logs")]) == 0
    finally:
        held.release()
    assert len(seen["domains"]) == 1
    domain = int(next(iter(seen["domains"])))
    assert domain != held.domain and domain in ros_domains.DOMAINS
    assert f"ROS_DOMAIN_ID={domain}," in capsys.readouterr().out
    ros_domains.lease_domain(domains=(domain,)).release()  # and free again once closed_loop is done
