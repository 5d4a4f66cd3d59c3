"""bag_record / bag_replay over real DDS: a closed-loop run is recorded into rosbag2-compatible MCAP,
read back by independent readers (rosbags, mcap_ros2), and replayed twice into fresh deciders, which
decide exactly as the live decider did."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

from rclpy.serialization import deserialize_message
from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import RosPeer, log_text, make_policy, simple_scene, start, stamp_of, stop
from recorded_bags import old_definition_bag
from scene_decider.nodes.closed_loop import config_file, input_remaps

INPUTS = [f"/sumo_bridge/output/{t}" for t in ("vehicles", "lanes", "signs", "ego")]
PROPOSAL = "/decider/output/proposal"
COMMAND = "/safety_gate/output/command"
DURATION = 40.0  # [s] simulated: 20 decision periods


def module(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", name, *args]


def decider_cmd(policy: Path) -> list[str]:
    return module("scene_decider.nodes.decider", "--ros-args", "--params-file", str(config_file("decider.param.yaml")),
                  "-p", "autostart:=true", "-p", f"policy_path:={policy}", "-p", "use_sim_time:=true",
                  *input_remaps("decider"))


def decision(msg: Cmd) -> tuple:
    return stamp_of(msg), msg.action, tuple(float(q) for q in msg.q_values), msg.reason, msg.reason_text


def test_record_then_replay_twice_gives_identical_decisions(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "policy", seed=3)  # random weights: Q-values differ from scene to scene
    bag = tmp_path / "bag"
    metrics = tmp_path / "metrics.json"
    # closed_loop --record: the bridge starts only once decider, gate and recorder subscribe
    res = subprocess.run(module("scene_decider.nodes.closed_loop", "--record", str(bag), "--no-baseline",
                                "--duration", str(DURATION), "--n-vehicles", "40", "--seed", "1", "--policy",
                                str(policy), "--domain-id", ros_env["ROS_DOMAIN_ID"], "--keep-logs",
                                str(tmp_path / "logs"), "--json", str(metrics)),
                         env=ros_env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    recorded = re.search(rf"recorded (\d+) messages to {re.escape(str(bag))}", res.stdout)
    assert recorded, res.stdout
    learned = json.loads(metrics.read_text())["learned"]
    # recording did not perturb the run: every period answered in time by a decider that was up
    assert learned["decisions"] == DURATION / 2 and learned["sync_timeouts"] == 0, learned
    assert learned["watchdog_keeps"] == 0 and learned["fallback_keeps"] == 0, learned
    assert "sync timeouts (no command in time)" in res.stdout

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
        stamps, silence_keeps = {}, []
        for conn, _, raw in reader.messages():
            m = store.deserialize_cdr(raw, conn.msgtype)
            stamp = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
            if conn.topic == COMMAND and m.reason == Cmd.REASON_WATCHDOG and "own input timeout" in m.reason_text:
                # the gate's own no-input KEEP (wall-time timer) while no input set has a command: before the
                # bridge's first scene (stamped 0); after an answered scene the silence gets no command
                silence_keeps.append((stamp, m))
                continue
            stamps.setdefault(conn.topic, []).append(stamp)
    assert int(recorded.group(1)) == sum(counts.values()) == 6 * int(DURATION / 2) + len(silence_keeps), counts
    assert len(silence_keeps) <= 2 and all(m.action == Cmd.KEEP for _, m in silence_keeps)
    assert {st for st, _ in silence_keeps} <= {0, max(stamps[INPUTS[0]])}
    assert all(counts[t] == DURATION / 2 for t in INPUTS), counts
    assert len({tuple(stamps[t]) for t in INPUTS}) == 1, "the four inputs share their stamps"
    assert counts[PROPOSAL] == DURATION / 2 and len(stamps[COMMAND]) == DURATION / 2, counts
    assert stamps[COMMAND] == stamps[INPUTS[0]]  # one command per scene, in order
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
    live = {d[0]: d for d in live}
    assert len(live) == DURATION / 2 and all(d[3] != Cmd.REASON_DECIDER_FALLBACK for d in live.values())

    # ---- replay twice into a fresh decider: once at 20x recorded speed, once as fast as possible
    replays = []
    for i, pace in enumerate((["--rate", "20"], ["--fast"])):
        t = RosPeer(ros_context, f"replay_test_{i}",
                    inputs=dict(zip(("vehicles", "lanes", "signs", "ego"), INPUTS, strict=True)))
        proposals = t.listen(PROPOSAL)
        decider = start(decider_cmd(policy), ros_env, tmp_path / f"replay_decider_{i}.log")
        try:
            t.wait_matched((decider,), outputs=(PROPOSAL,))
            # one scene stamped before anything in the bag, until it is answered: DDS has matched both ways
            t.prime(proposals, (decider,), make_scene=lambda p=proposals: simple_scene(1e-3 * (1 + len(p))))
            proposals.clear()
            t0 = time.monotonic()
            replay = start(module("scene_decider.nodes.bag_replay", str(bag), "--topics", *INPUTS, "--clock", "stamps",
                                  "--await", PROPOSAL, *pace), ros_env, tmp_path / f"replay_{i}.log")
            try:
                t.wait_for("the replay to finish", lambda r=replay: r.poll() is not None, 180.0, (decider,))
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
    assert [live[d[0]] for d in first] == first  # 100 % identical to the live decisions
    assert len({d[2] for d in first}) > 1  # the Q-values really depend on the scene


# ------------------------------------------------------------------ stamp grouping, lossless replay

def test_group_by_stamp_orders_groups_by_stamp_and_keeps_the_recorded_order_inside():
    from scene_decider.nodes.bag_replay import group_by_stamp

    # (topic, type, log time, data): scene 2's ego was logged after scene 4's vehicles; /clock has no header
    msgs = [("v", "", 1, b"v2"), ("clock", "", 2, b"c"), ("v", "", 3, b"v4"), ("e", "", 4, b"e2"),
            ("e", "", 5, b"e4")]
    groups = group_by_stamp(msgs, [2, None, 4, 2, 4])
    assert [(stamp, [m[3] for m in g]) for stamp, g in groups] == [(2, [b"v2", b"c", b"e2"]), (4, [b"v4", b"e4"])]
    assert group_by_stamp([("c", "", 1, b"c")], [None]) == [(None, [("c", "", 1, b"c")])]


def _scene(k: int):
    """Scene k: stamp 100 + 2k s, traffic that differs from scene to scene (so do the Q-values)."""
    from node_harness import car

    cars = tuple(car(f"c{i}", 100.0 + (-1) ** i * (8.0 + 3.0 * ((k + i) % 7)), i % 3, speed=5.0 + (k * i) % 5)
                 for i in range(1 + k % 4))
    return simple_scene(100.0 + 2.0 * k, ego_s=100.0, ego_speed=6.0 + 0.3 * k, vehicles=cars)


def test_a_deliberately_interleaved_bag_replays_exactly_the_live_decisions(ros_env, ros_context, tmp_path):
    """A recorder that lags logs one scene's EgoState after the next scene's other inputs; grouping by
    header stamp must still give every live decision back, bit for bit."""
    from node_harness import INPUT_TOPICS, remaps

    from scene_decider.nodes.bag_record import BagWriter, import_type
    from scene_decider.nodes.bag_replay import header_stamp, read_bag

    n_scenes = 12
    policy = make_policy(tmp_path / "policy", seed=3)
    decider_args = ["-p", "autostart:=true", "-p", f"policy_path:={policy}", "-p", "max_input_age:=0.0",
                    "-p", "input_timeout:=3600.0"]
    topics = list(INPUT_TOPICS.values())
    recorded = tmp_path / "recorded"
    peer = RosPeer(ros_context, "live_inputs")
    live_answers = peer.listen(PROPOSAL)
    recorder = start(module("scene_decider.nodes.bag_record", "-o", str(recorded), "--topics", *topics),
                     ros_env, tmp_path / "record.log")
    decider = start(module("scene_decider.nodes.decider", "--ros-args", *decider_args, *remaps("decider")),
                    ros_env, tmp_path / "decider.log")
    try:
        peer.wait_matched((decider, recorder), outputs=(PROPOSAL,))
        peer.wait_for("the recorder to subscribe", lambda: all(f"recording {t}" in log_text(recorder) for t in topics),
                      60.0, (recorder,))
        peer.prime(live_answers, (decider,), make_scene=lambda: simple_scene(1e-3 * (1 + len(live_answers))))
        live_answers.clear()
        for k in range(n_scenes):  # live: one scene at a time, each answered before the next
            peer.publish_scene(_scene(k))
            peer.wait_for(f"the answer to scene {k}", lambda k=k: len(live_answers) > k, 60.0, (decider,))
        peer.spin(0.5)
    finally:
        stop(recorder)
        stop(decider)
        peer.close()
    live = [decision(p) for p in live_answers]
    assert [d[0] for d in live] == [100.0 + 2.0 * k for k in range(n_scenes)], live
    assert all(d[3] != Cmd.REASON_DECIDER_FALLBACK for d in live), live
    assert len({d[2] for d in live}) > 1  # Q-values depend on the scene

    # the recorded bytes, re-logged so that scene k's ego comes after scene k+1's other inputs
    scenes: dict[int, dict[str, tuple]] = {}
    for topic, type_name, _, data in read_bag(recorded):
        stamp = header_stamp(data, import_type(type_name))
        if stamp >= 100 * 10 ** 9:  # not the priming scenes
            scenes.setdefault(stamp, {})[topic] = (type_name, data)
    stamps = sorted(scenes)
    assert len(stamps) == n_scenes and all(len(scenes[s]) == 4 for s in stamps)
    order = []
    for i, s in enumerate(stamps):
        order += [(s, t) for t in topics if not t.endswith("/ego")]
        if i > 0:
            order.append((stamps[i - 1], INPUT_TOPICS["ego"]))
    order.append((stamps[-1], INPUT_TOPICS["ego"]))
    interleaved = tmp_path / "interleaved"
    bag = BagWriter(interleaved)
    for t in topics:
        bag.add_topic(t, scenes[stamps[0]][t][0])
    for j, (s, t) in enumerate(order):
        bag.write(t, scenes[s][t][1], 10 ** 9 + j * 10 ** 6)
    bag.close()
    logged = [(topic, header_stamp(data, import_type(tn))) for topic, tn, _, data in read_bag(interleaved)]
    ego_1 = logged.index((INPUT_TOPICS["ego"], stamps[1]))
    assert logged.index((INPUT_TOPICS["vehicles"], stamps[2])) < ego_1  # really interleaved

    # replay into a fresh decider, as fast as it answers
    answers, out = _replay_fast(ros_context, ros_env, tmp_path, interleaved, decider_args, "exact")
    assert f"published {4 * n_scenes} of {4 * n_scenes} messages; {n_scenes} of {n_scenes} stamps answered" in out
    assert [decision(p) for p in answers] == live  # 100 % identical, in the same order

    # the same bag into a decider with sync_policy latest_map, whose map subscriptions are
    # transient-local: the replay's map publishers must be too, else nothing matches and no scene forms
    answers, out = _replay_fast(ros_context, ros_env, tmp_path, interleaved,
                                decider_args + ["-p", "sync_policy:=latest_map"], "latest_map")
    assert f"{n_scenes} of {n_scenes} stamps answered" in out, out
    assert [decision(p) for p in answers] == live


def _replay_fast(ros_context, ros_env, tmp_path, bag, decider_args, tag):
    """Replay ``bag`` --fast --await into a fresh decider; returns (its proposals, the replay's log)."""
    from node_harness import remaps

    peer = RosPeer(ros_context, f"replay_listener_{tag}", inputs={})
    answers = peer.listen(PROPOSAL)
    decider = start(module("scene_decider.nodes.decider", "--ros-args", *decider_args, *remaps("decider")),
                    ros_env, tmp_path / f"replay_decider_{tag}.log")
    try:
        peer.wait_for("the decider", lambda: peer.node.count_publishers(PROPOSAL) > 0, 60.0, (decider,))
        replay = start(module("scene_decider.nodes.bag_replay", str(bag), "--fast", "--await", PROPOSAL,
                              "--await-timeout", "5"), ros_env, tmp_path / f"replay_{tag}.log")
        try:
            peer.wait_for("the replay to finish", lambda: replay.poll() is not None, 180.0, (decider,))
        finally:
            stop(replay)
        peer.spin(0.3)
    finally:
        stop(decider)
        peer.close()
    out = log_text(replay)
    assert replay.returncode == 0, out
    return answers, out


def test_replay_says_when_nobody_listened_and_fails_when_no_answer_came(ros_env, tmp_path):
    from rclpy.serialization import serialize_message
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes.bag_record import BagWriter

    bag = BagWriter(tmp_path / "bag")
    bag.add_topic("/nobody/ego", "scene_decider_msgs/msg/EgoState")
    for k in range(3):
        msg = EgoState()
        msg.header.stamp.sec = 10 + k
        bag.write("/nobody/ego", serialize_message(msg), 10 ** 9 * (k + 1))
    bag.close()
    for extra, expect in (([], ["nobody listened on /nobody/ego"]),
                          (["--await", "/nobody/answers", "--await-timeout", "0.1"],
                           ["nobody listened on /nobody/ego", "no answer on /nobody/answers for any of 3 stamps"]),
                          (["--remap", "/nobody/ego:=/elsewhere/ego"], ["nobody listened on /elsewhere/ego"])):
        res = subprocess.run(module("scene_decider.nodes.bag_replay", str(tmp_path / "bag"), "--fast",
                                    "--wait-timeout", "1", *extra), env=ros_env, capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 1, res.stdout + res.stderr
        assert "published 3 of 3 messages" in res.stdout, res.stdout + res.stderr
        assert all(e in res.stderr for e in expect) and "deprecated" not in res.stderr, res.stderr


# ------------------------------------------------------------------ bad input: one line, exit 2, never a traceback

def _small_bag(path: Path, n: int = 3) -> Path:
    from rclpy.serialization import serialize_message
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes.bag_record import BagWriter

    bag = BagWriter(path)
    bag.add_topic("/x/ego", "scene_decider_msgs/msg/EgoState")
    bag.add_topic("/x/silent", "scene_decider_msgs/msg/EgoState")  # a channel without messages
    for k in range(n):
        msg = EgoState()
        msg.header.stamp.sec = 10 + k
        bag.write("/x/ego", serialize_message(msg), 10 ** 9 * (k + 1))
    bag.close()
    return path


def test_load_units_reads_the_bag_summary_once(tmp_path, monkeypatch):
    """bag_replay read the MCAP summary twice (read_bag's complete-read check, then bag_schemas on a second open
    of the file); now read_bag hands on the schemas of its one read. The schemas are those bag_schemas gives."""
    import mcap.reader

    from scene_decider.nodes.bag_replay import bag_schemas, load_units, parse_args

    bag = _small_bag(tmp_path / "bag", 3)
    real, reads = mcap.reader._read_summary_from_stream_reader, []

    def counted(stream_reader):
        reads.append(1)
        return real(stream_reader)

    monkeypatch.setattr(mcap.reader, "_read_summary_from_stream_reader", counted)
    classes, units, n = load_units(parse_args([str(bag)]))
    assert len(reads) == 1 and n == 3 and list(classes) == ["/x/ego"]
    from scene_decider.nodes.bag_replay import read_bag

    schemas: dict = {}
    assert len(list(read_bag(bag, ["/x/ego"], schemas))) == 3
    assert schemas == bag_schemas(bag) and sorted(schemas) == ["/x/ego", "/x/silent"]  # every channel, as before
    assert schemas["/x/ego"][:2] == ("scene_decider_msgs/msg/EgoState", "ros2msg")


def _foreign_bag(path: Path, topic: str = "/x/thing", type_name: str = "nope_msgs/msg/Thing") -> Path:
    """A bag with one message on ``topic`` (default: of a type this machine has no Python package for)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    if type_name not in store.types:
        store.register(get_types_from_msg("int32 data", type_name))
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, type_name, typestore=store)
        w.write(conn, 1, store.serialize_cdr(store.types[type_name](data=1), type_name))
    return path


def _corrupted(path: Path) -> Path:
    """A bag of 300 messages with 200 bytes XOR-ed 1 kB into its chunk (review s9/bags F3)."""
    _small_bag(path, 300)
    f = path / f"{path.name}.mcap"
    data = bytearray(f.read_bytes())
    for k in range(1000, 1200):
        data[k] ^= 0x5A
    f.write_bytes(bytes(data))
    return path


def _bad_bags(tmp: Path) -> list[tuple[str, Path, list[str], str]]:
    """(what, bag path, extra options, expected text of the one stderr line)."""
    good = _small_bag(tmp / "good")
    data = (good / "good.mcap").read_bytes()
    out = []

    def bag_dir(name: str, mcap: bytes | None = data, meta: str | None = None) -> Path:
        d = tmp / name
        d.mkdir()
        if mcap is not None:
            (d / "good.mcap").write_bytes(mcap)
        if meta is not None:
            (d / "metadata.yaml").write_text(meta)
        return d

    meta = (good / "metadata.yaml").read_text()
    (tmp / "a_file").write_text("x")
    out += [("missing path", tmp / "nope", [], "nope: no such bag directory or .mcap file"),
            ("a plain file", tmp / "a_file", [], "a_file: not a bag directory or .mcap file"),
            ("an empty directory", bag_dir("empty", None), [], "no metadata.yaml and 0 .mcap files"),
            ("a truncated .mcap", bag_dir("truncated", data[:len(data) // 2], meta), [],
             "good.mcap: not a readable MCAP file"),
            ("a cut header", bag_dir("cut", data[:5]), [], "good.mcap: not a readable MCAP file"),
            ("a record damaged inside its chunk (the reader stopped there silently: exit 0 or 1)",
             _corrupted(tmp / "corrupt"), [], "of the 300 messages its MCAP summary states on /x/ego"),
            ("random bytes", bag_dir("random", bytes(range(256)) * 8), [], "good.mcap: not a readable MCAP file"),
            ("an empty .mcap", bag_dir("zero", b""), [], "good.mcap: not a readable MCAP file"),
            ("metadata.yaml not YAML", bag_dir("yaml", data, ":: [\n"), [], "metadata.yaml: not readable as YAML"),
            ("metadata.yaml of something else", bag_dir("other", data, "foo: 1\n"), [],
             "metadata.yaml: no rosbag2_bagfile_information mapping"),
            ("metadata.yaml without file list", bag_dir("nolist", data, meta.replace("relative_file_paths:", "x:")),
             [], "relative_file_paths must be a list of file names, got None"),
            ("metadata.yaml naming a missing file", bag_dir("nofile", None, meta), [],
             "names the storage file 'good.mcap', but"),
            ("--topics the bag lacks", good, ["--topics", "/x/ego", "/nope"],
             "--topics /nope: not in the bag"),
            ("--topics without messages", good, ["--topics", "/x/silent"], "no messages to replay on /x/silent"),
            ("--remap a topic the bag lacks", good, ["--remap", "/nope:=/y"], "--remap /nope: not in the bag"),
            ("a bag without messages", _small_bag(tmp / "no_messages", 0), [], "no messages to replay at all"),
            ("an earlier definition of an installed type (was: replayed, and no typed subscriber decoded it)",
             old_definition_bag(tmp / "old"), ["--topics", "/perception/vehicles"],
             "old: topic /perception/vehicles (scene_decider_msgs/msg/VehicleArray) was recorded with another "
             "definition of that message than the installed one (RIHS01 "),
            ("an unknown message type", _foreign_bag(tmp / "foreign"), [],
             "topic /x/thing has message type 'nope_msgs/msg/Thing', which is not installed here"),
            ("a recorded topic name ROS refuses", _foreign_bag(tmp / "badname", "/bad name", "std_msgs/msg/Int32"),
             [], "recorded topic '/bad name' is not a ROS topic name")]
    return out


def test_replay_refuses_unreadable_bags_and_options_naming_what_is_wrong(tmp_path, capsys):
    """Each bad bag: exit 2 and one line naming the path and the reason (before: tracebacks, or exit 0)."""
    from scene_decider.nodes.bag_replay import main

    for what, bag, extra, text in _bad_bags(tmp_path):
        rc = main(["bag_replay", str(bag), "--fast", "--wait-timeout", "0", *extra])
        err = capsys.readouterr().err
        assert rc == 2, (what, err)
        assert err.startswith("bag_replay: ") and text in err and err.count("\n") == 1, (what, err)


BAD_REPLAY_OPTIONS = [
    (["--rate", "0"], "--rate must be a finite number > 0"), (["--rate", "-2"], "--rate must be a finite number > 0"),
    (["--rate", "nan"], "--rate must be a finite number > 0 (--fast for no pacing), got nan"),
    (["--rate", "inf"], "--rate must be a finite number > 0 (--fast for no pacing), got inf"),
    (["--await-timeout", "nan"], "--await-timeout must be a finite number"),
    (["--wait-timeout", "-1"], "--wait-timeout must be"), (["--delay", "inf"], "--delay must be"),
    (["--wait-for-subscribers", "-1"], "--wait-for-subscribers must be >= 0"),
    (["--remap", "/x/ego"], "--remap '/x/ego': expected OLD:=NEW"), (["--remap", ":=/y"], "--remap '': not a topic name"),
    (["--remap", "/x/ego:=bad name"], "--remap 'bad name': not a topic name (topic name must not contain"),
    (["--await", "/a//b"], "--await '/a//b': not a topic name (topic name must not contain repeated '/')"),
    (["--topics", "/x/"], "--topics '/x/': not a topic name"),
]


def test_replay_refuses_bad_options(tmp_path, capsys):
    import pytest

    from scene_decider.nodes.bag_replay import main

    bag = _small_bag(tmp_path / "good")
    for extra, text in BAD_REPLAY_OPTIONS:
        with pytest.raises(SystemExit) as exc:
            main(["bag_replay", str(bag), *extra])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and f"bag_replay: error: {text}" in err, (extra, err)


def test_the_tools_say_so_without_a_traceback_as_processes(ros_env, tmp_path):
    bag = _small_bag(tmp_path / "good")
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "x.mcap").write_bytes((bag / "good.mcap").read_bytes()[:100])
    (tmp_path / "a_file").write_text("x")
    cases = [(module("scene_decider.nodes.bag_replay", str(tmp_path / "cut")), "x.mcap: not a readable MCAP file"),
             (module("scene_decider.nodes.bag_replay", str(bag), "--ros-args", "--bogus"),
              "bag_replay: unknown ROS arguments ['--bogus']"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "a_file")),
              "bag_record: bag directory " + str(tmp_path / "a_file") + " exists and is not a directory"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "a_file" / "bag")),
              f"cannot create bag directory {tmp_path / 'a_file' / 'bag'}: {tmp_path / 'a_file'} is not a directory"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b1"), "--topics", "/ok", "bad name"),
              "--topics 'bad name': not a topic name"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b2"), "--topics", "{nosub}/a"),
              "bag_record: --topics: failed to resolve name: unknown substitution: {nosub}"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b3"), "--duration", "nan"),
              "--duration must be a finite number of seconds >= 0"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b4"), "--duration", "-1"),
              "--duration must be a finite number of seconds >= 0"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b5"), "--max-messages", "-3"),
              "--max-messages must be >= 0"),
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b6"), "--ros-args", "-r", "a:=b c"),
              "bag_record: bad ROS arguments after --ros-args: failed to initialize rcl: Couldn't parse remap rule"),
             # were tracebacks (review s9/bags F6): a parameter of the wrong type, a remap that expands to a bad name
             (module("scene_decider.nodes.bag_record", "-o", str(tmp_path / "b7"), "--ros-args", "-p",
                     "use_sim_time:=maybe"),
              "bag_record: bad ROS arguments after --ros-args: Trying to set parameter 'use_sim_time' to 'maybe'"),
             (module("scene_decider.nodes.bag_replay", str(bag), "--ros-args", "-p", "use_sim_time:=maybe"),
              "bag_replay: bad ROS arguments after --ros-args: Trying to set parameter 'use_sim_time' to 'maybe'"),
             (module("scene_decider.nodes.bag_replay", str(bag), "--remap", "/x/ego:=bad//x"),
              "--remap 'bad//x': not a topic name (topic name must not contain repeated '/')")]
    for cmd, text in cases:
        res = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=120)
        assert res.returncode == 2 and "Traceback" not in res.stderr and text in res.stderr, (cmd, res.stderr)
    assert not any((tmp_path / f"b{k}").exists() for k in range(1, 8))  # refused before a bag was started


def test_the_recorder_skips_a_topic_of_a_type_it_cannot_record(tmp_path):
    """A publisher of a type without an installed package: that topic is skipped (logged), the others recorded."""
    from scene_decider.nodes.bag_record import BagWriter, subscribe_discovered

    class Info:
        def __init__(self):
            from rclpy.qos import QoSProfile, ReliabilityPolicy

            self.qos_profile = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)

    class Logger:
        def __init__(self):
            self.lines = []

        def info(self, text):
            self.lines.append(text)

        error = info

    class FakeNode:
        logger = Logger()
        created: list = []

        def get_topic_names_and_types(self):
            return [("/x/thing", ["nope_msgs/msg/Thing"]), ("/x/ego", ["scene_decider_msgs/msg/EgoState"])]

        def get_publishers_info_by_topic(self, topic):
            return [Info()]

        def get_logger(self):
            return self.logger

        def create_subscription(self, cls, topic, cb, qos, raw):
            self.created.append(topic)
            return object()

    bag = BagWriter(tmp_path / "bag")
    node, subs = FakeNode(), {}
    subscribe_discovered(node, bag, ["/x/thing", "/x/ego"], subs, all_at_once=False)
    bag.close()
    assert node.created == ["/x/ego"] and subs["/x/thing"] is None and list(bag.topics) == ["/x/ego"]
    assert any(line.startswith("not recording /x/thing: its type nope_msgs/msg/Thing cannot be recorded here")
               for line in node.logger.lines), node.logger.lines


def _killed_recording(tmp: Path, n: int = 3000) -> tuple[Path, list[bytes]]:
    """What a recorder killed after writing ``n`` messages leaves on disk: the bag's file as the OS has it
    while the writer is still open (no summary, no metadata.yaml). Returns (that bag directory, the messages)."""
    import shutil

    from rclpy.serialization import serialize_message
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes.bag_record import BagWriter

    bag = BagWriter(tmp / "live")
    bag.add_topic("/x/ego", "scene_decider_msgs/msg/EgoState")
    sent = []
    for k in range(n):
        msg = EgoState()
        msg.header.stamp.sec, msg.lane_index = k, k % 3
        sent.append(bytes(serialize_message(msg)))
        bag.write("/x/ego", sent[-1], 10 ** 6 * (k + 1))
    killed = tmp / "killed"
    killed.mkdir()
    shutil.copy(bag.file, killed / "killed.mcap")  # what SIGKILL leaves: the bytes the process handed to the OS
    bag.close()
    return killed, sent


def test_a_killed_recorder_loses_only_its_last_chunk_and_recover_bag_finalizes_the_rest(tmp_path, capsys):
    """(Was: 0 bytes on disk until the first 1 MiB chunk, nothing to recover; review s9/bags F5.)"""
    from scene_decider.cli import main as cli_main
    from scene_decider.nodes.bag_record import CHUNK_BYTES
    from scene_decider.nodes.bag_replay import BagError, read_bag

    killed, sent = _killed_recording(tmp_path)
    size = (killed / "killed.mcap").stat().st_size
    assert size > 2 * CHUNK_BYTES, size  # closed chunks reached the file
    try:  # reading it as it is stays refused (truncated)
        list(read_bag(killed))
        raise AssertionError("a truncated bag was read")
    except BagError as exc:
        assert "not a readable MCAP file" in str(exc)
    out = tmp_path / "recovered"
    assert cli_main(["recover-bag", str(killed), str(out)]) == 0
    text = capsys.readouterr().out
    got = [m[3] for m in read_bag(out)]  # finalized: summary, statistics, metadata.yaml
    assert len(sent) - len(got) < CHUNK_BYTES / 50 and got == sent[:len(got)], (len(got), len(sent))
    assert f"recovered {len(got)} messages on 1 topics into {out}" in text and "the tail after it is lost" in text
    assert (out / "metadata.yaml").is_file()
    from scene_decider.bag_reading import iter_bag_messages

    assert sum(1 for _ in iter_bag_messages(out)) == len(got)  # the rosbags reader and its definitions too
    # a complete bag: all of it, and it says so
    assert cli_main(["recover-bag", str(_small_bag(tmp_path / "whole", 5)), str(tmp_path / "whole2")]) == 0
    assert "was complete: nothing was lost" in capsys.readouterr().out
    assert len(list(read_bag(tmp_path / "whole2"))) == 5
    # nothing to recover; an existing output
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "e.mcap").write_bytes(b"")
    assert cli_main(["recover-bag", str(tmp_path / "empty"), str(tmp_path / "o2")]) == 2
    assert cli_main(["recover-bag", str(killed), str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "nothing to recover" in err[0] and "exists" in err[1], err


def test_recover_bag_that_fails_while_writing_leaves_nothing_at_out(tmp_path, capsys, monkeypatch):
    """A write failing midway (here the disk filling up after 2 messages) left a partial OUT directory that
    the next run refused as existing; now OUT is renamed into place only once complete."""
    import errno

    from rosbags.rosbag2 import Writer

    from scene_decider.cli import main as cli_main

    bag = _small_bag(tmp_path / "whole", 5)
    real_write, written = Writer.write, []

    def write_until_full(self, *args, **kwargs):
        if len(written) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(args)
        return real_write(self, *args, **kwargs)

    monkeypatch.setattr(Writer, "write", write_until_full)
    out = tmp_path / "out" / "recovered"
    assert cli_main(["recover-bag", str(bag), str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and f"{out}: cannot write the recovered bag" in err[0] and "No space left" in err[0], err
    assert len(written) == 2 and not out.exists() and list(out.parent.iterdir()) == []  # no staging dir left
    monkeypatch.setattr(Writer, "write", real_write)  # the disk has room again: the same command works
    assert cli_main(["recover-bag", str(bag), str(out)]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["recovered"]
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "recovered.mcap"]


def test_a_bag_record_process_killed_with_sigkill_is_recovered(ros_env, ros_context, tmp_path):
    """The real recorder, SIGKILL-ed once its 1 s flush has put the 60 messages on disk: all 60 come back."""
    import signal

    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes.bag_replay import read_bag
    from scene_decider.recover_bag import main as recover_main
    from scene_decider.recover_bag import read_stream

    bag = tmp_path / "rec"
    proc = start(module("scene_decider.nodes.bag_record", "-o", str(bag), "--topics", "/x/ego"), ros_env,
                 tmp_path / "rec.log")
    peer = RosPeer(ros_context, inputs={})
    try:
        pub = peer.node.create_publisher(EgoState, "/x/ego", QoSProfile(depth=100,
                                                                       reliability=ReliabilityPolicy.RELIABLE))
        peer.wait_for("the recorder's subscription", lambda: pub.get_subscription_count() > 0, 60.0, (proc,))
        peer.spin(0.5)
        for k in range(60):
            msg = EgoState()
            msg.header.stamp.sec, msg.lane_index = k, k % 3
            pub.publish(msg)
            peer.spin(0.02)
        # the recorder's 1 s flush puts them on disk while it runs (polled: a loaded machine may be slow)
        on_disk = tmp_path / "rec" / "rec.mcap"
        peer.wait_for("all 60 on disk", lambda: on_disk.exists() and len(read_stream(on_disk).messages) == 60,
                      60.0, (proc,))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        stop(proc)
        peer.node.destroy_node()
    assert not (bag / "metadata.yaml").exists()  # not finalized
    assert recover_main([str(bag), str(tmp_path / "back")]) == 0, log_text(proc)
    got = [deserialize_message(m[3], EgoState) for m in read_bag(tmp_path / "back")]
    assert [(m.header.stamp.sec, m.lane_index) for m in got] == [(k, k % 3) for k in range(60)]


def test_the_replay_waits_for_a_clock_subscriber_with_clock():
    """With --clock the first /clock ticks went to nobody when the sim-time node subscribed late (review F10)."""
    import argparse

    from scene_decider.nodes.bag_replay import _wait_for_peers

    class Pub:
        def __init__(self, topic, ready_after):
            self.topic_name, self.ready_after, self.calls = topic, ready_after, 0

        def get_subscription_count(self):
            self.calls += 1
            return int(self.calls > self.ready_after)

    class Node:
        def count_publishers(self, topic):
            return 1

    spins = []
    args = argparse.Namespace(wait_timeout=30.0, wait_for_subscribers=1, await_topic=None, delay=0.0)
    clock = Pub("/clock", 5)
    _wait_for_peers(Node(), spins.append, {"/x": Pub("/x", 0)}, args, clock)
    assert clock.calls > 5 and len(spins) >= 5  # it waited until /clock had its subscriber
    spins.clear()
    _wait_for_peers(Node(), spins.append, {"/x": Pub("/x", 0)}, args, None)  # no --clock: no wait
    assert spins == []


def test_recover_bag_of_a_file_cut_in_its_summary_says_every_message_came_back(tmp_path, capsys):
    """A cut after the data section (in the summary): nothing was lost (was: 'the tail after it is lost';
    review s9/diff L5)."""
    from scene_decider.cli import main as cli_main
    from scene_decider.nodes.bag_replay import read_bag

    whole = _small_bag(tmp_path / "whole", 5)
    (file,) = whole.glob("*.mcap")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut.mcap").write_bytes(file.read_bytes()[:-40])  # into the footer / summary offsets
    assert cli_main(["recover-bag", str(cut), str(tmp_path / "back")]) == 0
    out = capsys.readouterr().out
    assert "every message came back" in out and "lost" not in out, out
    assert len(list(read_bag(tmp_path / "back"))) == 5


def _two_channel_mcap(path: Path, second_text: str | None = None) -> list[bytes]:
    """An MCAP file with two channels of /x/ego (EgoState), one message on each; the second channel's schema
    text is ``second_text`` when given (else the same schema). Returns the messages in log order."""
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message
    from scene_decider_msgs.msg import EgoState

    from scene_decider.nodes.bag_record import typestore_for

    name = "scene_decider_msgs/msg/EgoState"
    text, _ = typestore_for([name]).generate_msgdef(name, ros_version=2)
    sent = []
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        s1 = w.register_schema(name, "ros2msg", text.encode())
        s2 = s1 if second_text is None else w.register_schema(name, "ros2msg", second_text.encode())
        channels = [w.register_channel("/x/ego", "cdr", s1), w.register_channel("/x/ego", "cdr", s2)]
        for k, ch in enumerate(channels):
            msg = EgoState()
            msg.header.stamp.sec = k
            sent.append(bytes(serialize_message(msg)))
            w.add_message(ch, log_time=10 ** 9 * (k + 1), data=sent[-1], publish_time=10 ** 9 * (k + 1))
        w.finish()
    return sent


def test_recover_bag_merges_two_channels_of_one_topic_and_type(tmp_path, capsys):
    """Two channels with one topic, type and definition become one connection; different definitions are a
    one-line error (was: rosbags' WriterError traceback; review s9/diff L5)."""
    from scene_decider.nodes.bag_replay import read_bag
    from scene_decider.recover_bag import main as recover_main

    sent = _two_channel_mcap(tmp_path / "two.mcap")
    assert recover_main([str(tmp_path / "two.mcap"), str(tmp_path / "back")]) == 0
    assert [m[3] for m in read_bag(tmp_path / "back")] == sent
    _two_channel_mcap(tmp_path / "other.mcap", second_text="std_msgs/Header header\nint32 lane_index\n")
    assert recover_main([str(tmp_path / "other.mcap"), str(tmp_path / "back2")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "/x/ego" in err[0] and "different message definitions" in err[0], err
    assert not (tmp_path / "back2").exists()
