"""The ``sumo_bridge`` node: a SUMO scenario (libsumo) as a ROS 2 perception + vehicle interface.

Each decision period (``decision_steps`` x 0.5 s of simulated time) it publishes the scene the ego
senses (within the sensor range, :meth:`sumo_bridge.sim.SumoSimulation.scene`) as four messages
with one stamp, and a ``visualization_msgs/MarkerArray`` of the scene graph (vehicle boxes, lanes,
the leader/follower edges of the graph builder); it executes gated commands on the ego.

Topics (private, remappable):
    ~/output/vehicles, ~/output/lanes, ~/output/signs, ~/output/ego   reliable, depth 5
    ~/output/markers   visualization_msgs/MarkerArray (frame ``frame_id``: x = s along the road,
                       y = lane index x lane width)
    ~/input/command    scene_decider_msgs/LaneChangeCommand from the safety gate (reliable)
    /clock             rosgraph_msgs/Clock: the simulation time (run the other nodes with use_sim_time)

Stamps are simulation time [s], published on /clock, so decider and gate (``use_sim_time:=true``)
judge staleness in simulated seconds however fast the simulation runs.

Modes:
    sync      after publishing a scene the simulation waits for the gate's command for it (a command
              stamped at or after the scene), at most ``sync_timeout`` seconds of wall time
              (then KEEP); as fast as the nodes answer.
    realtime  the simulation advances ``realtime_factor`` x wall time; a command is applied when it
              arrives, if it answers the newest scene; /clock is published at 50 Hz in between.

``controller: rule_based`` lets SUMO's LC2013 drive the ego (commands are ignored); the inputs are
still published. With ``duration > 0`` the node stops after that much simulated time, writes the
metrics (:class:`DriveMetrics`) to ``metrics_file`` (JSON) if set, and exits.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from builtin_interfaces.msg import Duration as DurationMsg
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from scene_decider_msgs.msg import LaneChangeCommand
from visualization_msgs.msg import Marker, MarkerArray

from scene_decider.nodes import common
from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages, seconds_to_stamp, stamp_to_ns
from scene_decider.scene import Action, Scene

LANE_WIDTH_VIS = 3.2  # [m] lateral spacing of lanes in the markers


@dataclass
class DriveMetrics:
    """What the closed loop reports; sampled every simulation step."""

    scenario: str = ""
    controller: str = ""
    seed: int = 0
    n_vehicles: int = 0
    sim_time: float = 0.0  # [s] simulated, after warm-up
    steps: int = 0
    speed_sum: float = 0.0  # [m/s * steps]
    fast_lane_steps: int = 0
    lane_changes: int = 0
    ego_collisions: int = 0
    decisions: int = 0
    proposed_changes: int = 0  # commands whose proposed action was LEFT/RIGHT
    approved_changes: int = 0
    gate_rejections: dict[str, int] = field(default_factory=dict)  # reason name -> count (proposed changes)
    watchdog_keeps: int = 0
    fallback_keeps: int = 0
    sync_timeouts: int = 0
    sumo_refused: int = 0  # approved changes that SUMO's own check refused
    latencies: list[float] = field(default_factory=list)  # [s] wall: inputs published -> command received

    def summary(self) -> dict:
        """JSON-ready figures (None where undefined, e.g. latencies of the rule-based controller)."""
        lat = sorted(self.latencies)
        out = {
            "scenario": self.scenario, "controller": self.controller, "seed": self.seed,
            "n_vehicles": self.n_vehicles, "sim_time_s": round(self.sim_time, 3), "decisions": self.decisions,
            "mean_speed_mps": self.speed_sum / self.steps if self.steps else None,
            "fast_lane_share": self.fast_lane_steps / self.steps if self.steps else None,
            "lane_changes": self.lane_changes, "ego_collisions": self.ego_collisions,
            "proposed_changes": self.proposed_changes, "approved_changes": self.approved_changes,
            "gate_rejections": sum(self.gate_rejections.values()),
            "gate_rejections_by_reason": dict(sorted(self.gate_rejections.items())),
            "watchdog_keeps": self.watchdog_keeps, "fallback_keeps": self.fallback_keeps,
            "sync_timeouts": self.sync_timeouts, "sumo_refused": self.sumo_refused,
            "latency_p50_ms": common.percentile(lat, 50) * 1e3 if lat else None,
            "latency_p99_ms": common.percentile(lat, 99) * 1e3 if lat else None,
            "latency_max_ms": lat[-1] * 1e3 if lat else None,
        }
        return out


_REASON_NAMES = {getattr(LaneChangeCommand, n): n[len("REASON_"):].lower()
                 for n in dir(LaneChangeCommand) if n.startswith("REASON_")}


class SumoBridge(Node):
    def __init__(self, node_name: str = "sumo_bridge", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        d = lambda *a, **k: common.declare(self, *a, **k)  # noqa: E731
        d("scenario", "fast_lanes", "SUMO scenario: fast_lanes or highway", read_only=True)
        d("n_vehicles", 60, "traffic vehicles (the ego not counted)", min_value=0, max_value=400, read_only=True)
        d("seed", 0, "scenario seed: placement, driver types, SUMO's random seed", min_value=0,
          max_value=2 ** 31 - 1, read_only=True)
        d("mode", "sync", "sync (wait for the gate's command each period) or realtime", read_only=True)
        d("controller", "external", "external (apply ~/input/command) or rule_based (SUMO's LC2013 drives "
                                    "the ego)", read_only=True)
        d("duration", 0.0, "[s] simulated time to run after warm-up, then write metrics and exit; 0 runs "
                           "until shut down", min_value=0.0, max_value=1e7, read_only=True)
        d("warmup", 20.0, "[s] simulated warm-up before the first decision", min_value=0.0, max_value=3600.0,
          read_only=True)
        d("decision_steps", 4, "SUMO steps (0.5 s) per decision period", min_value=1, max_value=100,
          read_only=True)
        d("sensor_range", 80.0, "[m] along the road, ahead and behind (d_max)", min_value=1.0, max_value=1000.0,
          read_only=True)
        d("sync_timeout", 1.0, "[s] wall time a sync-mode period waits for the command, then KEEP",
          min_value=0.001, max_value=600.0)
        d("realtime_factor", 1.0, "realtime mode: simulated seconds per wall second", min_value=0.01,
          max_value=100.0, read_only=True)
        d("wait_for_subscribers", 0, "before starting, wait until every input topic has this many subscribers "
                                     "(and, with controller external, ~/input/command a publisher)",
          min_value=0, max_value=100, read_only=True)
        d("wait_timeout", 60.0, "[s] longest wait for wait_for_subscribers", min_value=0.0, max_value=3600.0,
          read_only=True)
        d("frame_id", "road", "frame of the published messages", read_only=True)
        d("markers", True, "publish ~/output/markers", read_only=True)
        d("metrics_file", "", "write the metrics as JSON here at the end (duration > 0)", read_only=True)
        self.p = {name: self.get_parameter(name).value for name in (
            "scenario", "n_vehicles", "seed", "mode", "controller", "duration", "warmup", "decision_steps",
            "sensor_range", "realtime_factor", "wait_for_subscribers", "wait_timeout", "frame_id", "markers",
            "metrics_file")}
        if self.p["mode"] not in ("sync", "realtime"):
            raise ValueError(f"parameter mode must be 'sync' or 'realtime', got {self.p['mode']!r}")
        if self.p["controller"] not in ("external", "rule_based"):
            raise ValueError(f"parameter controller must be 'external' or 'rule_based', got {self.p['controller']!r}")

        from sumo_bridge.sim import SimConfig, SumoSimulation

        self.sim = SumoSimulation(self.p["scenario"], SimConfig(decision_steps=int(self.p["decision_steps"]),
                                                                sensor_range=float(self.p["sensor_range"]),
                                                                warmup=float(self.p["warmup"]),
                                                                context_radius=max(100.0, self.p["sensor_range"]
                                                                                   + 20.0)))
        self.rule_based = self.p["controller"] == "rule_based"
        self.sim.set_sumo_lane_changes(self.rule_based)
        self.metrics = DriveMetrics(scenario=self.p["scenario"], controller=self.p["controller"],
                                    seed=int(self.p["seed"]), n_vehicles=int(self.p["n_vehicles"]))

        self.pubs = {t: self.create_publisher(msg_type, f"~/output/{t}", common.INPUT_PUB_QOS)
                     for t, msg_type in INPUT_TYPES.items()}
        self.marker_pub = self.create_publisher(MarkerArray, "~/output/markers", 1)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.cmd_sub = self.create_subscription(LaneChangeCommand, "~/input/command", self._on_command,
                                                common.command_qos())
        self._commands: list[tuple[LaneChangeCommand, float]] = []
        self._scene_stamp_ns: int | None = None
        self._published_at = 0.0
        self._answered = True
        self.done = False
        self._t_start = 0.0
        self._lane = 0
        self._base_lanes = self.sim.spec.base_lanes

    # ------------------------------------------------------------------ set-up
    def start(self, spin) -> None:
        """Reset the scenario, then wait for the peers (``spin(timeout)`` processes callbacks)."""
        self.sim.reset(seed=int(self.p["seed"]), n_vehicles=int(self.p["n_vehicles"]))
        self._t_start = self.sim.time
        self._lane = self.sim.ego_lane_index
        self._publish_clock(self._t_start)
        need = int(self.p["wait_for_subscribers"])
        if need:
            deadline = time.monotonic() + float(self.p["wait_timeout"])
            while time.monotonic() < deadline and not self._peers_ready(need):
                spin(0.05)
            if not self._peers_ready(need):
                self.get_logger().warning(f"peers not ready after {self.p['wait_timeout']} s; starting anyway")
        self.get_logger().info(f"{self.p['scenario']} with {self.p['n_vehicles']} vehicles, seed {self.p['seed']}, "
                               f"{self.p['mode']} mode, controller {self.p['controller']}; t = {self._t_start} s")

    def _peers_ready(self, need: int) -> bool:
        if any(p.get_subscription_count() < need for p in self.pubs.values()):
            return False
        return self.rule_based or self.cmd_sub.get_publisher_count() > 0

    # ------------------------------------------------------------------ publishing
    def _publish_clock(self, t: float) -> None:
        self.clock_pub.publish(Clock(clock=seconds_to_stamp(t)))

    def publish_scene(self) -> Scene:
        scene = self.sim.scene()
        if self.p["frame_id"] != scene.frame_id:
            import dataclasses

            scene = dataclasses.replace(scene, frame_id=self.p["frame_id"])
        self._publish_clock(scene.stamp)
        msgs = scene_to_messages(scene)
        self._scene_stamp_ns = stamp_to_ns(msgs.ego.header.stamp)
        self._commands.clear()
        self._answered = False
        self._published_at = time.perf_counter()
        for t in INPUT_TYPES:
            self.pubs[t].publish(getattr(msgs, t))
        if self.p["markers"]:
            self.marker_pub.publish(scene_markers(scene, msgs.ego.header.stamp))
        return scene

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: LaneChangeCommand) -> None:
        if self._scene_stamp_ns is None or self._answered or stamp_to_ns(msg.header.stamp) < self._scene_stamp_ns:
            return  # late (for an older scene) or a duplicate
        self._commands.append((msg, time.perf_counter()))
        if self.p["mode"] == "realtime":
            self._apply_pending()

    def _apply_pending(self) -> bool:
        """Apply the first command received for the newest scene; False if none has arrived."""
        if self._answered or not self._commands:
            return False
        msg, t_recv = self._commands[0]
        self._answered = True
        self._record_command(msg, t_recv - self._published_at)
        if msg.approved and msg.action != LaneChangeCommand.KEEP and not self.rule_based:
            if not self.sim.request_lane_change(Action(msg.action)):
                self.metrics.sumo_refused += 1
        return True

    def _record_command(self, msg: LaneChangeCommand, latency: float) -> None:
        m = self.metrics
        m.latencies.append(latency)
        if msg.proposed_action != LaneChangeCommand.KEEP:
            m.proposed_changes += 1
            if msg.approved:
                m.approved_changes += 1
            else:
                name = _REASON_NAMES.get(msg.reason, str(msg.reason))
                m.gate_rejections[name] = m.gate_rejections.get(name, 0) + 1
        if msg.reason == LaneChangeCommand.REASON_WATCHDOG:
            m.watchdog_keeps += 1
        elif msg.reason == LaneChangeCommand.REASON_DECIDER_FALLBACK:
            m.fallback_keeps += 1

    # ------------------------------------------------------------------ simulation
    def advance_one(self) -> None:
        self.sim.advance(1)
        m = self.metrics
        m.steps += 1
        m.speed_sum += self.sim.ego_speed
        lane = self.sim.ego_lane_index
        if lane >= self._base_lanes:
            m.fast_lane_steps += 1
        if lane != self._lane:
            m.lane_changes += 1
            self._lane = lane
        if self.sim.ego_collided:
            m.ego_collisions += 1
        m.sim_time = self.sim.time - self._t_start

    def report_progress(self) -> None:
        """Log 'progress N%' every 10 % of ``duration``."""
        duration = float(self.p["duration"])
        if duration <= 0:
            return
        pct = int(10 * (self.sim.time - self._t_start) / duration) * 10
        if pct > getattr(self, "_last_pct", 0):
            self._last_pct = pct
            self.get_logger().info(f"progress {pct}% ({self.sim.time - self._t_start:.0f} / {duration:.0f} s "
                                   f"simulated, {self.metrics.decisions} decisions)")

    def finished(self) -> bool:
        return self.p["duration"] > 0 and self.sim.time - self._t_start >= self.p["duration"] - 1e-9

    def run_sync(self, spin) -> None:
        timeout = lambda: float(self.get_parameter("sync_timeout").value)  # noqa: E731
        while rclpy.ok() and not self.finished():
            self.publish_scene()
            self.metrics.decisions += 1
            if not self.rule_based:
                deadline = time.perf_counter() + timeout()
                while not self._commands and time.perf_counter() < deadline:
                    spin(min(0.01, max(0.0, deadline - time.perf_counter())))
                if not self._apply_pending():
                    self._answered = True
                    self.metrics.sync_timeouts += 1
            for _ in range(int(self.p["decision_steps"])):
                self.advance_one()
            self.report_progress()
            spin(0.0)
        self.done = True

    def run_realtime(self, spin) -> None:
        step = self.sim.config.step_length
        factor = float(self.p["realtime_factor"])
        steps_per_decision = int(self.p["decision_steps"])
        wall0 = time.monotonic()
        sim0 = self.sim.time
        k = 0
        self.publish_scene()
        self.metrics.decisions += 1
        last_clock = 0.0
        while rclpy.ok() and not self.finished():
            next_wall = wall0 + (k + 1) * step / factor
            while True:
                now = time.monotonic()
                if now >= next_wall:
                    break
                spin(min(0.01, next_wall - now))
                if now - last_clock >= 0.02:  # interpolated /clock between SUMO steps
                    last_clock = now
                    self._publish_clock(min(sim0 + (now - wall0) * factor, sim0 + (k + 1) * step - 1e-6))
            if not self._answered and not self.rule_based and \
                    time.perf_counter() - self._published_at > float(self.get_parameter("sync_timeout").value):
                self._answered = True
                self.metrics.sync_timeouts += 1
            self.advance_one()
            self.report_progress()
            k += 1
            self._publish_clock(self.sim.time)
            if k % steps_per_decision == 0 and not self.finished():
                if not self._answered and not self.rule_based:
                    self.metrics.sync_timeouts += 1
                self.publish_scene()
                self.metrics.decisions += 1
        self.done = True

    def write_metrics(self) -> dict:
        summary = self.metrics.summary()
        path = self.p["metrics_file"]
        if path:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(str(path) + ".tmp")
            tmp.write_text(json.dumps(summary, indent=2))
            tmp.replace(path)
        self.get_logger().info("metrics: " + json.dumps(summary))
        return summary

    def destroy_node(self):
        try:
            self.sim.close()
        finally:
            return super().destroy_node()


# ---------------------------------------------------------------------------------- markers

def _color(r: float, g: float, b: float, a: float = 1.0):
    from std_msgs.msg import ColorRGBA

    return ColorRGBA(r=r, g=g, b=b, a=a)


_CLASS_COLORS = {0: (0.6, 0.6, 0.6), 1: (0.2, 0.4, 1.0), 2: (0.9, 0.5, 0.1), 3: (0.6, 0.2, 0.8)}


def scene_markers(scene: Scene, stamp, lane_width: float = LANE_WIDTH_VIS) -> MarkerArray:
    """Vehicle boxes, lane lines and the graph builder's vehicle edges, in the road frame.

    x = s along the road [m], y = lane index x ``lane_width``. Edges are those of
    :func:`scene_decider.graphs.build_graphs` (``all_close``: every vehicle and the agent to the
    leader and follower on its own, left and right lane), the graph Graph-Q sees.
    """
    from geometry_msgs.msg import Point

    import numpy as np

    from scene_decider.features import FeatureConfig, scene_features
    from scene_decider.graphs import GraphConfig, build_graphs

    frame = scene.frame_id
    lifetime = DurationMsg(sec=5)
    out = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame
    clear.header.stamp = stamp
    out.markers.append(clear)

    def marker(ns: str, mid: int, mtype: int) -> Marker:
        m = Marker(ns=ns, id=mid, type=mtype, action=Marker.ADD, lifetime=lifetime, frame_locked=False)
        m.header.frame_id = frame
        m.header.stamp = stamp
        m.pose.orientation.w = 1.0
        return m

    ego = scene.ego
    boxes = [("ego", ego.s, ego.lane_index, ego.length, ego.width, (0.1, 0.8, 0.2))]
    boxes += [(v.id, v.s, v.lane_index, v.length, v.width, _CLASS_COLORS.get(int(v.vehicle_class), (1, 1, 1)))
              for v in scene.vehicles]
    for i, (vid, s, lane, length, width, rgb) in enumerate(boxes):
        m = marker("vehicles", i, Marker.CUBE)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = float(s), lane * lane_width, 0.75
        m.scale.x, m.scale.y, m.scale.z = float(length), float(width), 1.5
        m.color = _color(*rgb)
        m.text = vid
        out.markers.append(m)
    lanes = marker("lanes", 0, Marker.LINE_LIST)
    lanes.scale.x = 0.1
    lanes.color = _color(0.8, 0.8, 0.8, 0.6)
    d = FeatureConfig().d_max
    for lane in scene.lanes:
        a = ego.s + lane.distance_to_start
        b = ego.s + (lane.distance_to_end if lane.distance_to_end is not None else d)
        for side in (-0.5, 0.5):
            y = (lane.index + side) * lane_width
            lanes.points += [Point(x=float(max(a, ego.s - d)), y=y), Point(x=float(min(b, ego.s + d)), y=y)]
    out.markers.append(lanes)
    feats = scene_features(scene)
    if len(feats.vehicles):
        g = build_graphs(feats.vehicles, np.array([len(feats.vehicles)]), None, None, GraphConfig(), d)
        pos = [(ego.s, ego.lane_index)] + [(ego.s + r[0] * d, ego.lane_index + int(round(r[2]))) for r in feats.vehicles]
        edges = marker("graph", 0, Marker.LINE_LIST)
        edges.scale.x = 0.15
        edges.color = _color(1.0, 0.9, 0.1, 0.8)
        for src, dst in zip(g.src.tolist(), g.dst.tolist()):
            if src < dst:  # each undirected pair once; self-loops skipped
                for n in (src, dst):
                    edges.points.append(Point(x=float(pos[n][0]), y=pos[n][1] * lane_width, z=1.6))
        out.markers.append(edges)
    return out


def main(args=None) -> int:
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=args)
    node = None
    rc = 0
    try:
        node = SumoBridge()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin = lambda t: executor.spin_once(timeout_sec=t)  # noqa: E731
        node.start(spin)
        if node.p["mode"] == "sync":
            node.run_sync(spin)
        else:
            node.run_realtime(spin)
        if node.done:
            node.write_metrics()
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None and node.p.get("metrics_file"):
            node.write_metrics()
    except ValueError as exc:
        print(f"sumo_bridge: {exc}", flush=True)
        rc = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
