"""`scene-decider dataset-from-bag`: a recorded SUMO run converts to the dataset `collect` writes.

The bags are written the way bag_record stores what the bridge publishes (rosbag2 + MCAP, CDR bytes,
the message definitions in the bag): the four input messages of every decision scene, stamped with
the simulation time, and the data-collection agent's command for each scene. The reference is the
dataset `scene-decider collect` writes for the same seeds.
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from recorded_bags import TOPICS, TYPES, BagRecorder, old_definition_bag

from scene_decider.dataset import load_dataset
from scene_decider.recorded_dataset import (
    BagConversionConfig,
    BagError,
    convert_bags,
    episodes_from_bag,
    lane_changes,
    main,
)

pytestmark = pytest.mark.filterwarnings("ignore:a second SumoSimulation takes over libsumo")


@pytest.fixture(scope="module", autouse=True)
def _cache(sumo_cache):
    """Generated SUMO networks go to a per-module temporary cache (conftest.sumo_cache)."""


def record_episode(path: Path, env, agent, seed: int, episode_length: int, **kw) -> None:
    """Drive one data-collection episode (as collect_episode does) and record it into a bag."""
    rec = BagRecorder(path, **kw)
    agent.reset(seed)
    scene, info = env.reset(seed=seed, options={"episode_length": episode_length, "ego_lane_changes": "agent"})
    rec.scene(scene)
    for _ in range(episode_length):
        action = agent.act(scene, info)
        rec.command(action, scene.stamp)
        scene, _, terminated, truncated, info = env.step(action)
        rec.scene(scene)
        if terminated or truncated:
            break
    rec.close()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """`scene-decider collect` for 2 Fast Lanes episodes and bags of the same two seeds."""
    from sumo_bridge import collect as col
    from sumo_bridge.agents import RandomLaneChangeAgent
    from sumo_bridge.env import SceneDeciderEnv

    cfg = col.CollectConfig(scenario="fast_lanes", base_seed=700, episode_length=15, episodes_per_shard=1)
    ref = tmp_path_factory.mktemp("collected")
    col.collect(ref, 30, cfg, workers=1, progress=False)
    bags = []
    env = SceneDeciderEnv("fast_lanes")
    try:
        for e in range(2):
            bag = tmp_path_factory.mktemp("bags") / f"run{e}"
            record_episode(bag, env, RandomLaneChangeAgent(), cfg.episode_seed(e), cfg.episode_length)
            bags.append(bag)
    finally:
        env.close()
    return ref, bags


def test_round_trip_equals_the_collected_dataset_and_trains(recorded, tmp_path):
    ref_dir, bags = recorded
    out = tmp_path / "from_bags"
    assert main([str(b) for b in bags] + ["--out", str(out), "--quiet"]) == 0
    ref, got = load_dataset(ref_dir), load_dataset(out)
    assert got.num_transitions == ref.num_transitions == 30 and got.num_states == ref.num_states == 32
    for key in ("veh_ptr", "lane_ptr", "state", "next_state", "action", "executed", "terminal", "episode"):
        np.testing.assert_array_equal(getattr(got, key), getattr(ref, key), err_msg=key)
    for key in ("veh", "lane", "static", "speed_reward"):
        np.testing.assert_allclose(getattr(got, key), getattr(ref, key), rtol=0, atol=1e-6, err_msg=key)
    assert ref.action.any() and ref.executed.any()  # the seeds do change lanes: the comparison is not trivial
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scenario"] == "recorded" and manifest["totals"]["transitions"] == 30
    assert all(b["actions_from_command"] == 15 and b["invalid_scenes"] == 0 for b in manifest["bags"])
    assert manifest["feature_ranges"]["lane"]["d_end"][1] <= 1.0

    # a few training steps on the converted data
    from scene_decider.models import ModelConfig
    from scene_decider.training.config import TrainConfig
    from scene_decider.training.trainer import train

    metrics = train(out, TrainConfig(model=ModelConfig.paper("scene_sets"), steps=5, batch_size=8, log_every=5,
                                     checkpoint_every=5, chunk_steps=8), progress=False)
    assert metrics["steps"] == 5 and np.isfinite(metrics["final_loss"])


def test_actions_from_lane_changes_are_the_executed_ones(recorded):
    ref_dir, bags = recorded
    ref = load_dataset(ref_dir)
    eps, summary = episodes_from_bag(bags[0], BagConversionConfig(action_source="lane"))
    (ep,) = eps
    want = np.where(ref.executed[:15], ref.action[:15], 0)
    np.testing.assert_array_equal(ep.actions, want)
    np.testing.assert_array_equal(ep.executed, ref.executed[:15])
    assert summary["actions_from_lane"] == 15 and summary["actions_from_command"] == 0
    # a bag's end marked terminal on request
    eps, _ = episodes_from_bag(bags[0], BagConversionConfig(bag_end="terminal"))
    assert eps[-1].terminated


def test_lane_change_detection():
    """One change is one manoeuvre (oracle: the changes written out by hand)."""
    egos = [(0, 1, False, 0), (500, 1, True, 1), (1000, 2, True, 1), (2000, 2, False, 0), (2500, 2, True, -1)]
    assert [(c.start_ns, c.direction, c.completed) for c in lane_changes(egos)] == [(500, 1, True), (2500, -1, False)]
    # a lane-index change nobody flagged; the flag cleared in the message that shows the new lane; in progress
    # at the first message; a flagged change that reverses direction; an abort
    egos = [(0, 1, True, 1), (100, 2, False, 0), (200, 1, False, 0), (300, 1, True, 1), (400, 1, True, -1),
            (500, 0, True, -1), (600, 0, True, 1), (700, 0, False, 0)]
    assert [(c.start_ns, c.direction, c.completed) for c in lane_changes(egos)] == [
        (0, 1, True), (200, -1, True), (300, 1, False), (400, -1, True), (600, 1, False)]


def _lane_change_bag(path: Path, events: dict[float, tuple[int, bool, int]]) -> Path:
    """A 10 Hz bag from 100 s to 112 s without commands; ``events``: time [s] -> (lane, in progress, direction)."""
    from scene_decider.scene import EgoState, Lane, Scene

    rec = BagRecorder(path, command=None)
    state = (0, False, 0)
    for k in range(121):
        t = 100.0 + 0.1 * k
        state = next((v for e, v in events.items() if abs(e - t) < 1e-6), state)
        lane, flag, direction = state
        rec.scene(Scene(stamp=t, ego=EgoState(8.0 * k, lane, 9.0, 10.0, lane_change_in_progress=flag,
                                              lane_change_direction=direction),
                        lanes=(Lane(0, True), Lane(1, True))))
    rec.close()
    return path


@pytest.mark.parametrize(("events", "actions", "executed"), [
    # a 2 s change: flagged at 101.5 s, on the new lane at 102.5 s, done at 103.5 s: the decision at 100 s only
    ({101.5: (0, True, 1), 102.5: (1, True, 1), 103.5: (1, False, 0)}, [1, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]),
    ({100.3: (0, True, 1), 101.0: (1, True, 1), 101.8: (1, False, 0)}, [1, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]),
    ({102.5: (1, False, 0)}, [0, 1, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]),  # seen only in lane_index
    ({101.0: (0, True, 1), 102.5: (0, False, 0)}, [1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]),  # aborted
    # first flagged in the scene of the decision at 102 s: it started before that decision, in the period of 100 s
    ({102.0: (0, True, 1), 103.0: (1, False, 0)}, [1, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0]),
    ({102.1: (0, True, -1), 102.2: (0, True, 1), 103.0: (1, False, 0)}, [0, 2, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]),
], ids=["spans_a_decision", "inside_a_period", "lane_index_only", "aborted", "flagged_at_a_decision",
        "first_of_two_in_a_period"])
def test_a_lane_change_labels_the_one_decision_in_whose_period_it_starts(tmp_path, events, actions, executed):
    """(Was: a change spanning a decision stamp gave two executed LEFTs; an aborted one an executed LEFT.)"""
    (ep,), _ = episodes_from_bag(_lane_change_bag(tmp_path / "lc", events))
    assert ep.actions == actions and [int(x) for x in ep.executed] == executed


def test_bags_without_the_needed_topics_are_refused(tmp_path):
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "no_lanes"
    rec = BagRecorder(bag, topics={k: v for k, v in TOPICS.items() if k != "lanes"}, command=None)
    rec.scene(Scene(stamp=1.0, ego=EgoState(0.0, 0, 5.0, 10.0), lanes=(Lane(0, True),)))
    rec.close()
    with pytest.raises(BagError, match=r"no_lanes: cannot convert: lanes: no scene_decider_msgs/msg/LaneArray topic"):
        episodes_from_bag(bag)
    with pytest.raises(BagError, match="not a rosbag2 bag directory"):
        episodes_from_bag(tmp_path)
    with pytest.raises(BagError, match="nope: no such bag directory"):
        episodes_from_bag(tmp_path / "nope")
    (tmp_path / "killed").mkdir()  # what a killed recorder leaves: an .mcap, no metadata.yaml
    (tmp_path / "killed" / "killed.mcap").write_bytes((bag / "no_lanes.mcap").read_bytes()[:500])
    with pytest.raises(BagError, match=r"no metadata.yaml\); an MCAP file without one .*'scene-decider recover-bag "):
        episodes_from_bag(tmp_path / "killed")
    assert main([str(bag), "--out", str(tmp_path / "x"), "--quiet"]) == 2
    # commands required but absent; a too short bag
    bag2 = tmp_path / "short"
    rec = BagRecorder(bag2, command=None, storage="sqlite3")
    rec.scene(Scene(stamp=1.0, ego=EgoState(0.0, 0, 5.0, 10.0), lanes=(Lane(0, True),)))
    rec.close()
    with pytest.raises(BagError, match="no scene_decider_msgs/msg/LaneChangeCommand topic"):
        episodes_from_bag(bag2, BagConversionConfig(action_source="command"))
    with pytest.raises(BagError, match="fewer than two decisions"):
        episodes_from_bag(bag2)


def test_latest_map_bags_with_quiet_map_topics_and_gaps(tmp_path):
    """Map topics recorded once; the objects every 0.5 s; a 10 s gap splits the bag into two episodes."""
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "map_once"
    rec = BagRecorder(bag, command=None)
    lanes = (Lane(0, True), Lane(1, True, distance_to_end=9000.0))
    stamps = [0.5 * k for k in range(9)] + [14.0 + 0.5 * k for k in range(5)]
    for i, t in enumerate(stamps):
        lane = 1 if t < 1.2 else 0  # a change to the right between 1.0 and 1.5 s
        rec.scene(Scene(stamp=t, ego=EgoState(10.0 * t, lane, 9.0, 10.0), lanes=lanes),
                  skip=() if i == 0 else ("lanes", "signs"))
    rec.close()
    with pytest.raises(BagError, match="fewer than two decisions"):
        episodes_from_bag(bag)  # exact policy: no scene without lanes and signs of the same stamp
    eps, _summary = episodes_from_bag(bag, BagConversionConfig(sync_policy="latest_map", map_max_age=30.0))
    assert [len(ep.actions) for ep in eps] == [2, 1]  # decisions at 0, 2, 4 s, then 14, 16 s
    assert eps[0].actions == [2, 0] and eps[0].speed_rewards == pytest.approx([0.9, 0.9])
    assert [ep.episode for ep in eps] == [0, 1] and not any(ep.terminated for ep in eps)
    assert eps[0].states[0].lanes[1, 1] == pytest.approx(9.0)  # stored unclipped: the policy clips
    out = tmp_path / "ds"
    convert_bags([bag], out, BagConversionConfig(sync_policy="latest_map", map_max_age=30.0), progress=False)
    assert load_dataset(out).num_transitions == 3
    with pytest.raises(BagError, match="not empty"):
        convert_bags([bag], out, BagConversionConfig(sync_policy="latest_map", map_max_age=30.0), progress=False)


def test_reads_bags_of_the_mcap_writer_of_bag_record(tmp_path):
    """bag_record's own MCAP writer (mcap + ros2msg schemas): the converter reads its bags too."""
    from rclpy.serialization import serialize_message

    from scene_decider.nodes import bag_record
    from scene_decider.nodes.convert import scene_to_messages, seconds_to_ns
    from scene_decider.scene import EgoState, Lane, Scene

    writer_cls = getattr(bag_record, "BagWriter", None)
    if writer_cls is None or not hasattr(writer_cls, "add_topic"):
        pytest.skip("bag_record no longer has the mcap BagWriter")
    w = writer_cls(tmp_path / "rec")
    for role, topic in TOPICS.items():
        w.add_topic(topic, f"scene_decider_msgs/msg/{TYPES[role]}")
    for k in range(3):
        scene = Scene(stamp=2.0 * k, ego=EgoState(8.0 * k, 0, 8.0, 10.0), lanes=(Lane(0, True),))
        msgs = scene_to_messages(scene)
        for role, topic in TOPICS.items():
            w.write(topic, serialize_message(getattr(msgs, role)), seconds_to_ns(scene.stamp) + 1000)
    w.close()
    (ep,), summary = episodes_from_bag(tmp_path / "rec")
    assert ep.actions == [0, 0] and ep.speed_rewards == pytest.approx([0.8, 0.8]) and summary["scenes"] == 3


def test_a_bag_of_closed_loop_record_converts(ros_env, ros_domain, tmp_path):
    """The real recorder: closed_loop --record (bridge, decider, gate over DDS) -> dataset-from-bag."""
    import subprocess
    import sys

    from scene_decider.nodes.live_view import LiveView, serve_bag
    from scene_decider.bag_reading import iter_bag_messages

    bag = tmp_path / "bag"
    run = subprocess.run([sys.executable, "-m", "scene_decider.nodes.closed_loop", "--duration", "30", "--no-baseline",
                          "--n-vehicles", "40", "--record", str(bag), "--domain-id", str(ros_domain)],
                         check=False, env=ros_env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    (ep,), summary = episodes_from_bag(bag)
    assert summary["scenes"] == 15 and summary["actions_from_command"] == 14 == len(ep.actions)
    commands: dict = {}  # the first command received for each scene: the one the bridge executed
    for _, _, _, m in iter_bag_messages(bag, ["/safety_gate/output/command"]):
        commands.setdefault((m.header.stamp.sec, m.header.stamp.nanosec), m.action)
    egos = [m for _, _, _, m in iter_bag_messages(bag, ["/sumo_bridge/output/ego"])]
    assert ep.actions == [commands[(e.header.stamp.sec, e.header.stamp.nanosec)] for e in egos[:-1]]
    assert ep.speed_rewards == pytest.approx([1 - abs(e.speed - e.desired_speed) / e.desired_speed for e in egos[1:]])
    lane_changed = [a.lane_index != b.lane_index for a, b in itertools.pairwise(egos)]
    assert [x and a != 0 for x, a in zip(lane_changed, ep.actions)] == ep.executed
    view = LiveView(port=0)  # and the same bag through the live view
    try:
        counts = serve_bag(view, str(bag), (), "/decider/output/proposal",
                           "/safety_gate/output/command", rate=0)
    finally:
        view.close()
    n = {t: sum(1 for _ in iter_bag_messages(bag, [t])) for t in ("/decider/output/proposal",
                                                                   "/safety_gate/output/command")}
    assert counts == {"scenes": 15, "proposals": n["/decider/output/proposal"],
                      "commands": n["/safety_gate/output/command"], "invalid_scenes": 0}


def test_subcommand_is_registered(capsys):
    from scene_decider.cli import main as cli_main

    with pytest.raises(SystemExit) as exc:
        cli_main(["dataset-from-bag", "--help"])
    assert exc.value.code == 0 and "--out" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        cli_main(["--help"])
    out = capsys.readouterr().out
    assert "dataset-from-bag" in out and "recover-bag" in out


def test_epoch_stamps_keep_nanosecond_exactness(tmp_path):
    """Stamps of a real car (Unix time): the lane change seen only in the next decision's ego counts."""
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "epoch"
    rec = BagRecorder(bag, command=None)
    t0 = 1_765_000_000_123_456_789  # [ns] float seconds cannot hold these nanoseconds exactly
    for k, lane in enumerate((1, 0, 0, 1)):
        rec.scene(Scene(stamp=0.0, ego=EgoState(20.0 * k, lane, 10.0, 10.0), lanes=(Lane(0, True), Lane(1, True))),
                  stamp_ns=t0 + 2_000_000_001 * k)
    rec.close()
    (ep,), _ = episodes_from_bag(bag)
    assert ep.actions == [2, 0, 1] and ep.executed == [True, False, True]


def test_bad_commands_options_and_out_paths_are_one_line_errors(tmp_path, capsys):
    """A command action outside keep/left/right (was a KeyError traceback), an --out that is a file, non-finite
    --max-gap or --map-max-age (were OverflowError tracebacks): exit 2 with one line."""
    from scene_decider.nodes.convert import command_msg, seconds_to_ns, seconds_to_stamp
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "cmd7"
    rec = BagRecorder(bag)
    for k in range(3):
        scene = Scene(stamp=2.0 * k, ego=EgoState(8.0 * k, 0, 8.0, 10.0), lanes=(Lane(0, True),))
        rec.scene(scene)
        msg = command_msg(0, seconds_to_stamp(scene.stamp), "/safety_gate", approved=True)
        msg.action = 7
        rec._write("command", msg, seconds_to_ns(scene.stamp) + 5_000_000)
    rec.close()

    def error(*argv) -> str:
        assert main([*argv, "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, err
        return err

    assert "cmd7: the recorded command for the decision at 0.000 s has action 7" in error(str(bag), "--out",
                                                                                          str(tmp_path / "a"))
    assert not (tmp_path / "a").exists()
    ok = ["--action-source", "lane"]
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert "afile: exists and is not a directory" in error(str(bag), "--out", str(afile), *ok)
    assert "max_gap must be a finite number" in error(str(bag), "--out", str(tmp_path / "b"), "--max-gap", "inf", *ok)
    assert "map_max_age must be a finite number" in error(str(bag), "--out", str(tmp_path / "c"), "--map-max-age",
                                                          "inf", "--sync-policy", "latest_map", *ok)
    assert main([str(bag), "--out", str(tmp_path / "d"), "--quiet", *ok]) == 0  # the lane changes, not the commands
    assert load_dataset(tmp_path / "d").num_transitions == 2


def _corrupted_bag(path: Path, offset: int) -> Path:
    """40 scenes at 2 Hz, 200 bytes XOR-ed at ``offset`` of the MCAP file."""
    from scene_decider.scene import EgoState, Lane, Scene

    rec = BagRecorder(path, command=None)
    for k in range(40):
        rec.scene(Scene(stamp=0.5 * k, ego=EgoState(5.0 * k, 0, 9.0, 10.0), lanes=(Lane(0, True),)))
    rec.close()
    f = path / f"{path.name}.mcap"
    data = bytearray(f.read_bytes())
    for k in range(offset, offset + 200):
        data[k] ^= 0x5A
    f.write_bytes(bytes(data))
    return path


def test_a_bag_the_reader_stops_in_silently_is_refused(tmp_path, capsys):
    """A damaged record inside a chunk: the reader stops there without an error (was: converted part of the
    bag, exit 0); its count falls short of the MCAP summary's statistics. A damaged stored definition: one line."""
    from scene_decider.bag_reading import iter_bag_messages

    bag = _corrupted_bag(tmp_path / "cut", 10000)
    with pytest.raises(BagError, match=r"cut: truncated or corrupted: read \d+ of the 160 messages its MCAP summary"):
        episodes_from_bag(bag)
    with pytest.raises(BagError, match="truncated or corrupted"):
        list(iter_bag_messages(bag))
    assert main([str(bag), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "truncated or corrupted" in capsys.readouterr().err
    bag = _corrupted_bag(tmp_path / "schema", 21000)  # inside the summary's schema records
    with pytest.raises(BagError, match="schema: the message definition of scene_decider_msgs/msg/VehicleArray "
                                       "stored in the bag cannot be parsed"):
        episodes_from_bag(bag)


def test_a_bag_of_an_earlier_message_definition_is_one_line(tmp_path, capsys):
    """VehicleArray recorded before perception_range existed (was: an AttributeError traceback)."""
    from scene_decider.bag_reading import iter_bag_messages

    bag = old_definition_bag(tmp_path / "old")
    assert main([str(bag), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and (
        "old: topic /perception/vehicles (scene_decider_msgs/msg/VehicleArray) was recorded with another definition "
        "of that message than the installed one (RIHS01 ") in err and "... installed)" in err, err
    with pytest.raises(BagError, match="was recorded with another definition"):
        list(iter_bag_messages(bag))


def test_the_summary_line_says_what_was_dropped_or_unused(tmp_path, capsys):
    """Scenes dropped as out of stamp order (a clock reset) and commands at no decision stamp were counted only in
    the manifest, or nowhere (review s9/bags F8, F9)."""
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "reset"
    rec = BagRecorder(bag)
    stamps = [10.0 + 0.5 * k for k in range(9)] + [5.0 + 0.5 * k for k in range(4)]  # back by 9 s after 14 s
    for k, t in enumerate(stamps):  # logged in order, 0.5 s apart
        rec.scene(Scene(stamp=t, ego=EgoState(10.0 * t, 0, 9.0, 10.0), lanes=(Lane(0, True),)),
                  log_ns=10 ** 10 + 5 * 10 ** 8 * k)
    for t in (10.0, 11.0, 13.0, 14.0):  # 11 and 13 s are no decision stamps (decisions at 10, 12, 14 s), and the
        rec.command(0, t)                # last decision (14 s) has no transition (was: counted as used; s9/diff L6)
    rec.close()
    manifest = convert_bags([bag], tmp_path / "ds", progress=True)
    line = capsys.readouterr().out
    assert "(13 scenes" not in line and "9 scenes, 0 invalid, 4 dropped as out of stamp order" in line, line
    assert "3 recorded command(s) label no transition, unused" in line, line
    assert manifest["bags"][0]["reordered_scenes"] == 4 and manifest["bags"][0]["commands_unused"] == 3


def test_a_bag_without_signs_converts_with_without_signs(tmp_path, capsys):
    """A car that publishes no TrafficSignArray (was: refused with no way round; review s9/bags F10)."""
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "nosigns"
    rec = BagRecorder(bag, topics={k: v for k, v in TOPICS.items() if k != "signs"}, command=None)
    for k, lane in enumerate((0, 0, 1, 1)):
        rec.scene(Scene(stamp=2.0 * k, ego=EgoState(16.0 * k, lane, 8.0, 10.0), lanes=(Lane(0, True), Lane(1, True))))
    rec.close()
    with pytest.raises(BagError, match=r"signs: no scene_decider_msgs/msg/TrafficSignArray topic \(--without-signs"):
        episodes_from_bag(bag)
    (ep,), summary = episodes_from_bag(bag, BagConversionConfig(without_signs=True))
    assert ep.actions == [0, 1, 0] and ep.executed == [False, True, False] and summary["scenes"] == 4
    assert main([str(bag), "--out", str(tmp_path / "ds"), "--without-signs", "--quiet"]) == 0
    assert load_dataset(tmp_path / "ds").num_transitions == 3


@pytest.mark.parametrize("shift", [10.0, 10.25])
def test_ego_messages_of_a_clock_reset_make_no_lane_change(tmp_path, shift):
    """Header stamps jump back ``shift`` s halfway (log times monotonic); the ego is on lane 0 before the jump and
    on lane 1 after it. The scenes after the jump are dropped as out of stamp order, and so must their EgoState
    messages be: the kept half holds no lane change (was: with 10.25 s they fed the lane-change detection,
    interleaved by stamp, and gave four executed LEFTs; review s9/diff M2)."""
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "reset"
    rec = BagRecorder(bag, command=None)
    for k in range(40):
        t = 100.0 + 0.5 * k - (shift if k >= 20 else 0.0)
        rec.scene(Scene(stamp=t, ego=EgoState(5.0 * k, 0 if k < 20 else 1, 9.0, 10.0),
                        lanes=(Lane(0, True), Lane(1, True))), log_ns=10 ** 11 + 5 * 10 ** 8 * k)
    rec.close()
    (ep,), summary = episodes_from_bag(bag, BagConversionConfig(action_source="lane"))
    assert summary["scenes"] == 20 and summary["reordered_scenes"] == 20
    assert ep.actions == [0, 0, 0, 0] and ep.executed == [False] * 4


def test_the_installed_definitions_are_found_one_way_by_every_tool(tmp_path, monkeypatch):
    """bag_replay and dataset-from-bag check a bag against the same installed definitions: those of the first
    AMENT_PREFIX_PATH entry that has the package, then the venv's (was: dataset-from-bag read only the venv's;
    review s9/diff L9)."""
    import shutil
    import sys

    from scene_decider.bag_reading import PKG
    from scene_decider.nodes.bag_replay import bag_schemas, schema_problem
    from scene_decider.scene import EgoState, Lane, Scene

    bag = tmp_path / "bag"
    rec = BagRecorder(bag, command=None)
    for k in range(3):
        rec.scene(Scene(stamp=2.0 * k, ego=EgoState(16.0 * k, 0, 8.0, 10.0), lanes=(Lane(0, True),)))
    rec.close()
    assert episodes_from_bag(bag)[1]["scenes"] == 3
    other = tmp_path / "prefix" / "share" / PKG / "msg"  # another install, whose EgoState has one more field
    shutil.copytree(Path(sys.prefix) / "share" / PKG / "msg", other)
    (other / "EgoState.msg").write_text((other / "EgoState.msg").read_text() + "\nfloat64 extra\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "prefix"))
    name, encoding, text = bag_schemas(bag)[TOPICS["ego"]]
    assert "another definition" in schema_problem(TOPICS["ego"], name, encoding, text)
    with pytest.raises(BagError, match=r"/sumo_bridge/output/ego \(scene_decider_msgs/msg/EgoState\) was recorded "
                                       r"with another definition"):
        episodes_from_bag(bag)


def test_a_bag_storing_ros2idl_definitions_is_checked_by_its_stated_hash(tmp_path):
    """rosbag2 stores ``ros2idl`` for a type that ships only an .idl; rosbags cannot parse rosidl's IDL (its
    annotations), so the RIHS01 check uses the hash the bag states (was: 'cannot be parsed (corrupted?)';
    review s9/diff L11)."""
    from scene_decider.bag_reading import installed_store
    from scene_decider.scene import EgoState, Lane, Scene

    good = installed_store().hash_rihs01("scene_decider_msgs/msg/EgoState")
    for name, stated in (("same", good), ("other", "RIHS01_" + "ab" * 32)):
        rec = BagRecorder(tmp_path / name, command=None, idl={"ego": stated})
        for k in range(3):
            rec.scene(Scene(stamp=2.0 * k, ego=EgoState(16.0 * k, k // 2, 8.0, 10.0), lanes=(Lane(0, True),
                                                                                             Lane(1, True))))
        rec.close()
    (ep,), summary = episodes_from_bag(tmp_path / "same")
    assert summary["scenes"] == 3 and ep.actions == [0, 1] and ep.executed == [False, True]
    with pytest.raises(BagError, match=r"/sumo_bridge/output/ego \(scene_decider_msgs/msg/EgoState\) was recorded "
                                       r"with another definition .*RIHS01 abababababab\.\.\. stated in the bag"):
        episodes_from_bag(tmp_path / "other")
