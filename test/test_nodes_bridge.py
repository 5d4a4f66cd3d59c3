"""The sumo_bridge node's command input, as a fuzzer would try it: malformed, future-, past- and
never-published-stamped LaneChangeCommands, a flood of them, and no command at all. None of them
crashes the bridge or changes the ego's lane; each is counted, logged and reported on /diagnostics."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest
from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import RosPeer, log_text, start, stop
from scene_decider.nodes.convert import command_msg, ns_to_stamp, stamp_to_ns

S = 40_000_000_000  # [ns] the newest scene's stamp in the in-process tests


class FakeSim:
    """Records the lane changes the bridge requests."""

    def __init__(self) -> None:
        self.requests: list = []

    def request_lane_change(self, action) -> bool:
        self.requests.append(int(action))
        return True


@pytest.fixture
def bridge(ros_context):
    from rclpy.parameter import Parameter

    from sumo_bridge.node import SumoBridge

    node = SumoBridge(context=ros_context, parameter_overrides=[Parameter("mode", value="realtime")])
    node.sim = FakeSim()
    try:
        yield node
    finally:
        node.sim = None
        node.destroy_node()


def new_scene(node, stamp_ns: int = S) -> None:
    node._scene_stamp_ns, node._answered = stamp_ns, False
    node._commands.clear()


def cmd(action=Cmd.LEFT, stamp_ns=S, *, approved=True, **kw) -> Cmd:
    return command_msg(action, ns_to_stamp(stamp_ns), "/fuzzer", approved=approved, **kw)


def test_a_well_formed_command_for_the_newest_scene_is_applied(bridge):
    new_scene(bridge)
    bridge._on_command(cmd(Cmd.LEFT))
    assert bridge.sim.requests == [Cmd.LEFT] and bridge._answered
    assert bridge.metrics.approved_changes == 1 and bridge.metrics.invalid_commands == 0


def _aliased_stamp() -> Cmd:
    """sec - 1 with nanosec + 1e9: the same nanoseconds as the scene, but not a valid stamp."""
    msg = cmd(Cmd.LEFT)
    msg.header.stamp.sec -= 1
    msg.header.stamp.nanosec += 1_000_000_000
    assert stamp_to_ns(msg.header.stamp) == S
    return msg


IGNORED = [  # (what, message, counted as): not an answer to the newest scene, so never applied
    ("a stamp from the future (never published)", lambda: cmd(Cmd.LEFT, S + 2_000_000_000), "unpublished_stamp"),
    ("a stamp 1 ns after the scene", lambda: cmd(Cmd.RIGHT, S + 1), "unpublished_stamp"),
    ("nanosec outside [0, 1e9) aliasing the scene", _aliased_stamp, "malformed_stamp"),
    ("a stamp from the past", lambda: cmd(Cmd.LEFT, S - 2_000_000_000), "late"),
]


@pytest.mark.parametrize("what,make,why", IGNORED, ids=[i[0] for i in IGNORED])
def test_commands_for_other_stamps_are_ignored_and_counted(bridge, what, make, why):
    new_scene(bridge)
    bridge._on_command(make())
    assert bridge.sim.requests == [] and not bridge._answered, what
    assert bridge.metrics.ignored_commands == {why: 1}
    bridge._on_command(cmd(Cmd.KEEP, approved=False))  # the gate's real answer still counts
    assert bridge._answered and bridge.sim.requests == []


def _nan_q():
    return cmd(Cmd.LEFT, q_values=(0.1, math.nan, 0.2), confidence=0.5)


MALFORMED = [  # a command for the newest scene that is not what a gate sends: KEEP, counted
    ("unknown action 7", lambda: cmd(7, proposed_action=7), "action 7 is not"),
    ("unknown action 255, proposed LEFT", lambda: cmd(255, proposed_action=Cmd.LEFT), "action 255 is not"),
    ("unknown proposed action", lambda: cmd(Cmd.LEFT, proposed_action=9), "proposed_action 9"),
    ("a change without approval", lambda: cmd(Cmd.LEFT, approved=False), "LEFT without approval"),
    ("approved other than proposed", lambda: cmd(Cmd.LEFT, proposed_action=Cmd.RIGHT), "differs from the proposed"),
    ("a NaN Q-value", _nan_q, "non-finite Q-value"),
    ("NaN confidence", lambda: cmd(Cmd.RIGHT, confidence=math.nan), "confidence nan"),
    ("confidence 7", lambda: cmd(Cmd.RIGHT, confidence=7.0), "confidence 7.0"),
]


@pytest.mark.parametrize("what,make,text", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_a_malformed_command_answers_the_scene_as_keep(bridge, what, make, text):
    new_scene(bridge)
    bridge._on_command(make())  # before the fix: ValueError from Action(7), or the change executed
    assert bridge.sim.requests == [] and bridge._answered, what
    assert bridge.metrics.invalid_commands == 1 and text in bridge.last_event
    assert bridge.metrics.approved_changes == 0
    bridge._on_command(cmd(Cmd.LEFT))  # a second command for the same scene is a duplicate
    assert bridge.sim.requests == [] and bridge.metrics.ignored_commands == {"duplicate": 1}


def test_nan_q_values_of_a_keep_are_harmless(bridge):
    """The gate copies the proposal's Q-values into a rejection: only an approved change must be clean."""
    new_scene(bridge)
    bridge._on_command(cmd(Cmd.KEEP, approved=False, proposed_action=Cmd.LEFT, q_values=(math.nan,) * 3,
                           confidence=math.nan, reason=Cmd.REASON_INVALID_INPUT))
    assert bridge._answered and bridge.metrics.invalid_commands == 0
    assert bridge.metrics.gate_rejections == {"invalid_input": 1}


def bridge_cmd(tmp_path, **params) -> list[str]:
    base = {"duration": 20.0, "warmup": 0.0, "n_vehicles": 20, "seed": 1, "markers": "false",
            "metrics_file": str(tmp_path / "metrics.json")}
    args = [sys.executable, "-m", "sumo_bridge.node", "--ros-args"]
    for k, v in {**base, **params}.items():
        args += ["-p", f"{k}:={v}"]
    return args


def test_no_command_ever_keeps_the_lane_and_says_so(ros_env, ros_context, tmp_path):
    """Sync mode without a gate: every period waits sync_timeout, then KEEP, logged and on /diagnostics."""
    from rclpy.qos import qos_profile_sensor_data

    from scene_decider.nodes import common
    from scene_decider.nodes.convert import INPUT_TYPES

    peer = RosPeer(ros_context, "diag_listener", inputs={})
    # the bridge starts only once this listener is matched (wait_for_nodes): its /diagnostics of a run this
    # short would otherwise go out before DDS discovery; the command publisher never publishes
    for t, msg_type in INPUT_TYPES.items():
        peer._subs.append(peer.node.create_subscription(msg_type, f"/sumo_bridge/output/{t}", lambda m: None,
                                                        qos_profile_sensor_data))  # best effort: matches any
    peer.node.create_publisher(Cmd, "/sumo_bridge/input/command", common.command_qos())
    proc = start(bridge_cmd(tmp_path, sync_timeout=0.05, wait_for_nodes="diag_listener"), ros_env,
                 tmp_path / "bridge.log")
    try:
        peer.wait_for("the bridge to finish", lambda: proc.poll() is not None, 300.0)
        peer.spin(0.5)
    finally:
        stop(proc)
        peer.close()
    log = log_text(proc)
    assert proc.returncode == 0, log[-3000:]
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["decisions"] == 10 and m["sync_timeouts"] == 10 and m["lane_changes"] == 0, m
    assert "within sync_timeout 0.05 s; KEEP" in log and "is the safety gate running" in log, log[-3000:]
    ours = [s for s in peer.diagnostics if s.name == "/sumo_bridge: commands"]
    assert ours and any(s.level == b"\x01" and "no command on /sumo_bridge/input/command" in s.message
                        for s in ours), ours
    assert {kv.key: kv.value for kv in ours[-1].values}["sync timeouts"] == "10"


def test_fuzzed_commands_over_dds_never_crash_the_bridge_nor_change_lanes(ros_env, ros_context, tmp_path):
    """The real bridge (sync mode) gets, for every scene, junk at about 1 kHz and one malformed answer."""
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes import common

    peer = RosPeer(ros_context, "fuzzer", inputs={})
    pub = peer.node.create_publisher(Cmd, "/sumo_bridge/input/command", common.command_qos(depth=1000))
    scenes: list[int] = []
    peer.node.create_subscription(EgoState, "/sumo_bridge/output/ego",
                                  lambda m: scenes.append(stamp_to_ns(m.header.stamp)), common.INPUT_SUB_QOS)
    for t in ("vehicles", "lanes", "signs"):  # wait_for_nodes wants every output subscribed
        from scene_decider.nodes.convert import INPUT_TYPES

        peer.node.create_subscription(INPUT_TYPES[t], f"/sumo_bridge/output/{t}", lambda m: None,
                                      common.INPUT_SUB_QOS)
    answers = [lambda s: cmd(7, s, proposed_action=7), lambda s: cmd(Cmd.LEFT, s, approved=False),
               lambda s: cmd(Cmd.LEFT, s, proposed_action=Cmd.RIGHT), lambda s: cmd(Cmd.LEFT, s, confidence=math.nan),
               lambda s: _with_bad_nanosec(cmd(Cmd.LEFT, s))]
    proc = start(bridge_cmd(tmp_path, sync_timeout=2.0, wait_for_nodes="fuzzer", duration=2.0 * 20), ros_env,
                 tmp_path / "bridge.log")
    done = 0
    try:
        deadline = time.monotonic() + 300.0
        while proc.poll() is None and time.monotonic() < deadline:
            peer.spin(0.001)
            if len(scenes) > done:
                s = scenes[done]
                for k in range(20):  # a burst: the future, the past, never published
                    pub.publish(cmd(Cmd.LEFT, s + (k + 1) * 1_000_000_000 if k % 2 else s - 1_000_000_000))
                pub.publish(answers[done % len(answers)](s))
                if done % len(answers) == len(answers) - 1:  # the aliased stamp is ignored: then a real KEEP
                    pub.publish(cmd(Cmd.KEEP, s, approved=False))
                done += 1
    finally:
        stop(proc)
        peer.close()
    log = log_text(proc)
    assert proc.returncode == 0 and "Traceback" not in log, log[-3000:]
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["decisions"] == 20 and m["lane_changes"] == 0 and m["approved_changes"] == 0, m
    assert m["invalid_commands"] == 16 and m["sync_timeouts"] == 0, m  # 4 of each 5 scenes malformed
    assert m["ignored_commands"]["malformed_stamp"] == 4, m
    assert m["ignored_commands"]["unpublished_stamp"] + m["ignored_commands"].get("late", 0) >= 20 * 10, m
    assert "malformed command from '/fuzzer'" in log and "was never published" in log, log[-3000:]


def _with_bad_nanosec(msg: Cmd) -> Cmd:
    msg.header.stamp.sec -= 1
    msg.header.stamp.nanosec += 1_000_000_000
    return msg


def test_an_unknown_parameter_name_is_refused(ros_env):
    res = subprocess.run([sys.executable, "-m", "sumo_bridge.node", "--ros-args", "-p", "n_vehicle:=5"],
                         env=ros_env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "unknown parameter n_vehicle (did you mean n_vehicles?)" in res.stderr, res.stderr


@pytest.mark.parametrize("sensor_range", ["1.0", "7.25", "7.9"])
def test_a_sensor_range_that_would_state_unknown_is_refused(ros_env, sensor_range):
    """At <= 7.25 m the bridge published perception_range 0 = 'unknown', so the gate assumed 80 m (review
    s9/install F1); every accepted value states a positive range (8 m: 0.75 m)."""
    res = subprocess.run([sys.executable, "-m", "sumo_bridge.node", "--ros-args", "-p",
                          f"sensor_range:={sensor_range}"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"parameter sensor_range must be a floating-point number in [8.0, 1000.0] [m], got {sensor_range}" \
        in res.stderr and "0 means 'unknown'" in res.stderr, res.stderr


def test_the_bridge_and_simconfig_accept_the_same_sensor_ranges():
    """SimConfig took 7.25 m < sensor_range < 8 m, the bridge's parameter only >= 8 m (review s9/diff L8): one bound."""
    from sumo_bridge.node import SENSOR_RANGE_MIN
    from sumo_bridge.sim import SimConfig

    assert SimConfig(sensor_range=SENSOR_RANGE_MIN).sensor_range == 8.0  # the parameter's min_value, inclusive
    with pytest.raises(ValueError, match="SimConfig.sensor_range must be a finite number >= 8"):
        SimConfig(sensor_range=math.nextafter(SENSOR_RANGE_MIN, 0.0))


def test_the_bridge_does_not_import_the_closed_loop_launcher():
    """sumo_bridge/node.py took path_problem from scene_decider.nodes.closed_loop, the launcher script (review s9/diff
    L9): it lives in the ROS-free scene_decider.output_paths, one definition for both."""
    import ast
    from pathlib import Path

    import scene_decider.nodes.closed_loop as closed_loop
    import scene_decider.output_paths as output_paths
    import sumo_bridge.node as node

    imported = {n.module for n in ast.walk(ast.parse(Path(node.__file__).read_text())) if isinstance(n, ast.ImportFrom)}
    assert "scene_decider.nodes.closed_loop" not in imported and "scene_decider.output_paths" in imported
    assert node.path_problem is closed_loop.path_problem is output_paths.path_problem


def test_an_unwritable_metrics_file_is_refused_before_the_run(ros_env, tmp_path):
    """It was found only after the whole run: a traceback, exit 1 and the metrics lost (review s9/install F4)."""
    (tmp_path / "a_file").write_text("")
    for path, why in ((tmp_path / "a_file" / "m.json", "cannot be created: "), (tmp_path, "is a directory")):
        res = subprocess.run([sys.executable, "-m", "sumo_bridge.node", "--ros-args", "-p", f"metrics_file:={path}",
                              "-p", "duration:=1.0"], env=ros_env, capture_output=True, text=True, timeout=120)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert f"parameter metrics_file '{path}' {why}" in res.stderr, res.stderr


def test_metrics_that_cannot_be_written_at_the_end_are_logged_and_exit_1(bridge, tmp_path, caplog):
    """The parent checked at start-up may be gone by the end: the metrics are logged first, then one error line."""
    from sumo_bridge.node import drive

    blocker = tmp_path / "gone"
    blocker.write_text("")  # a file where the metrics' directory should be
    bridge.p["metrics_file"] = str(blocker / "m.json")
    bridge.sim = None
    bridge.start = lambda spin: None
    bridge.run_realtime = lambda spin: setattr(bridge, "done", True)
    logged = []
    bridge.get_logger().info = lambda text, **kw: logged.append(("info", text))
    bridge.get_logger().error = lambda text, **kw: logged.append(("error", text))
    with pytest.raises(SystemExit) as exit_info:
        drive(bridge, lambda timeout: None)
    assert exit_info.value.code == 1
    assert [level for level, _ in logged] == ["info", "error"] and logged[0][1].startswith("metrics: {"), logged
    assert f"could not write metrics_file '{blocker / 'm.json'}'" in logged[1][1], logged


def test_metrics_that_cannot_be_written_after_an_interrupt_keep_the_interrupts_exit(bridge, tmp_path):
    """After SIGINT the failed write turned the interrupt into SystemExit(1) (review s9/diff L11): now the error is
    logged and the interrupt goes on to common.run, which ends the node as on any interrupt."""
    from sumo_bridge.node import drive

    blocker = tmp_path / "gone"
    blocker.write_text("")
    bridge.p["metrics_file"] = str(blocker / "m.json")
    bridge.sim = None
    bridge.start = lambda spin: None

    def interrupted(spin):
        raise KeyboardInterrupt

    bridge.run_realtime = interrupted
    logged = []
    bridge.get_logger().info = lambda text, **kw: logged.append(("info", text))
    bridge.get_logger().error = lambda text, **kw: logged.append(("error", text))
    with pytest.raises(KeyboardInterrupt):
        drive(bridge, lambda timeout: None)
    assert [level for level, _ in logged] == ["info", "error"], logged
    assert f"could not write metrics_file '{blocker / 'm.json'}'" in logged[1][1], logged


def test_a_publish_after_a_signal_shut_the_context_down_is_a_clean_shutdown(ros_context, tmp_path, caplog):
    """SIGINT/SIGTERM between the loop's rclpy.ok() check and a publish gave "RCLError: Failed to publish:
    publisher's context is invalid" with a traceback, exit 1 (review s9/install F10): now it ends as any
    shutdown does, with the metrics written."""
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from sumo_bridge.node import SumoBridge, drive

    node = SumoBridge(context=ros_context, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("metrics_file", value=str(tmp_path / "m.json"))])
    node.start = lambda spin: None

    def signal_then_publish(spin):
        ros_context.shutdown()  # what rclpy's SIGINT/SIGTERM handler does
        node.publish_diagnostics(force=True)  # the loop's next publish

    node.run_realtime = signal_then_publish
    try:
        with pytest.raises(ExternalShutdownException):
            drive(node, lambda timeout: None)
    finally:
        node.destroy_node()
    assert json.loads((tmp_path / "m.json").read_text())["decisions"] == 0


def test_commands_while_sumo_drives_are_counted_as_such_not_as_late(ros_context):
    """With controller rule_based a peer's commands were ignored (right) but counted as 'late' (review s9/install)."""
    from rclpy.parameter import Parameter

    from sumo_bridge.node import SumoBridge

    node = SumoBridge(context=ros_context, parameter_overrides=[Parameter("controller", value="rule_based")])
    node.sim = FakeSim()
    try:
        new_scene(node)
        node._on_command(cmd(Cmd.LEFT))
        new_scene(node, S + 2_000_000_000)
        node._on_command(cmd(Cmd.LEFT))  # for the previous scene
        assert node.sim.requests == [] and node.metrics.ignored_commands == {"rule_based_controller": 2}
    finally:
        node.sim = None
        node.destroy_node()


def test_the_clock_stands_before_the_first_scene_while_the_bridge_waits(ros_context):
    """While the bridge waits for its peers the clock stood at the first scene's stamp: the gate's watchdog
    KEEP of that wait (after watchdog_timeout without inputs, stamped with the clock) then carried the first
    scene's stamp, the gate counted that scene as answered (no stamp gets two commands) and never answered
    it: one sync timeout in every closed loop whose decider took longer than 3 s to come up (seen at load 4+).
    Now the clock stands just before it (and the KEEP is ignored as before_first_scene)."""
    from rclpy.parameter import Parameter

    from sumo_bridge.node import CLOCK_LEAD, SumoBridge

    node = SumoBridge(context=ros_context, parameter_overrides=[
        Parameter("n_vehicles", value=10), Parameter("wait_for_nodes", value="nobody"),
        Parameter("wait_timeout", value=0.1)])
    clocks = []
    node._publish_clock = clocks.append
    try:
        node.start(lambda timeout: time.sleep(timeout))
        waiting = list(clocks)
        scene = node.publish_scene()
    finally:
        if node.sim is not None:
            node.sim.close()
        node.destroy_node()
    assert waiting == [scene.stamp - CLOCK_LEAD] and 0 < CLOCK_LEAD < 1e-3, (waiting, scene.stamp)
    assert clocks[-1] == scene.stamp  # the scene goes out with its own time on the clock
