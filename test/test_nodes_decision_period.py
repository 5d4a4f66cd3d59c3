"""Decision periods longer than the decider's input_timeout lose no decision (sumo_bridge + decider + gate,
use_sim_time, sync mode: /clock jumps by 4 s or 8 s per decision while little wall time passes)."""
from __future__ import annotations

import json
import time

import pytest

from node_harness import log_text, start, stop
from scene_decider.nodes.closed_loop import COMMAND, config_file, input_remaps, node_cmd
from scene_decider.deployed_policy import shipped_policy


@pytest.mark.parametrize("decision_steps", [8, 16])
def test_long_decision_periods_lose_no_decision(decision_steps, ros_env, tmp_path):
    decisions = 10
    sim = {"use_sim_time": "true"}
    decider = start(node_cmd("scene_decider.nodes.decider", "decider", config_file("decider.param.yaml"),
                             {**sim, "autostart": "true", "policy_path": str(shipped_policy())},
                             input_remaps("decider")), ros_env, tmp_path / "decider.log")
    gate = start(node_cmd("scene_decider.nodes.safety_gate", "safety_gate", config_file("safety_gate.param.yaml"),
                          sim, input_remaps("safety_gate") + ["-r", "safety_gate:~/input/proposal:=/decider/output/proposal"]),
                 ros_env, tmp_path / "gate.log")
    metrics = tmp_path / "metrics.json"
    params = {"scenario": "fast_lanes", "n_vehicles": 40, "seed": 1, "mode": "sync", "controller": "external",
              "decision_steps": decision_steps, "duration": float(decisions * decision_steps * 0.5),
              "metrics_file": str(metrics), "wait_for_nodes": "decider,safety_gate", "wait_timeout": 120.0,
              "markers": "false", "sync_timeout": 5.0}
    bridge = start(node_cmd("sumo_bridge.node", "sumo_bridge", config_file("sumo_bridge.param.yaml"), params,
                            ["-r", f"sumo_bridge:~/input/command:={COMMAND}"]), ros_env, tmp_path / "bridge.log")
    try:
        deadline = time.monotonic() + 300
        while bridge.poll() is None:
            assert time.monotonic() < deadline, log_text(bridge)[-3000:]
            for p in (decider, gate):
                assert p.poll() is None, log_text(p)[-3000:]
            time.sleep(0.2)
        assert bridge.returncode == 0, log_text(bridge)[-3000:]
        m = json.loads(metrics.read_text())
        assert m["decisions"] == decisions
        # every decision answered by the gate in time, for a real proposal (no fallback, no watchdog)
        assert (m["sync_timeouts"], m["fallback_keeps"], m["watchdog_keeps"]) == (0, 0, 0), \
            (m, log_text(decider)[-2000:], log_text(gate)[-2000:])
        assert "input dropped" not in log_text(decider) + log_text(gate)  # no stamp ahead of a lagging /clock
    finally:
        stop(bridge)
        stop(decider)
        stop(gate)
