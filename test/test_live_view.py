"""The Foxglove live view, checked with a real WebSocket client (websockets) speaking foxglove.sdk.v1."""
from __future__ import annotations

import asyncio
import base64
import json
import struct
from pathlib import Path

import pytest
from recorded_bags import BagRecorder

from scene_decider.nodes.convert import command_msg, seconds_to_stamp
from scene_decider.nodes.live_view import (
    TOPIC_GATE,
    TOPIC_PROPOSAL,
    TOPIC_SCENE,
    TOPIC_TF,
    LiveView,
    graph_edges,
    serve_bag,
)
from scene_decider.scene import EgoState, Lane, Scene, Vehicle, VehicleClass

REPO = Path(__file__).resolve().parent.parent


def scene(stamp=4.0):
    return Scene(stamp=stamp, ego=EgoState(100.0, 1, 8.0, 10.0),
                 vehicles=(Vehicle("a", VehicleClass.CAR, 120.0, 1, 7.0, 4.5),
                           Vehicle("t", VehicleClass.TRUCK, 90.0, 2, 5.0, 12.0)),
                 lanes=tuple(Lane(i, True) for i in range(3)))


def decode_protobuf(schema_b64: str, name: str, payload: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    return cls.FromString(payload)


async def connect_and_subscribe(port: int, topics=None, *, recv_timeout: float = 10.0, deadline: float | None = None,
                                alive=lambda: True, not_up=lambda: "the live view did not come up"):
    """(websocket, channels by topic): connect to a live view on ``port`` (retrying until ``deadline``,
    time.monotonic(), while ``alive()``), read its 4 advertised channels and subscribe to ``topics``
    (all channels when None) with subscription ids 1, 2, ... in that order."""
    import time

    import websockets

    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if deadline is None or time.monotonic() > deadline or not alive():
                raise AssertionError(not_up()) from None
            await asyncio.sleep(0.2)
    assert ws.subprotocol == "foxglove.sdk.v1"
    channels: dict[str, dict] = {}
    while len(channels) < 4:
        msg = json.loads(await asyncio.wait_for(ws.recv(), recv_timeout))
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    topics = list(channels) if topics is None else list(topics)
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(topics, 1)]}))
    return ws, channels


def message_data(frame) -> tuple[int, bytes] | None:
    """(subscription id, payload) of a Foxglove MessageData frame; None for any other frame."""
    if isinstance(frame, bytes) and frame[0] == 0x01:
        return struct.unpack_from("<I", frame, 1)[0], frame[13:]
    return None


async def client_session(view: LiveView, publish) -> tuple[dict, dict]:
    """Connect, read the advertised channels, subscribe to all, call ``publish``, collect one message each."""
    ws, channels = await connect_and_subscribe(view.port)
    async with ws:
        topics = list(channels)
        for _ in range(200):  # the server registers the subscriptions asynchronously
            if all(ch.has_sinks() for ch in (view.scene_channel, view.tf_channel, view.proposal_channel,
                                             view.gate_channel)):
                break
            await asyncio.sleep(0.02)
        publish()
        got: dict[str, bytes] = {}
        while len(got) < 4:
            data = message_data(await asyncio.wait_for(ws.recv(), 10))
            if data is not None:
                got.setdefault(topics[data[0] - 1], data[1])
        return channels, got


def test_channels_and_decoded_messages_over_websocket():
    view = LiveView(port=0)
    try:
        proposal = command_msg(1, seconds_to_stamp(4.0), "/decider", q_values=[0.5, 0.9, 0.1], confidence=0.4)
        gated = command_msg(0, seconds_to_stamp(4.0), "/safety_gate", approved=False, proposed_action=1, reason=3,
                            reason_text="gap 10.00 m to leader a on lane 2 < RSS 30.00 m")

        def publish():
            view.show_scene(scene())
            view.show_proposal(proposal)
            view.show_command(gated)

        channels, got = asyncio.run(client_session(view, publish))
    finally:
        view.close()
    assert set(channels) == {TOPIC_SCENE, TOPIC_TF, TOPIC_PROPOSAL, TOPIC_GATE}
    assert channels[TOPIC_SCENE]["schemaName"] == "foxglove.SceneUpdate" and channels[TOPIC_SCENE]["encoding"] == "protobuf"
    assert channels[TOPIC_GATE]["encoding"] == "json"
    gate = json.loads(got[TOPIC_GATE])
    assert gate == {"stamp": 4.0, "approved": False, "action": 0, "action_name": "KEEP", "proposed_action": 1,
                    "proposed_name": "LEFT", "reason": 3, "reason_name": "UNSAFE_LEADER",
                    "reason_text": "gap 10.00 m to leader a on lane 2 < RSS 30.00 m"}
    prop = json.loads(got[TOPIC_PROPOSAL])
    assert prop["action_name"] == "LEFT" and prop["q_left"] == pytest.approx(0.9) and prop["source"] == "/decider"
    update = decode_protobuf(channels[TOPIC_SCENE]["schema"], "foxglove.SceneUpdate", got[TOPIC_SCENE])
    ids = [e.id for e in update.entities]
    assert ids == ["vehicle/ego", "vehicle/a", "vehicle/t", "lanes", "graph"]
    truck = update.entities[2].cubes[0]
    assert (truck.pose.position.x, truck.size.x) == (90.0, 12.0) and update.entities[0].frame_id == "road"
    assert len(update.entities[3].lines[0].points) == 3 * 2 * 2  # two borders per lane
    assert len(update.entities[4].lines[0].points) == 2 * len(graph_edges(scene())) > 0
    tf = decode_protobuf(channels[TOPIC_TF]["schema"], "foxglove.FrameTransforms", got[TOPIC_TF])
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms] == [("world", "road"), ("road", "ego")]
    assert tf.transforms[1].translation.x == 100.0


def test_bag_mode_serves_a_recorded_closed_loop(tmp_path):
    """A bag as closed_loop --record writes it (inputs, proposals, commands) goes through the view."""
    bag = tmp_path / "run"
    rec = BagRecorder(bag)
    prop = rec.writer.add_connection("/decider/output/proposal", "scene_decider_msgs/msg/LaneChangeCommand",
                                     typestore=rec.store)
    rec.conns["proposal"] = prop
    for k in range(3):
        rec.scene(scene(2.0 * k))
        rec.command(0, 2.0 * k)
        from scene_decider.nodes.convert import seconds_to_ns
        rec._write("proposal", command_msg(1, seconds_to_stamp(2.0 * k), "/decider", q_values=[0.1, 0.2, 0.3]),
                   seconds_to_ns(2.0 * k) + 4_000_000)
    rec.close()
    view = LiveView(port=0)
    try:
        now = [0.0]
        sleeps = []

        def sleep(dt):  # a fake clock: the replay's pacing without waiting
            sleeps.append(dt)
            now[0] += dt

        counts = serve_bag(view, str(bag), (), "/decider/output/proposal",
                           "/safety_gate/output/command", rate=2.0, sleep=sleep, clock=lambda: now[0])
    finally:
        view.close()
    assert counts == {"scenes": 3, "proposals": 3, "commands": 3, "invalid_scenes": 0}
    assert now[0] == pytest.approx((4.005 - 0.001) / 2)  # first message at 1 ms, the last at 4 s + 5 ms; rate 2


DOCS_LAYOUT = {"vehicles": "/perception/vehicles", "lanes": "/map/lanes", "signs": "/perception/signs",
               "ego": "/localization/ego"}  # integration.md's own bag layout: no shared prefix


def _view_main(capsys, *argv) -> tuple[int, str, str]:
    from scene_decider.nodes.live_view import main

    rc = main(["--port", "0", "--rate", "0", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_bag_mode_finds_the_inputs_by_type_as_dataset_from_bag(tmp_path, capsys):
    """(Was: only PREFIX/{vehicles,lanes,signs,ego}, so the docs' layout gave 0 scenes and exit 0.)"""
    bag = tmp_path / "drive"
    rec = BagRecorder(bag, topics=DOCS_LAYOUT)
    for k in range(3):
        rec.scene(scene(2.0 * k))
        rec.command(0, 2.0 * k)
    rec.close()
    rc, out, _ = _view_main(capsys, "--bag", str(bag))
    assert rc == 0 and "bag done: {'scenes': 3, 'proposals': 0, 'commands': 3, 'invalid_scenes': 0}" in out, out
    # a second VehicleArray topic: the same --topic hint as dataset-from-bag chooses
    bag2 = tmp_path / "two"
    rec = BagRecorder(bag2, topics=dict(DOCS_LAYOUT, vehicles="/perception/objects"), command=None)
    rec.conns["vehicles2"] = rec.writer.add_connection("/perception/vehicles", "scene_decider_msgs/msg/VehicleArray",
                                                        typestore=rec.store)
    for k in range(3):
        rec.scene(scene(2.0 * k))
    rec.close()
    rc, _, err = _view_main(capsys, "--bag", str(bag2))
    assert rc == 2 and "choose one with --topic vehicles=TOPIC" in err and err.count("\n") == 1, err
    rc, out, _ = _view_main(capsys, "--bag", str(bag2), "--topic", "vehicles=/perception/objects")
    assert rc == 0 and "'scenes': 3" in out, out
    rc, _, err = _view_main(capsys, "--bag", str(bag2), "--inputs", "/sumo_bridge/output")  # a prefix for all four
    assert rc == 2 and "vehicles: topic /sumo_bridge/output/vehicles is absent" in err, err
    # a stack without signs: the same option as dataset-from-bag
    bag3 = tmp_path / "nosigns"
    rec = BagRecorder(bag3, topics={k: v for k, v in DOCS_LAYOUT.items() if k != "signs"}, command=None)
    for k in range(3):
        rec.scene(scene(2.0 * k))
    rec.close()
    rc, _, err = _view_main(capsys, "--bag", str(bag3))
    assert rc == 2 and "(--without-signs" in err, err
    rc, out, _ = _view_main(capsys, "--bag", str(bag3), "--without-signs")
    assert rc == 0 and "'scenes': 3" in out, out


def test_bag_mode_refuses_an_unreadable_bag_with_one_line(tmp_path, capsys):
    """(Was: a BagError traceback, exit 1.)"""
    bag = tmp_path / "cut"
    rec = BagRecorder(bag, topics=DOCS_LAYOUT)
    for k in range(40):
        rec.scene(scene(0.5 * k))
    rec.close()
    f = bag / "cut.mcap"
    data = f.read_bytes()
    (tmp_path / "afile").write_text("x")
    f.write_bytes(data[:len(data) // 2])
    for path, text in ((tmp_path / "nope", "nope: no such bag directory"),
                       (tmp_path / "afile", "afile: not a rosbag2 bag directory"),
                       (bag, "cut: cannot open bag")):
        rc, out, err = _view_main(capsys, "--bag", str(path))
        assert rc == 2 and err.startswith("live_view: error: ") and text in err and err.count("\n") == 1, err
        assert "Traceback" not in err and "ws://" not in out  # refused before the server starts
    damaged = bytearray(data)  # a record damaged inside the chunk: found while serving
    for k in range(10000, 10200):
        damaged[k] ^= 0x5A
    f.write_bytes(bytes(damaged))
    rc, out, err = _view_main(capsys, "--bag", str(bag))
    assert rc == 2 and err.startswith("live_view: error: ") and err.count("\n") == 1, err
    assert "truncated or corrupted" in err or "cannot decode" in err, err


def test_layout_file_names_the_channels():
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    text = json.dumps(layout["configById"])
    for topic in (TOPIC_SCENE, TOPIC_PROPOSAL, TOPIC_GATE):
        assert topic in text
    assert "layout" in layout and all(k in json.dumps(layout["layout"]) for k in layout["configById"])


def test_mcap_bags_carry_what_foxglove_reads(tmp_path):
    """The MCAP file of a rosbag2 bag (as the recorder writes it): profile ros2, ros2msg schemas, CDR."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rec = BagRecorder(tmp_path / "b")
    rec.scene(scene(1.0))
    rec.close()
    (mcap_file,) = (tmp_path / "b").glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        decoded = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    assert decoded["/sumo_bridge/output/vehicles"].vehicles[1].id == "t"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ros_node_serves_live_topics(ros_env, ros_context, tmp_path):
    """live_view as a process on real DDS: published scenes and commands arrive at a WebSocket client."""
    import sys

    from node_harness import RosPeer, log_text, simple_scene, start, stop
    from scene_decider_msgs.msg import LaneChangeCommand

    from scene_decider.nodes import common

    port = _free_port()
    proc = start([sys.executable, "-m", "scene_decider.nodes.live_view", "--port", str(port), "--inputs", "/test",
                  "--proposal", "/test/proposal", "--command", "/test/command"], ros_env, tmp_path / "live_view.log")
    peer = RosPeer(ros_context)
    cmd_pub = peer.node.create_publisher(LaneChangeCommand, "/test/command", common.command_qos())

    async def session() -> dict:
        import time

        deadline = time.monotonic() + 90
        ws, channels = await connect_and_subscribe(port, (TOPIC_SCENE, TOPIC_GATE), deadline=deadline,
                                                   alive=lambda: proc.poll() is None,
                                                   not_up=lambda: f"live_view did not start:\n{log_text(proc)}")
        async with ws:
            got: dict[int, bytes] = {}
            while len(got) < 2:
                if time.monotonic() > deadline:
                    raise AssertionError(f"no live messages within 90 s:\n{log_text(proc)}")
                t = peer.now()
                peer.publish_scene(simple_scene(t))
                cmd_pub.publish(command_msg(2, seconds_to_stamp(t), "/safety_gate", approved=True))
                peer.spin(0.05)
                try:
                    data = message_data(await asyncio.wait_for(ws.recv(), 0.2))
                except TimeoutError:
                    continue
                if data is not None:
                    got.setdefault(*data)
            return {"channels": channels, "scene": got[1], "gate": got[2]}

    try:
        out = asyncio.run(session())
    finally:
        peer.close()
        stop(proc)
    gate = json.loads(out["gate"])
    assert gate["action_name"] == "RIGHT" and gate["approved"] is True
    update = decode_protobuf(out["channels"][TOPIC_SCENE]["schema"], "foxglove.SceneUpdate", out["scene"])
    assert [e.id for e in update.entities][:1] == ["vehicle/ego"]


def test_closed_loop_foxglove_serves_the_learned_run(ros_env, ros_domain, tmp_path):
    """closed_loop --foxglove PORT: a WebSocket client sees the gate's decisions while the loop runs."""
    import subprocess
    import sys
    import time

    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--duration", "40",
                             "--no-baseline", "--n-vehicles", "40", "--mode", "realtime", "--realtime-factor", "8",
                             "--foxglove", str(port), "--domain-id", str(ros_domain), "--keep-logs", str(tmp_path)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    async def session() -> dict:
        ws, _ = await connect_and_subscribe(port, (TOPIC_PROPOSAL, TOPIC_GATE), recv_timeout=30,
                                            deadline=time.monotonic() + 120, alive=lambda: proc.poll() is None,
                                            not_up=lambda: "live_view did not come up")
        async with ws:
            got: dict[int, bytes] = {}
            while len(got) < 2:
                data = message_data(await asyncio.wait_for(ws.recv(), 60))
                if data is not None:
                    got.setdefault(*data)
            return {"proposal": json.loads(got[1]), "gate": json.loads(got[2])}

    try:
        out = asyncio.run(session())
        stdout, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout[-3000:]
    assert out["proposal"]["source"].endswith("decider") and set(out["proposal"]) >= {"q_keep", "q_left", "q_right"}
    from scene_decider.nodes.live_view import reason_names

    assert out["gate"]["reason_name"] in reason_names().values() and out["gate"]["action_name"] in (
        "KEEP", "LEFT", "RIGHT")
