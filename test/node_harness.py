"""Helpers for the node integration tests (test_nodes_*.py): scenes, a test-side ROS node, processes.

The test process talks to the nodes through one rclpy node on the test's own ROS_DOMAIN_ID
(``ros_context`` fixture). Every wait spins that node and is bounded by a generous timeout; matching
is awaited with get_subscription_count()/get_publisher_count(), never with sleeps.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.nodes import common
from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages, seconds_to_stamp, stamp_to_seconds
from scene_decider.scene import EgoState, Lane, Scene, Vehicle, VehicleClass

#: the input topics the tests publish on; nodes are remapped onto them
INPUT_TOPICS = {t: f"/test/{t}" for t in INPUT_TYPES}
STARTUP_TIMEOUT = 60.0  # [s] a node process importing torch on a loaded 2-core machine


def remaps(node: str, *, proposal: str | None = None) -> list[str]:
    """--ros-args remapping the node's ~/input/<topic> onto INPUT_TOPICS (and the gate's proposal input)."""
    args = []
    for t, topic in INPUT_TOPICS.items():
        args += ["-r", f"{node}:~/input/{t}:={topic}"]
    if proposal is not None:
        args += ["-r", f"{node}:~/input/proposal:={proposal}"]
    return args


def simple_scene(stamp: float, *, ego_lane: int = 1, ego_s: float = 100.0, ego_speed: float = 8.0,
                 vehicles: tuple[Vehicle, ...] = (), n_lanes: int = 3, in_progress: bool = False) -> Scene:
    return Scene(stamp=stamp,
                 ego=EgoState(s=ego_s, lane_index=ego_lane, speed=ego_speed, desired_speed=10.0,
                              lane_change_in_progress=in_progress, lane_change_direction=0),
                 vehicles=vehicles, lanes=tuple(Lane(index=i, passable=True) for i in range(n_lanes)))


def car(vid: str, s: float, lane: int, speed: float = 8.0, length: float = 4.5) -> Vehicle:
    return Vehicle(id=vid, vehicle_class=VehicleClass.CAR, s=s, lane_index=lane, speed=speed, length=length)


def node_command(module: str, *ros_args: str, params: dict | None = None) -> list[str]:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for k, v in (params or {}).items():
        cmd += ["-p", f"{k}:={v}"]
    return cmd + list(ros_args)


def start(cmd: list[str], env: dict, log: Path) -> subprocess.Popen:
    fh = open(log, "w")  # noqa: SIM115 - closed by stop()
    proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    proc.log_file = fh  # type: ignore[attr-defined]
    proc.log_path = log  # type: ignore[attr-defined]
    return proc


def start_decider(env: dict, log: Path, **params) -> subprocess.Popen:
    """A decider process on INPUT_TOPICS (``remaps``), each of ``params`` a ``-p name:=value``."""
    return start(node_command("scene_decider.nodes.decider", *remaps("decider"), params=params), env, log)


def stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL; closes the log file. Safe on dead processes."""
    if proc is None:
        return
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
            proc.wait(timeout=wait)
        except (subprocess.TimeoutExpired, ProcessLookupError):
            continue
    fh = getattr(proc, "log_file", None)
    if fh is not None:
        fh.close()


def log_text(proc: subprocess.Popen) -> str:
    fh = getattr(proc, "log_file", None)
    if fh is not None and not fh.closed:
        fh.flush()
    return Path(proc.log_path).read_text() if hasattr(proc, "log_path") else ""


class RosPeer:
    """Publishes inputs, collects LaneChangeCommands and diagnostics."""

    def __init__(self, context, name: str = "test_harness", inputs: dict[str, str] = INPUT_TOPICS) -> None:
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.inputs = {t: self.node.create_publisher(INPUT_TYPES[t], topic, common.INPUT_PUB_QOS)
                       for t, topic in inputs.items()}
        self.received: dict[str, list] = {}
        self.diagnostics: list = []
        self._subs = [self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                                    lambda m: self.diagnostics.extend(m.status), 50)]

    def listen(self, topic: str, qos=None) -> list[LaneChangeCommand]:
        out: list = self.received.setdefault(topic, [])
        self._subs.append(self.node.create_subscription(LaneChangeCommand, topic, out.append,
                                                        qos or common.command_qos(depth=1000)))
        return out

    def spin(self, seconds: float = 0.05) -> None:
        end = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.01, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def wait_for(self, what: str, predicate: Callable[[], bool], timeout: float = 30.0,
                 procs: tuple[subprocess.Popen, ...] = ()) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.args[2] if len(p.args) > 2 else p.args}:\n{log_text(p)[-3000:]}"
                                 for p in procs)
                raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{logs}")
            for p in procs:
                if p.poll() is not None:
                    raise AssertionError(f"process {p.args} exited with {p.returncode} while waiting for "
                                         f"{what}:\n{log_text(p)[-3000:]}")
            self.executor.spin_once(timeout_sec=0.01)

    def wait_matched(self, procs=(), timeout: float = STARTUP_TIMEOUT, outputs: tuple[str, ...] = ()) -> None:
        """Every input publisher has a subscriber, and every listened topic a publisher."""
        self.wait_for("input subscribers", lambda: all(p.get_subscription_count() > 0 for p in self.inputs.values()),
                      timeout, procs)
        for topic in outputs:
            self.wait_for(f"a publisher on {topic}", lambda t=topic: self.node.count_publishers(t) > 0, timeout, procs)

    def prime(self, answers: list, procs=(), timeout: float = STARTUP_TIMEOUT, make_scene=None) -> None:
        """Publish fresh scenes every 0.25 s until one is answered on ``answers``.

        Matching is seen from both ends at slightly different times: a subscriber that already
        counts for our publisher may not yet accept its data. Priming makes the first real check
        independent of that.
        """
        make_scene = make_scene or (lambda: simple_scene(self.now()))
        deadline = time.monotonic() + timeout
        while True:
            n = len(answers)
            self.publish_scene(make_scene())
            end = time.monotonic() + 0.25
            while time.monotonic() < end and len(answers) == n:
                self.executor.spin_once(timeout_sec=0.01)
            if len(answers) > n:
                # let answers to earlier primes drain before the test proper starts
                self.spin(0.2)
                return
            for p in procs:
                if p.poll() is not None:
                    raise AssertionError(f"process {p.args} exited with {p.returncode}:\n{log_text(p)[-3000:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no answer to input within {timeout} s")

    def publish_scene(self, scene: Scene, *, order=("vehicles", "lanes", "signs", "ego"), mutate=None) -> None:
        msgs = scene_to_messages(scene)._asdict()
        if mutate is not None:
            mutate(msgs)
        for t in order:
            self.inputs[t].publish(msgs[t])

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds / 1e9

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def stamp_of(msg) -> float:
    return stamp_to_seconds(msg.header.stamp)


__all__ = ["INPUT_TOPICS", "STARTUP_TIMEOUT", "RosPeer", "car", "log_text", "node_command", "remaps",
           "seconds_to_stamp", "simple_scene", "start", "stamp_of", "stop", "qos_profile_sensor_data"]


def make_policy(path: Path, *, action: int | None = None, seed: int = 0) -> Path:
    """Save a Deep Scene-Sets policy: random weights from ``seed``, or one that always prefers ``action``.

    With ``action`` the Q head's last layer is zeroed and its bias set to 1 for ``action`` (0 for the
    others), so Q = e_action whatever the scene.
    """
    import torch

    from scene_decider import policy
    from scene_decider.models import ModelConfig, build_model

    torch.manual_seed(seed)
    config = ModelConfig.paper("scene_sets")
    model = build_model(config, 2)
    if action is not None:
        with torch.no_grad():
            model.head.mlp.layers[-1].weight.zero_()
            bias = torch.zeros(3)
            bias[action] = 1.0
            model.head.mlp.layers[-1].bias.copy_(bias.view(1, 1, 3).expand_as(model.head.mlp.layers[-1].bias))
    return policy.save(path, model, config, metadata={"test": True})
