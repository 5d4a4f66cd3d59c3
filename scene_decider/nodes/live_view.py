"""``live_view``: the scene graph, the Q-values, the proposal and the gate's decision in Foxglove, live.

    live_view                                   # ROS: the closed loop's topics -> ws://127.0.0.1:8765
    live_view --port 8766 --inputs /perception  # other topic names (PREFIX/{vehicles,lanes,signs,ego})
    live_view --topic vehicles=/perception/objects --topic ego=/localization/ego   # one role's topic
    live_view --bag bags/run1                   # no ROS: serve a recorded bag at its recorded speed
    closed_loop --foxglove                      # the closed loop with this view (port 8765)

Open the Foxglove app (https://app.foxglove.dev or the desktop app), "Open connection" ->
"Foxglove WebSocket" -> ``ws://localhost:8765``, and import the layout ``config/foxglove_layout.json``.

A Foxglove WebSocket server (foxglove-sdk) with these channels:

    /live/scene     foxglove.SceneUpdate (protobuf): the ego (green), vehicles (coloured by class),
                    lane borders and the graph builder's leader/follower edges (the graph Graph-Q
                    sees), in frame ``road``: x = s along the road [m], y = lane index x 3.2 m
    /live/tf        foxglove.FrameTransforms: ``road`` -> ``ego`` (the ego's position), so the 3D
                    panel can follow the ego; ``world`` -> ``road`` identity (a root frame)
    /live/proposal  JSON: the decider's proposal: action, Q-values (q_keep, q_left, q_right), confidence
    /live/gate      JSON: the gate's decision: approved, executed action, proposed action, reason
                    (name and text)

Inputs (ROS mode): the four scene topics (``--inputs PREFIX``/{vehicles,lanes,signs,ego}, default
``/sumo_bridge/output``; ``--topic ROLE=TOPIC`` for one role), matched by
:class:`scene_decider.nodes.sync.SceneSynchronizer`, the proposal and the gated command
(``--proposal``, ``--command``). Bag mode reads a rosbag2 bag with
:func:`scene_decider.bag_reading.iter_bag_messages` (no rclpy) and finds its four inputs as
``dataset-from-bag`` does (:func:`scene_decider.recorded_dataset.input_topics`: by message type,
``--topic ROLE=TOPIC`` where the bag has several topics of a type, ``--inputs PREFIX`` for all four),
so a recording of ``closed_loop --record`` or of a car's own topics replays here; ``bag_replay`` into
a running ``live_view`` works too. A bag that cannot be read is one line on stderr and exit status 2.
The recorded MCAP bags themselves open in Foxglove directly (profile ros2, ros2msg schemas, CDR).
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from scene_decider.nodes.input_topics import INPUT_TOPICS
from scene_decider.recorded_dataset import no_signs, topic_override
from scene_decider.scene import Scene

DEFAULT_INPUTS = "/sumo_bridge/output"  # ROS mode: prefix of the four scene topics

LANE_WIDTH_VIS = 3.2  # [m] lateral spacing of lanes in the view (as sumo_bridge.markers)
TOPIC_SCENE, TOPIC_TF, TOPIC_PROPOSAL, TOPIC_GATE = "/live/scene", "/live/tf", "/live/proposal", "/live/gate"
ACTION_NAMES = {0: "KEEP", 1: "LEFT", 2: "RIGHT"}
_CLASS_COLORS = {0: (0.6, 0.6, 0.6), 1: (0.2, 0.4, 1.0), 2: (0.9, 0.5, 0.1), 3: (0.6, 0.2, 0.8)}

PROPOSAL_SCHEMA = {
    "type": "object", "title": "scene_decider.Proposal",
    "properties": {"stamp": {"type": "number", "description": "[s] stamp of the scene"},
                   "action": {"type": "integer"}, "action_name": {"type": "string"},
                   "q_keep": {"type": "number"}, "q_left": {"type": "number"}, "q_right": {"type": "number"},
                   "confidence": {"type": "number"}, "source": {"type": "string"},
                   "reason_name": {"type": "string"}, "reason_text": {"type": "string"}}}
GATE_SCHEMA = {
    "type": "object", "title": "scene_decider.GateDecision",
    "properties": {"stamp": {"type": "number"}, "approved": {"type": "boolean"},
                   "action": {"type": "integer"}, "action_name": {"type": "string"},
                   "proposed_action": {"type": "integer"}, "proposed_name": {"type": "string"},
                   "reason": {"type": "integer"}, "reason_name": {"type": "string"},
                   "reason_text": {"type": "string"}}}


def reason_names() -> dict[int, str]:
    """LaneChangeCommand.REASON_* value -> name without the prefix (NONE, UNSAFE_LEADER, ...)."""
    from scene_decider_msgs.msg import LaneChangeCommand

    return {int(getattr(LaneChangeCommand, n)): n[len("REASON_"):] for n in dir(LaneChangeCommand)
            if n.startswith("REASON_")}


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def proposal_record(msg) -> dict:
    """The /live/proposal JSON of a LaneChangeCommand proposal (rclpy or rosbags message)."""
    q = [float(x) for x in msg.q_values] if len(msg.q_values) == 3 else [float("nan")] * 3
    names = reason_names()
    rec = {"stamp": _stamp_s(msg), "action": int(msg.action), "action_name": ACTION_NAMES.get(int(msg.action), "?"),
           "confidence": float(msg.confidence), "source": str(msg.source),
           "reason_name": names.get(int(msg.reason), str(msg.reason)), "reason_text": str(msg.reason_text)}
    rec.update({k: v for k, v in zip(("q_keep", "q_left", "q_right"), q) if np.isfinite(v)})
    return rec


def gate_record(msg) -> dict:
    """The /live/gate JSON of a gated LaneChangeCommand."""
    names = reason_names()
    return {"stamp": _stamp_s(msg), "approved": bool(msg.approved), "action": int(msg.action),
            "action_name": ACTION_NAMES.get(int(msg.action), "?"), "proposed_action": int(msg.proposed_action),
            "proposed_name": ACTION_NAMES.get(int(msg.proposed_action), "?"), "reason": int(msg.reason),
            "reason_name": names.get(int(msg.reason), str(msg.reason)), "reason_text": str(msg.reason_text)}


def _timestamp(t: float):
    from foxglove.messages import Timestamp

    from scene_decider.nodes.convert import seconds_to_ns

    sec, nsec = divmod(seconds_to_ns(t), 1_000_000_000)
    return Timestamp(sec, nsec)


def graph_edges(scene: Scene) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """The graph builder's edges (``all_close``) as ((s, lane), (s, lane)) pairs, each undirected pair once."""
    from scene_decider.features import FeatureConfig, scene_features
    from scene_decider.graphs import GraphConfig, build_graphs

    d = FeatureConfig().d_max
    feats = scene_features(scene)
    if not len(feats.vehicles):
        return []
    g = build_graphs(feats.vehicles, np.array([len(feats.vehicles)]), None, None, GraphConfig(), d)
    ego = scene.ego
    pos = [(ego.s, float(ego.lane_index))] + [(ego.s + r[0] * d, ego.lane_index + float(round(r[2])))
                                             for r in feats.vehicles]
    return [(pos[a], pos[b]) for a, b in zip(g.src.tolist(), g.dst.tolist()) if a < b]


def scene_update(scene: Scene, lane_width: float = LANE_WIDTH_VIS):
    """foxglove.SceneUpdate of a Scene: vehicle boxes, lane borders, graph edges (frame = the scene's)."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        TextPrimitive,
        Vector3,
    )

    ts, frame = _timestamp(scene.stamp), scene.frame_id
    ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def pose(x: float, y: float, z: float) -> Pose:
        return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=ident)

    ego = scene.ego
    boxes = [("ego", ego.s, ego.lane_index, ego.length, ego.width, (0.1, 0.8, 0.2))]
    boxes += [(v.id, v.s, v.lane_index, v.length, v.width, _CLASS_COLORS.get(int(v.vehicle_class), (1, 1, 1)))
              for v in scene.vehicles]
    entities = []
    for vid, s, lane, length, width, rgb in boxes:
        entities.append(SceneEntity(
            timestamp=ts, frame_id=frame, id=f"vehicle/{vid}",
            cubes=[CubePrimitive(pose=pose(s, lane * lane_width, 0.75), size=Vector3(x=length, y=width, z=1.5),
                                 color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0))],
            texts=[TextPrimitive(pose=pose(s, lane * lane_width, 2.0), billboard=True, font_size=12.0,
                                 scale_invariant=True, color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=vid)]))
    d = 80.0
    lane_points = []
    for lane in scene.lanes:
        a = ego.s + lane.distance_to_start
        b = ego.s + (lane.distance_to_end if lane.distance_to_end is not None else d)
        for side in (-0.5, 0.5):
            y = (lane.index + side) * lane_width
            lane_points += [Point3(x=max(a, ego.s - d), y=y, z=0.0), Point3(x=min(b, ego.s + d), y=y, z=0.0)]
    entities.append(SceneEntity(timestamp=ts, frame_id=frame, id="lanes", lines=[LinePrimitive(
        type=LinePrimitiveLineType.LineList, pose=pose(0, 0, 0), thickness=0.1, points=lane_points,
        color=Color(r=0.8, g=0.8, b=0.8, a=0.6))]))
    edge_points = [Point3(x=s, y=lane * lane_width, z=1.6) for pair in graph_edges(scene) for s, lane in pair]
    entities.append(SceneEntity(timestamp=ts, frame_id=frame, id="graph", lines=[LinePrimitive(
        type=LinePrimitiveLineType.LineList, pose=pose(0, 0, 0), thickness=0.15, points=edge_points,
        color=Color(r=1.0, g=0.9, b=0.1, a=0.8))]))
    return SceneUpdate(entities=entities)


def frame_transforms(scene: Scene, lane_width: float = LANE_WIDTH_VIS):
    """world -> road (identity) and road -> ego (the ego's position in the view)."""
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    ts, ident = _timestamp(scene.stamp), Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=scene.frame_id,
                       translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=ident),
        FrameTransform(timestamp=ts, parent_frame_id=scene.frame_id, child_frame_id="ego",
                       translation=Vector3(x=scene.ego.s, y=scene.ego.lane_index * lane_width, z=0.0),
                       rotation=ident)])


class LiveView:
    """The Foxglove WebSocket server and its four channels (its own foxglove Context)."""

    def __init__(self, port: int = 8765, host: str = "127.0.0.1", name: str = "scene_decider live view") -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.context = foxglove.Context()
        self.scene_channel = SceneUpdateChannel(TOPIC_SCENE, context=self.context)
        self.tf_channel = FrameTransformsChannel(TOPIC_TF, context=self.context)
        self.proposal_channel = foxglove.Channel(TOPIC_PROPOSAL, schema=PROPOSAL_SCHEMA, context=self.context)
        self.gate_channel = foxglove.Channel(TOPIC_GATE, schema=GATE_SCHEMA, context=self.context)
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self.counts = {"scenes": 0, "proposals": 0, "commands": 0}

    def show_scene(self, scene: Scene, log_time_ns: int | None = None) -> None:
        self.scene_channel.log(scene_update(scene), log_time=log_time_ns)
        self.tf_channel.log(frame_transforms(scene), log_time=log_time_ns)
        self.counts["scenes"] += 1

    def show_proposal(self, msg, log_time_ns: int | None = None) -> None:
        self.proposal_channel.log(proposal_record(msg), log_time=log_time_ns)
        self.counts["proposals"] += 1

    def show_command(self, msg, log_time_ns: int | None = None) -> None:
        self.gate_channel.log(gate_record(msg), log_time=log_time_ns)
        self.counts["commands"] += 1

    def close(self) -> None:
        self.server.stop()


class SceneFeed:
    """Input messages -> scenes for the view: the nodes' synchronizer and conversion (invalid scenes skipped)."""

    def __init__(self, sync_policy: str = "exact", tolerance_s: float = 0.01, map_max_age_s: float = 1.0,
                 without_signs: bool = False) -> None:
        from scene_decider.nodes.sync import SceneSynchronizer

        self.without_signs = without_signs  # no signs topic: each vehicles message brings an empty one

        self.sync = SceneSynchronizer(tolerance_ns=round(tolerance_s * 1e9), policy=sync_policy,
                                      map_max_age_ns=round(map_max_age_s * 1e9))
        self.invalid = 0

    def add(self, role: str, msg, receive_ns: int) -> Scene | None:
        from scene_decider.nodes.convert import scene_from_messages
        from scene_decider.scene import SceneValidationError

        if role == "vehicles" and self.without_signs:
            self.sync.add("signs", no_signs(msg), receive_ns)
        matched = self.sync.add(role, msg, receive_ns)
        if matched is None or matched.reordered:
            return None
        try:
            return scene_from_messages(*matched.messages, frame_id=None)
        except SceneValidationError:
            self.invalid += 1
            return None


def serve_bag(view: LiveView, bag: str, topics: Sequence[tuple[str, str]], proposal: str, command: str,
              rate: float = 1.0, sleep=time.sleep, clock=time.monotonic, sync_policy: str = "exact",
              without_signs: bool = False) -> dict:
    """Replay a bag into the view at ``rate`` x its recorded speed (``rate`` <= 0: as fast as possible).

    The inputs are found by :func:`scene_decider.recorded_dataset.input_topics` (``topics``: its
    (role, topic) hints); a bag that cannot be read raises its ``BagError``.
    """
    from scene_decider.bag_reading import iter_bag_messages
    from scene_decider.recorded_dataset import input_topics

    roles = {topic: role for role, topic in input_topics(bag, topics, without_signs).items()}
    feed = SceneFeed(sync_policy, without_signs=without_signs)
    t0_bag = t0_wall = None
    for topic, _, log_ns, msg in iter_bag_messages(bag, [*roles, proposal, command]):
        if rate > 0:
            if t0_bag is None:
                t0_bag, t0_wall = log_ns, clock()
            wait = (log_ns - t0_bag) / 1e9 / rate - (clock() - t0_wall)
            if wait > 0:
                sleep(wait)
        if topic == proposal:
            view.show_proposal(msg, log_ns)
        elif topic == command:
            view.show_command(msg, log_ns)
        else:
            scene = feed.add(roles[topic], msg, log_ns)
            if scene is not None:
                view.show_scene(scene, log_ns)
    return dict(view.counts, invalid_scenes=feed.invalid)


def _make_node(view: LiveView, inputs: dict[str, str], proposal: str, command: str, sync_policy: str,
               without_signs: bool = False):
    """The ROS node feeding the view (rclpy imported only here)."""
    from rclpy.node import Node
    from scene_decider_msgs.msg import LaneChangeCommand

    from scene_decider.nodes import common
    from scene_decider.nodes.convert import INPUT_TYPES
    from scene_decider.nodes.qos import input_sub_qos

    class LiveViewNode(Node):
        def __init__(self) -> None:
            super().__init__("live_view")
            self.feed = SceneFeed(sync_policy, without_signs=without_signs)
            for role, msg_type in INPUT_TYPES.items():
                if role == "signs" and without_signs:
                    continue
                self.create_subscription(msg_type, inputs[role], self._on_input(role),
                                         input_sub_qos(role, sync_policy))
            self.create_subscription(LaneChangeCommand, proposal, view.show_proposal, common.command_qos())
            self.create_subscription(LaneChangeCommand, command, view.show_command, common.command_qos())
            self.get_logger().info(f"Foxglove WebSocket server on port {view.port}; inputs {inputs}, "
                                   f"proposal {proposal}, command {command}")

        def _on_input(self, role: str):
            def callback(msg) -> None:
                scene = self.feed.add(role, msg, self.get_clock().now().nanoseconds)
                if scene is not None:
                    view.show_scene(scene)
            return callback

    return LiveViewNode()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="live_view", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every interface)")
    p.add_argument("--inputs", default=None, help=f"prefix of the four scene topics (ROS mode default "
                                                 f"{DEFAULT_INPUTS}; bag mode: found by type)")
    p.add_argument("--topic", action="append", type=topic_override, default=[], metavar="ROLE=TOPIC",
                   help="the topic of one role (vehicles, lanes, signs, ego); in bag mode where the bag has "
                        "several topics of its type (as dataset-from-bag --topic)")
    p.add_argument("--proposal", default="/decider/output/proposal", help="the decider's proposals")
    p.add_argument("--command", default="/safety_gate/output/command", help="the gate's commands")
    p.add_argument("--sync-policy", default="exact", choices=("exact", "latest_map"))
    p.add_argument("--without-signs", action="store_true",
                   help="no TrafficSignArray topic: every scene has no signs (as dataset-from-bag --without-signs)")
    p.add_argument("--bag", help="serve this rosbag2 bag instead of live ROS topics (no ROS needed)")
    p.add_argument("--rate", type=float, default=1.0, help="bag mode: replay speed (0: as fast as possible)")
    p.add_argument("--linger", type=float, default=0.0, help="bag mode: keep serving this long [s] after the bag")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    ns = _parser().parse_args(argv[:len(argv) - len(ros_args)])
    hints = dict(ns.topic)
    if ns.inputs is not None or not ns.bag:
        hints = {role: hints.get(role, f"{ns.inputs or DEFAULT_INPUTS}/{role}") for role in INPUT_TOPICS}
    if ns.bag:
        from scene_decider.bag_reading import BagError
        from scene_decider.recorded_dataset import input_topics

        try:
            input_topics(ns.bag, tuple(hints.items()), ns.without_signs)  # before the server: a bad bag is one line
        except BagError as exc:
            print(f"live_view: error: {exc}", file=sys.stderr)
            return 2
    view = LiveView(ns.port, ns.host)
    print(f"live_view: ws://{ns.host}:{view.port} (Foxglove: Open connection -> Foxglove WebSocket)", flush=True)
    try:
        if ns.bag:
            try:
                counts = serve_bag(view, ns.bag, tuple(hints.items()), ns.proposal, ns.command, ns.rate,
                                   sync_policy=ns.sync_policy, without_signs=ns.without_signs)
            except BagError as exc:  # found while reading (a damaged message)
                print(f"live_view: error: {exc}", file=sys.stderr)
                return 2
            print(f"live_view: bag done: {counts}", flush=True)
            time.sleep(max(ns.linger, 0.0))
            return 0
        import rclpy
        from rclpy.executors import ExternalShutdownException

        rclpy.init(args=["live_view", *ros_args])
        node = _make_node(view, hints, ns.proposal, ns.command, ns.sync_policy, ns.without_signs)
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        view.close()


if __name__ == "__main__":
    sys.exit(main())
