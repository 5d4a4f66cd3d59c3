"""safety_gate (and decider -> gate) as real processes over real DDS, own ROS_DOMAIN_ID, localhost only."""
from __future__ import annotations

import dataclasses
import math
import os
import signal
import time

import pytest
from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import (STARTUP_TIMEOUT, RosPeer, car, log_text, make_policy, node_command, remaps, simple_scene,
                          stamp_of, start, start_decider, stop)
from scene_decider.nodes import common
from scene_decider.nodes.convert import command_msg, seconds_to_stamp, stamp_to_seconds
from scene_decider.nodes.closed_loop import config_file
from scene_decider.scene import Lane

PROPOSALS = "/test/proposal"
COMMANDS = "/safety_gate/output/command"


def gate_cmd(*extra_params: tuple[str, object], proposal: str = PROPOSALS) -> list[str]:
    cmd = node_command("scene_decider.nodes.safety_gate", "--params-file", str(config_file("safety_gate.param.yaml")),
                       *remaps("safety_gate", proposal=proposal))
    for k, v in extra_params:
        cmd += ["-p", f"{k}:={v}"]
    return cmd


def test_gate_rejects_unsafe_proposals_with_the_right_reason(ros_env, ros_context, tmp_path):
    """The test plays the decider: it publishes object lists and a proposal for them."""
    gate = start(gate_cmd(("min_time_between_changes", 0.0)), ros_env, tmp_path / "gate.log")
    t = RosPeer(ros_context)
    proposals = t.node.create_publisher(Cmd, PROPOSALS, common.command_qos(0.1))
    commands = t.listen(COMMANDS)
    try:
        t.wait_matched((gate,), outputs=(COMMANDS,))
        t.wait_for("the gate's proposal subscription", lambda: proposals.get_subscription_count() > 0,
                   STARTUP_TIMEOUT, (gate,))

        def answer_for(stamp: float, timeout: float = 30.0) -> Cmd | None:
            def find():
                return next((c for c in commands if stamp_of(c) == stamp), None)
            try:
                t.wait_for(f"the gate's command for {stamp}", lambda: find() is not None, timeout, (gate,))
            except AssertionError:
                if timeout >= 30.0:
                    raise
                return None
            return find()

        def ask(scene, action=Cmd.LEFT, proposal_stamp=None, mutate=None, timeout: float = 30.0) -> Cmd | None:
            t.publish_scene(scene, mutate=mutate)
            stamp = seconds_to_stamp(scene.stamp if proposal_stamp is None else proposal_stamp)
            proposals.publish(command_msg(action, stamp, "/test", q_values=[0.0, 1.0, 0.0], confidence=0.6))
            return answer_for(stamp_to_seconds(stamp), timeout)

        # first (and until DDS has matched both ways): the newest object lists, but 3 s old -> stale input
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while True:
            cmd = ask(simple_scene(t.now() - 3.0), timeout=0.5)
            if cmd is not None and cmd.reason != Cmd.REASON_WATCHDOG:  # the proposal itself was answered
                break
            assert time.monotonic() < deadline, "the gate never answered a proposal"
        assert (cmd.action, cmd.reason) == (Cmd.KEEP, Cmd.REASON_STALE_INPUT), cmd.reason_text

        free = ask(simple_scene(t.now(), vehicles=(car("far", 160.0, 2), car("back", 40.0, 2))))
        assert (free.approved, free.action, free.reason) == (True, Cmd.LEFT, Cmd.REASON_NONE), free.reason_text
        assert free.proposed_action == Cmd.LEFT and list(free.q_values) == [0.0, 1.0, 0.0]

        cases = [
            # (scene, proposal action, expected reason, text fragment)
            (simple_scene(t.now(), vehicles=(car("lead", 106.0, 2),)), Cmd.LEFT, Cmd.REASON_UNSAFE_LEADER, "lead"),
            (simple_scene(t.now(), vehicles=(car("follow", 94.0, 2, speed=12.0),)), Cmd.LEFT,
             Cmd.REASON_UNSAFE_FOLLOWER, "follow"),
            (simple_scene(t.now(), vehicles=(car("side", 100.5, 0),)), Cmd.RIGHT, Cmd.REASON_UNSAFE_LEADER, "side"),
            (simple_scene(t.now(), ego_lane=2), Cmd.LEFT, Cmd.REASON_NO_TARGET_LANE, "no lane 3"),
            (dataclasses.replace(simple_scene(t.now()), lanes=(Lane(0, True), Lane(1, True),
                                                               Lane(2, False, distance_to_start=50.0))),
             Cmd.LEFT, Cmd.REASON_LANE_NOT_PASSABLE, "starts in 50.0 m"),
            (simple_scene(t.now(), in_progress=True), Cmd.LEFT, Cmd.REASON_CHANGE_IN_PROGRESS, "changing lanes"),
        ]
        for scene, action, reason, fragment in cases:
            scene = dataclasses.replace(scene, stamp=t.now())
            cmd = ask(scene, action)
            assert (cmd.approved, cmd.action, cmd.reason) == (False, Cmd.KEEP, reason), cmd.reason_text
            assert cmd.proposed_action == action and fragment in cmd.reason_text
            assert stamp_of(cmd) == pytest.approx(scene.stamp, abs=1e-9)

        now = t.now()
        cmd = ask(simple_scene(now), proposal_stamp=now - 2.0)
        assert (cmd.action, cmd.reason) == (Cmd.KEEP, Cmd.REASON_STALE_PROPOSAL), cmd.reason_text

        def nan_speed(m):
            m["vehicles"].vehicles[0].speed = math.nan
        cmd = ask(simple_scene(t.now(), vehicles=(car("bad", 150.0, 2),)), mutate=nan_speed)
        assert (cmd.action, cmd.reason) == (Cmd.KEEP, Cmd.REASON_INVALID_INPUT) and "speed" in cmd.reason_text

        cmd = ask(simple_scene(t.now()), action=Cmd.KEEP)  # KEEP always passes
        assert (cmd.approved, cmd.action, cmd.reason) == (True, Cmd.KEEP, Cmd.REASON_NONE)

        # object lists with no proposal at all: the per-scene watchdog answers KEEP
        scene = simple_scene(t.now())
        t.publish_scene(scene)
        cmd = answer_for(stamp_to_seconds(seconds_to_stamp(scene.stamp)))
        assert (cmd.action, cmd.approved, cmd.reason) == (Cmd.KEEP, False, Cmd.REASON_WATCHDOG)
        assert stamp_of(cmd) == pytest.approx(scene.stamp, abs=1e-9) and "0.200 s" in cmd.reason_text
        assert gate.poll() is None
    finally:
        t.close()
        stop(gate)


def test_decider_to_gate_chain_and_watchdog_after_killing_the_decider(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy), action_mask="none")
    gate = start(gate_cmd(("min_time_between_changes", 0.0), proposal="/decider/output/proposal"), ros_env,
                 tmp_path / "gate.log")
    t = RosPeer(ros_context)
    commands = t.listen(COMMANDS)
    procs = (decider, gate)
    try:
        t.wait_matched(procs, outputs=(COMMANDS, "/decider/output/proposal"))
        t.wait_for("decider and gate on every input", lambda: all(p.get_subscription_count() >= 2
                                                                  for p in t.inputs.values()), STARTUP_TIMEOUT, procs)
        t.prime(commands, procs)

        def decide(scene) -> Cmd:
            stamp = stamp_to_seconds(seconds_to_stamp(scene.stamp))
            t.publish_scene(scene)
            t.wait_for("the command for the scene", lambda: any(stamp_of(c) == stamp for c in commands), 30.0, procs)
            return next(c for c in commands if stamp_of(c) == stamp)

        # the decider always proposes LEFT; the gate lets it through only when the left lane is free
        cmd = decide(simple_scene(t.now()))
        assert (cmd.approved, cmd.action, cmd.proposed_action) == (True, Cmd.LEFT, Cmd.LEFT), cmd.reason_text
        assert cmd.source == "/safety_gate" and len(cmd.q_values) == 3
        # the test makes LEFT unsafe: a car on the left lane just ahead of the ego
        cmd = decide(simple_scene(t.now(), vehicles=(car("blocker", 103.0, 2),)))
        assert (cmd.approved, cmd.action, cmd.proposed_action, cmd.reason) == \
            (False, Cmd.KEEP, Cmd.LEFT, Cmd.REASON_UNSAFE_LEADER), cmd.reason_text
        assert "blocker" in cmd.reason_text

        # kill -9 the decider: the gate notices the lost liveliness and commands KEEP by itself
        n = len(commands)
        t_kill = time.time()
        os.killpg(decider.pid, signal.SIGKILL)
        decider.wait(timeout=10)
        def lost(c):
            return c.reason == Cmd.REASON_WATCHDOG and "liveliness" in c.reason_text
        t.wait_for("the watchdog's KEEP", lambda: any(lost(c) for c in commands[n:]), 30.0, (gate,))
        keep = next(c for c in commands[n:] if lost(c))
        assert (keep.action, keep.approved) == (Cmd.KEEP, False) and "liveliness" in keep.reason_text
        # stamped with the gate's own clock when it decided: within 200 ms of the kill
        print(f"watchdog KEEP {1e3 * (stamp_of(keep) - t_kill):.0f} ms after the kill")
        assert 0.0 < stamp_of(keep) - t_kill <= 0.2, f"watchdog KEEP {stamp_of(keep) - t_kill:.3f} s after the kill"
        # new object lists while the decider is dead are answered with KEEP at once
        scene = simple_scene(t.now())
        stamp = stamp_to_seconds(seconds_to_stamp(scene.stamp))
        t.publish_scene(scene)
        t.wait_for("KEEP for new object lists", lambda: any(stamp_of(c) == stamp for c in commands), 30.0, (gate,))
        answer = next(c for c in commands if stamp_of(c) == stamp)
        # at once ("liveliness"), not by the per-scene watchdog ("no valid proposal")
        assert (answer.action, answer.reason) == (Cmd.KEEP, Cmd.REASON_WATCHDOG) and "liveliness" in answer.reason_text
        assert gate.poll() is None
    finally:
        t.close()
        stop(decider)
        stop(gate)


def test_watchdog_and_diagnostics_run_on_wall_time_when_simulation_time_stands_still(ros_env, ros_context, tmp_path):
    """use_sim_time with no /clock at all (simulation time stays 0): the per-scene watchdog must still answer
    object lists with KEEP and /diagnostics must still come (timers on the steady clock, not the ROS clock)."""
    gate = start(gate_cmd(("use_sim_time", "true")), ros_env, tmp_path / "gate.log")
    t = RosPeer(ros_context)
    commands = t.listen(COMMANDS)
    try:
        t.wait_matched((gate,), outputs=(COMMANDS,))
        t.wait_for("the gate's /diagnostics", lambda: any(d.name.startswith("/safety_gate") for d in t.diagnostics),
                   STARTUP_TIMEOUT, (gate,))
        scene = simple_scene(0.0)  # stamped at the gate's simulation time, which never moves
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while not any(stamp_of(c) == 0.0 and c.reason == Cmd.REASON_WATCHDOG for c in commands):
            t.publish_scene(scene)
            t.spin(0.3)
            assert time.monotonic() < deadline, "no watchdog KEEP while simulation time stood still"
        cmd = next(c for c in commands if stamp_of(c) == 0.0 and c.reason == Cmd.REASON_WATCHDOG)
        assert (cmd.action, cmd.approved) == (Cmd.KEEP, False) and "0.200 s" in cmd.reason_text
        assert gate.poll() is None
    finally:
        t.close()
        stop(gate)


def test_a_simulation_restart_is_checked_again_not_ignored_for_ever(ros_env, ros_context, tmp_path):
    """use_sim_time: stamps and /clock jump 490 s back (a restarted simulation, a bag loop). The gate forgets the
    old time line (restart_jump) and approves a free change again, instead of ignoring every later set as
    reordered."""
    from rosgraph_msgs.msg import Clock as ClockMsg

    gate = start(gate_cmd(("use_sim_time", "true"), ("min_time_between_changes", 0.0)), ros_env, tmp_path / "gate.log")
    t = RosPeer(ros_context)
    proposals = t.node.create_publisher(Cmd, PROPOSALS, common.command_qos(0.1))
    clock_pub = t.node.create_publisher(ClockMsg, "/clock", 10)
    commands = t.listen(COMMANDS)
    sim = {"now": None}
    t.node.create_timer(0.02, lambda: sim["now"] is not None and clock_pub.publish(
        ClockMsg(clock=seconds_to_stamp(sim["now"]))))

    def until_approved(first: float, tries: int = 120) -> list[Cmd]:
        got = []
        for k in range(tries):
            stamp = stamp_to_seconds(seconds_to_stamp(first + 0.05 * k))
            sim["now"] = stamp + 0.02
            t.spin(0.05)
            t.publish_scene(simple_scene(stamp, vehicles=(car("far", 160.0, 2),)))
            proposals.publish(command_msg(Cmd.LEFT, seconds_to_stamp(stamp), "/test", q_values=[0.0, 1.0, 0.0],
                                          confidence=0.6))
            end = time.monotonic() + 0.25
            while time.monotonic() < end and not any(stamp_of(c) == stamp for c in commands):
                t.spin(0.01)
            got += [c for c in commands if stamp_of(c) == stamp]
            if got and got[-1].approved:
                return got
            assert gate.poll() is None
        raise AssertionError(f"no approval in {tries} scenes: {[c.reason_text for c in got][-5:]}\n"
                             f"{log_text(gate)[-2000:]}")

    try:
        t.wait_matched((gate,), outputs=(COMMANDS,))
        t.wait_for("the gate's proposal subscription", lambda: proposals.get_subscription_count() > 0,
                   STARTUP_TIMEOUT, (gate,))
        assert until_approved(500.0)[-1].action == Cmd.LEFT
        after = until_approved(10.0)  # the restart: old scenes forgotten, then a free lane is approved again
        assert after[-1].action == Cmd.LEFT and stamp_of(after[-1]) < 20.0
        t.wait_for("the restart in the log", lambda: "inputs restarted" in log_text(gate), 30.0, (gate,))
        assert gate.poll() is None
    finally:
        t.close()
        stop(gate)
