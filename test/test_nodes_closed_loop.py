"""The README's main command: ``closed_loop`` runs bridge, decider and gate as processes over DDS, the ego
changes lanes through the gate, and the rule-based comparison runs on the same scenario."""
from __future__ import annotations

import json
import subprocess
import sys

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
