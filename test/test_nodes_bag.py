"""bag_record / bag_replay over real DDS: a closed-loop run is recorded into rosbag2-compatible MCAP,
read back by independent readers (rosbags, mcap_ros2), and replayed twice into fresh deciders, which
decide exactly as the live decider did."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from rclpy.serialization import deserialize_message
from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import RosPeer, log_text, make_policy, simple_scene, start, stamp_of, stop
from scene_decider.nodes.closed_loop import config_file, input_remaps

INPUTS = [f"/sumo_bridge/output/{t}" for t in ("vehicles", "lanes", "signs", "ego")]
PROPOSAL = "/decider/output/proposal"
DURATION = 40.0  # [s] simulated: 20 decision periods


def module(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", name, *args]


def decider_cmd(policy: Path) -> list[str]:
    return module("scene_decider.nodes.decider", "--ros-args", "-p", "autostart:=true", "-p",
                  f"policy_path:={policy}", "-p", "use_sim_time:=true", *input_remaps("decider"))


def decision(msg: Cmd) -> tuple:
    return stamp_of(msg), msg.action, tuple(float(q) for q in msg.q_values), msg.reason, msg.reason_text


def test_record_then_replay_twice_gives_identical_decisions(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "policy", seed=3)  # random weights: Q-values differ from scene to scene
    bag = tmp_path / "bag"
    procs = {}
    try:
        procs["recorder"] = start(module("scene_decider.nodes.bag_record", "-o", str(bag), "--topics", *INPUTS,
                                         PROPOSAL, "--ros-args", "-p", "use_sim_time:=true"),
                                  ros_env, tmp_path / "record.log")
        procs["decider"] = start(decider_cmd(policy), ros_env, tmp_path / "decider.log")
        procs["gate"] = start(module("scene_decider.nodes.safety_gate", "--ros-args", "--params-file",
                                     str(config_file("safety_gate.param.yaml")), "-p", "use_sim_time:=true",
                                     *input_remaps("safety_gate"), "-r",
                                     "safety_gate:~/input/proposal:=/decider/output/proposal"),
                              ros_env, tmp_path / "gate.log")
        deadline = time.monotonic() + 120
        while f"recording {PROPOSAL}" not in log_text(procs["recorder"]):  # the decider's proposals from the start
            assert time.monotonic() < deadline and all(p.poll() is None for p in procs.values()), \
                "\n".join(log_text(p)[-2000:] for p in procs.values())
            time.sleep(0.1)
        bridge = start(module("sumo_bridge.node", "--ros-args", "-p", f"duration:={DURATION}", "-p", "n_vehicles:=40",
                              "-p", "seed:=1", "-p", "wait_for_subscribers:=3", "-p", "markers:=false",
                              "-r", "sumo_bridge:~/input/command:=/safety_gate/output/command"),
                       ros_env, tmp_path / "bridge.log")
        procs["bridge"] = bridge
        deadline = time.monotonic() + 180
        while bridge.poll() is None and time.monotonic() < deadline:
            for name, p in procs.items():
                assert name == "bridge" or p.poll() is None, f"{name} died:\n{log_text(p)[-3000:]}"
            time.sleep(0.2)
        assert bridge.returncode == 0, log_text(bridge)[-3000:]
        time.sleep(0.5)  # let the recorder take the last proposal
    finally:
        for p in procs.values():
            stop(p)
    assert "wrote" in log_text(procs["recorder"]), log_text(procs["recorder"])

    # ---- an independent reader: rosbags (metadata.yaml + MCAP, message definitions from the schemas)
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {}
        for c in reader.connections:
            types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
        store.register(types)
        stamps = {}
        for conn, _, raw in reader.messages():
            m = store.deserialize_cdr(raw, conn.msgtype)
            stamps.setdefault(conn.topic, []).append(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec)
    assert all(counts[t] == DURATION / 2 for t in INPUTS), counts
    assert len({tuple(stamps[t]) for t in INPUTS}) == 1, "the four inputs share their stamps"
    assert counts[PROPOSAL] >= DURATION / 2 - 1
    # ... and mcap_ros2 decodes the same file
    from mcap_ros2.reader import read_ros2_messages

    mcap_file = next(bag.glob("*.mcap"))
    decoded = list(read_ros2_messages(str(mcap_file), topics=[INPUTS[0]]))
    assert [len(m.ros_msg.vehicles) for m in decoded] and len(decoded) == DURATION / 2

    # live decisions, from the bag
    from mcap.reader import make_reader

    with open(mcap_file, "rb") as fh:
        live = [decision(deserialize_message(msg.data, Cmd))
                for _, _, msg in make_reader(fh).iter_messages(topics=[PROPOSAL])]
    live = {d[0]: d for d in live if d[3] != Cmd.REASON_DECIDER_FALLBACK}

    # ---- replay twice into a fresh decider: once at 20x recorded speed, once as fast as possible
    replays = []
    for i, pace in enumerate((["--rate", "20"], ["--fast"])):
        t = RosPeer(ros_context, f"replay_test_{i}", inputs=dict(zip(("vehicles", "lanes", "signs", "ego"), INPUTS)))
        proposals = t.listen(PROPOSAL)
        decider = start(decider_cmd(policy), ros_env, tmp_path / f"replay_decider_{i}.log")
        try:
            t.wait_matched((decider,), outputs=(PROPOSAL,))
            # one scene stamped before anything in the bag, until it is answered: DDS has matched both ways
            t.prime(proposals, (decider,), make_scene=lambda: simple_scene(1e-3 * (1 + len(proposals))))
            proposals.clear()
            t0 = time.monotonic()
            replay = start(module("scene_decider.nodes.bag_replay", str(bag), "--topics", *INPUTS, "--clock", "stamps",
                                  "--await", PROPOSAL, *pace), ros_env, tmp_path / f"replay_{i}.log")
            try:
                t.wait_for("the replay to finish", lambda: replay.poll() is not None, 180.0, (decider,))
            finally:
                stop(replay)
            wall = time.monotonic() - t0
            out = log_text(replay)
            assert replay.returncode == 0, out
            assert f"published {4 * int(DURATION / 2)} of {4 * int(DURATION / 2)} messages" in out
            assert "no answer" not in out, out
            t.spin(0.3)
        finally:
            stop(decider)
            t.close()
        if pace[0] == "--rate":  # recorded speed / 20: at least the recorded span / 20 of wall time
            assert wall >= (DURATION / 2 - 1) * 2.0 / 20
        replays.append([decision(p) for p in proposals if p.reason != Cmd.REASON_DECIDER_FALLBACK
                        or "missing" not in p.reason_text])
    first, second = replays
    assert len(first) == DURATION / 2, first
    assert first == second
    assert {d[0] for d in first} == {s / 1e9 for s in stamps[INPUTS[0]]}
    assert len(live) >= DURATION / 2 - 1 and all(live[s] == d for s, d in ((d[0], d) for d in first) if s in live)
    assert len({d[2] for d in first}) > 1  # the Q-values really depend on the scene
