"""``scene-decider dataset-from-bag``: recorded rosbag2 bags -> the offline dataset ``scene-decider train`` reads.

    scene-decider dataset-from-bag bags/run1 bags/run2 --out data/recorded
    scene-decider dataset-from-bag bags/drive --out data/drive --sync-policy latest_map \\
        --topic vehicles=/perception/objects --command-topic /safety_gate/output/command

The paper learns offline from recorded driving; this turns bags of our four input topics
(VehicleArray, LaneArray, TrafficSignArray, EgoState: the ego's odometry is its EgoState) into the
format of :mod:`scene_decider.dataset`, so what a car recorded trains a policy like SUMO data does.

Per bag (one bag = one episode, split where the recording has a gap longer than ``--max-gap``):

* **scenes** (``--without-signs``: three topics, for a bag without TrafficSignArray; every scene
  then has no signs, which the features do not read): the four topics are matched by :class:`scene_decider.nodes.sync.SceneSynchronizer`
  (``--sync-policy exact`` or ``latest_map``, as in the nodes), converted and validated by
  :func:`scene_decider.nodes.convert.scene_from_messages`; malformed scenes are skipped and counted.
* **decision stamps**: the first scene, then each first scene at least ``--decision-period`` (2 s,
  the paper's) after the previous decision (tolerance ``--sync-tolerance``).
  States are :func:`scene_decider.features.scene_features` of the scenes at the decision stamps.
* **action** of decision k: the recorded command (``LaneChangeCommand.action`` of the first command
  stamped with the scene's stamp, the one the bridge executes, on ``--command-topic``; by default the one LaneChangeCommand
  topic of the bag or ``/safety_gate/output/command``); without one (``--action-source lane``, or no
  command for that decision) the ego's own lane change: the direction of the first lane change
  that *starts* in the period, see :func:`lane_changes`.
  ``executed``: that change goes in the commanded direction and completed (the lane index changed).
* **lane changes** (:func:`lane_changes`, from the EgoState messages in the order received, each one
  only if its stamp is after that of the last one used: the rule of the scenes, so after a clock
  that jumped back the ego messages of the dropped scenes are dropped too, and of several messages
  with one stamp the first received is used): one change
  is one manoeuvre, however long it takes. It starts at the first message that sets
  ``lane_change_in_progress`` (with a direction: newly, or in the other direction), or at a change of
  ``lane_index`` that no change in progress explains; it completes when the lane index moves in its
  direction before the flag is cleared. A change belongs to the one period (t_k, t_k+1] in which it
  starts: the period runs from the ego message of decision k's scene (excluded) to that of decision
  k+1 (included). So a 4 s change that starts at 1.5 s and crosses the lane at 2.5 s labels the
  decision at 0 s (LEFT, executed) and not the one at 2 s (taken during the change: KEEP, unless a
  command was recorded), and a change flagged and then aborted (the lane never changes) labels its
  decision LEFT or RIGHT with ``executed`` False: what SUMO data holds for a requested change that
  was not carried out (the trainer charges the lane-change penalty of the request, as for SUMO).
* **reward**: the paper's speed reward ``1 - |v - v_des| / v_des`` of the ego's speed and desired
  speed at t_k+1 (the trainer subtracts the lane-change penalty, as for SUMO data).
* **what is left out** is counted in the manifest's ``bags`` and in the line printed per bag:
  invalid scenes, scenes dropped as out of stamp order (``reordered_scenes``: a clock that jumped
  back), and recorded commands that label no transition (``commands_unused``: stamped at no decision,
  or at an episode's last decision scene, which has no next state; an invalid scene at a decision
  stamp shifts every later decision, so commands recorded once per period go unused).
* **terminal**: a bag's end is a time limit, not a terminal state (``terminal`` False, the SUMO
  data's convention); ``--bag-end terminal`` marks the last transition of every bag terminal.

Bags are rosbag2 directories (``metadata.yaml`` + MCAP or SQLite files: what ``bag_record`` and
``ros2 bag record`` write), read with ``rosbags`` (:mod:`scene_decider.bag_reading`) and the
message definitions stored in the bag (the installed ``scene_decider_msgs`` definitions for bags
that store none). A stored ``scene_decider_msgs`` definition must be the installed one (same
RIHS01 hash, computed from the text): a bag recorded by another version of the messages is
refused, naming the topic and type, rather than read with fields missing (a definition stored as
``ros2idl``, which rosbags cannot parse when it carries rosidl's annotations, is checked by the
hash the bag states and read with the installed definition). No rclpy.
"""
from __future__ import annotations

import argparse
import bisect
import dataclasses
import itertools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from scene_decider.bag_reading import PKG, BagError, decoded_messages, open_reader
from scene_decider.dataset import FORMAT_VERSION, Episode, write_manifest, write_shard
from scene_decider.features import (
    LANE_FEATURES,
    STATIC_FEATURES,
    VEHICLE_FEATURES,
    FeatureConfig,
    FeatureRanges,
    scene_features,
)
from scene_decider.scene import Action, Scene, SceneValidationError

INPUT_TYPES = {"vehicles": f"{PKG}/msg/VehicleArray", "lanes": f"{PKG}/msg/LaneArray",
               "signs": f"{PKG}/msg/TrafficSignArray", "ego": f"{PKG}/msg/EgoState"}
COMMAND_TYPE = f"{PKG}/msg/LaneChangeCommand"
DEFAULT_COMMAND_TOPIC = "/safety_gate/output/command"
ACTION_SOURCES = ("auto", "command", "lane")
BAG_ENDS = ("truncated", "terminal")
EPISODES_PER_SHARD = 10


@dataclass(frozen=True)
class BagConversionConfig:
    """How bags become transitions (every field is a command-line option)."""

    decision_period: float = 2.0  # [s] time between decisions (the paper: 2 s)
    sync_policy: str = "exact"  # scene_decider.nodes.sync.POLICIES
    sync_tolerance: float = 0.01  # [s] stamp tolerance of one scene (and of a decision stamp)
    map_max_age: float = 1.0  # [s] latest_map: oldest lanes/signs message accepted
    action_source: str = "auto"  # auto: the command where recorded, else the lane change
    command_topic: str = ""  # empty: the bag's only LaneChangeCommand topic, or DEFAULT_COMMAND_TOPIC
    topics: tuple[tuple[str, str], ...] = ()  # (role, topic) overrides, role in INPUT_TYPES
    bag_end: str = "truncated"  # truncated (not terminal) or terminal
    max_gap: float = 3.0  # [s] longer gaps between decision scenes split a bag into episodes
    frame_id: str = ""  # road frame every message must carry; empty: any (all four equal)
    without_signs: bool = False  # the bag has no TrafficSignArray topic: scenes get none (features read none)
    feature_config: FeatureConfig = field(default_factory=FeatureConfig)

    def __post_init__(self) -> None:
        from scene_decider.nodes.sync import POLICIES

        if not (self.decision_period > 0 and math.isfinite(self.decision_period)):
            raise ValueError(f"decision_period must be > 0 s, got {self.decision_period}")
        if self.sync_policy not in POLICIES:
            raise ValueError(f"sync_policy must be one of {POLICIES}, got {self.sync_policy!r}")
        if not 0 <= self.sync_tolerance < self.decision_period / 2:
            raise ValueError(f"sync_tolerance must be in [0, decision_period / 2), got {self.sync_tolerance}")
        if not (self.map_max_age > 0 and math.isfinite(self.map_max_age)):
            raise ValueError(f"map_max_age must be a finite number > 0 s, got {self.map_max_age}")
        if self.action_source not in ACTION_SOURCES:
            raise ValueError(f"action_source must be one of {ACTION_SOURCES}, got {self.action_source!r}")
        if self.bag_end not in BAG_ENDS:
            raise ValueError(f"bag_end must be one of {BAG_ENDS}, got {self.bag_end!r}")
        if not (self.max_gap > self.decision_period and math.isfinite(self.max_gap)):
            raise ValueError(f"max_gap must be a finite number that exceeds decision_period, got {self.max_gap}")
        for role, _ in self.topics:
            if role not in INPUT_TYPES:
                raise ValueError(f"--topic {role}=...: role must be one of {sorted(INPUT_TYPES)}")


# ------------------------------------------------------------------------------ topics

def choose_topics(path: Path, available: dict[str, str], config: BagConversionConfig) -> tuple[dict[str, str], str]:
    """(role -> topic of the four inputs, command topic or '') of a bag whose topics are ``available``."""
    overrides = dict(config.topics)
    roles: dict[str, str] = {}
    problems = []
    for role, msgtype in INPUT_TYPES.items():
        if role == "signs" and config.without_signs:
            continue  # read_bag gives every scene an empty TrafficSignArray
        if role in overrides:
            topic = overrides[role]
            if available.get(topic) != msgtype:
                problems.append(f"{role}: topic {topic} is {available.get(topic, 'absent')}, "
                                f"need {msgtype}")
            roles[role] = topic
            continue
        cands = sorted(t for t, ty in available.items() if ty == msgtype)
        if len(cands) == 1:
            roles[role] = cands[0]
        elif not cands:
            problems.append(f"{role}: no {msgtype} topic" + (
                " (--without-signs for a bag without signs: the features read none)" if role == "signs" else ""))
        else:
            problems.append(f"{role}: several {msgtype} topics {cands}, choose one with --topic {role}=TOPIC")
    if problems:
        listing = ", ".join(f"{t} ({ty})" for t, ty in sorted(available.items())) or "none"
        raise BagError(f"{path}: cannot convert: {'; '.join(problems)}. The bag holds: {listing}")
    command = ""
    if config.action_source != "lane":
        cmds = sorted(t for t, ty in available.items() if ty == COMMAND_TYPE)
        if config.command_topic:
            if available.get(config.command_topic) != COMMAND_TYPE:
                raise BagError(f"{path}: --command-topic {config.command_topic} is not a {COMMAND_TYPE} topic "
                               f"of the bag (its LaneChangeCommand topics: {cmds or 'none'})")
            command = config.command_topic
        elif DEFAULT_COMMAND_TOPIC in cmds:
            command = DEFAULT_COMMAND_TOPIC
        elif len(cmds) == 1:
            command = cmds[0]
        elif cmds:
            raise BagError(f"{path}: several LaneChangeCommand topics {cmds}: choose one with --command-topic "
                           f"or use --action-source lane")
        if config.action_source == "command" and not command:
            raise BagError(f"{path}: --action-source command but the bag has no {COMMAND_TYPE} topic")
    return roles, command


def no_signs(vehicles) -> SimpleNamespace:
    """The empty TrafficSignArray of a stack that publishes none (``--without-signs``), stamped as ``vehicles``."""
    return SimpleNamespace(header=vehicles.header, signs=[])


def input_topics(path: str | Path, topics: Sequence[tuple[str, str]] = (), without_signs: bool = False
                 ) -> dict[str, str]:
    """role -> topic of a bag's four inputs (three ``without_signs``), found as dataset-from-bag finds them:
    by message type, ``topics`` ((role, topic) pairs, ``--topic ROLE=TOPIC``) naming the topic of a role
    where the bag has several of its type. :class:`BagError` naming the bag otherwise."""
    path = Path(path)
    reader = open_reader(path)
    try:
        available = {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()
    roles, _ = choose_topics(path, available, BagConversionConfig(topics=tuple(topics), action_source="lane",
                                                                  without_signs=without_signs))
    return roles


def topic_override(text: str) -> tuple[str, str]:
    """``ROLE=/topic`` (the ``--topic`` option of dataset-from-bag and live_view) -> (role, topic)."""
    role, sep, topic = text.partition("=")
    if not sep or role not in INPUT_TYPES or not topic.startswith("/"):
        raise argparse.ArgumentTypeError(f"expected ROLE=/topic with ROLE in {sorted(INPUT_TYPES)}, got {text!r}")
    return role, topic


@dataclass
class BagContents:
    """What one bag holds for the conversion, in stamp order."""

    scenes: list[tuple[int, Scene]]  # (stamp ns of the set, scene): complete, valid scenes in stamp order
    egos: list[tuple[int, int, bool, int]]  # ego messages in receive order whose stamp is after the last kept one:
    #                                         (stamp ns, lane, lc in progress, lc direction), strictly increasing
    commands: dict[int, int]  # scene stamp ns -> commanded action (first command received for it)
    counts: dict[str, int]
    ego_stamps: dict[int, int] = field(default_factory=dict)  # scene stamp ns -> stamp ns of the scene's ego


def read_bag(path: str | Path, config: BagConversionConfig = BagConversionConfig()) -> BagContents:
    """Synchronize, convert and validate the scenes of one bag; collect ego messages and commands."""
    from scene_decider.nodes.convert import scene_from_messages, stamp_to_ns
    from scene_decider.nodes.sync import SceneSynchronizer

    path = Path(path)
    reader = open_reader(path)
    try:
        available = {c.topic: c.msgtype for c in reader.connections}
        roles, command_topic = choose_topics(path, available, config)
        by_topic = {topic: role for role, topic in roles.items()}
        wanted = [c for c in reader.connections if c.topic in by_topic or c.topic == command_topic]
        sync = SceneSynchronizer(tolerance_ns=round(config.sync_tolerance * 1e9), queue_size=16,
                                 policy=config.sync_policy, map_max_age_ns=round(config.map_max_age * 1e9))
        scenes, egos, commands, ego_stamps = [], [], {}, {}
        counts = {"messages": 0, "scenes": 0, "invalid_scenes": 0, "reordered_scenes": 0, "commands": 0}
        last_stamp = None
        for conn, log_ns, msg in decoded_messages(reader, wanted, path):
            counts["messages"] += 1
            if conn.topic == command_topic:
                counts["commands"] += 1
                commands.setdefault(stamp_to_ns(msg.header.stamp), int(msg.action))
                continue
            role = by_topic[conn.topic]
            if role == "vehicles" and config.without_signs:  # no signs recorded: none, stamped as the vehicles
                sync.add("signs", no_signs(msg), log_ns)
            if role == "ego":  # the monotonic rule of the scenes: only a stamp after the last kept one
                ego_ns = stamp_to_ns(msg.header.stamp)
                if not egos or ego_ns > egos[-1][0]:
                    egos.append((ego_ns, int(msg.lane_index), bool(msg.lane_change_in_progress),
                                 int(msg.lane_change_direction)))
            matched = sync.add(role, msg, log_ns)
            if matched is None:
                continue
            if matched.reordered or (last_stamp is not None and matched.stamp_ns <= last_stamp):
                counts["reordered_scenes"] += 1
                continue
            try:
                scene = scene_from_messages(*matched.messages, frame_id=config.frame_id or None)
            except SceneValidationError:
                counts["invalid_scenes"] += 1
                continue
            last_stamp = matched.stamp_ns
            scenes.append((matched.stamp_ns, scene))
            ego_stamps[matched.stamp_ns] = stamp_to_ns(matched.messages.ego.header.stamp)
            counts["scenes"] += 1
    finally:
        reader.close()
    return BagContents(scenes, egos, commands, counts, ego_stamps)


# ------------------------------------------------------------------------------ transitions

def _ns(t: float) -> int:
    from scene_decider.nodes.convert import seconds_to_ns
    return seconds_to_ns(t)


Stamped = tuple[int, Scene]  # (stamp ns, scene): exact integer stamps (float seconds lose ns at epoch times)


def decision_segments(scenes: Sequence[Stamped], config: BagConversionConfig) -> list[list[Stamped]]:
    """The decision scenes of a bag, split into episodes at gaps longer than ``max_gap``."""
    period, tol = _ns(config.decision_period), _ns(config.sync_tolerance)
    gap = _ns(config.max_gap)
    segments: list[list[Stamped]] = []
    last = None
    for t, scene in scenes:
        if last is not None and t - last < period - tol:
            continue
        if last is None or t - last > gap:
            segments.append([])
        segments[-1].append((t, scene))
        last = t
    return [s for s in segments if len(s) >= 2]


@dataclass
class LaneChange:
    """One lane change of the ego, as its EgoState messages show it."""

    start_ns: int  # stamp of its first message (the flag newly set, or the lane index changed)
    direction: int  # +1 left, -1 right
    completed: bool  # the lane index moved in ``direction`` before the change ended


def lane_changes(egos: Sequence[tuple[int, int, bool, int]]) -> list[LaneChange]:
    """The ego's lane changes in ``egos`` ((stamp ns, lane, in progress, direction), in stamp order).

    A change starts at a message whose ``lane_change_in_progress`` is set with a direction the
    previous message did not have in progress (a change in progress at the first message starts
    there), or at a change of ``lane_index`` that the previous message's change in progress (same
    direction) does not explain; such a lane-index change completes it at once. A flagged change
    completes when the lane index moves in its direction while it is in progress, up to the message
    that clears the flag; one flagged and cleared without that is not completed (aborted).
    """
    changes: list[LaneChange] = []
    current: LaneChange | None = None  # the flagged change in progress at the previous message
    prev_lane = prev_flag = None
    for stamp, lane, in_progress, direction in egos:
        flag = direction if in_progress and direction in (1, -1) else 0
        crossed = 0 if prev_lane is None else (lane > prev_lane) - (lane < prev_lane)
        started = None
        if crossed and current is not None and prev_flag == crossed:
            current.completed = True  # the change in progress reached its lane
        elif crossed:
            started = LaneChange(stamp, crossed, True)  # a lane change no flag announced
            changes.append(started)
        if flag and flag != prev_flag:
            if started is None or started.direction != flag:
                started = LaneChange(stamp, flag, False)
                changes.append(started)
            current = started
        elif not flag:
            current = None
        prev_lane, prev_flag = lane, flag
    return changes


def first_within(stamps: Sequence[int], t: int, tol: int) -> int | None:
    """The first of the sorted ``stamps`` [ns] in [t - tol, t + tol]; None when none is: how a recorded
    command and a decision scene are matched (both ways: the command of a decision, the decision of a command)."""
    j = bisect.bisect_left(stamps, t - tol)
    return stamps[j] if j < len(stamps) and stamps[j] <= t + tol else None


def change_in_period(changes: Sequence[LaneChange], b0: int, b1: int) -> LaneChange | None:
    """The first of ``changes`` (in start order) that starts in (b0, b1] [ns]; None when none does."""
    i = bisect.bisect_right([c.start_ns for c in changes], b0)
    return changes[i] if i < len(changes) and changes[i].start_ns <= b1 else None


_DIRECTION_ACTION = {0: int(Action.KEEP), 1: int(Action.LEFT), -1: int(Action.RIGHT)}
_ACTION_DIRECTION = {v: k for k, v in _DIRECTION_ACTION.items()}


def episode_from_scenes(segment: Sequence[Stamped], contents: BagContents, config: BagConversionConfig,
                        episode: int, terminal: bool, counts: dict) -> Episode:
    """One episode: states at the decision scenes, recorded actions, speed rewards."""
    tol = _ns(config.sync_tolerance)
    stamps = sorted(contents.commands)
    changes = lane_changes(contents.egos)
    states = [scene_features(s, config.feature_config) for _, s in segment]
    actions, rewards, executed = [], [], []
    for (t0, s0), (t1, s1) in itertools.pairwise(segment):
        # from the ego message the decision saw (excluded) to the next decision scene's (included)
        change = change_in_period(changes, contents.ego_stamps.get(t0, t0), contents.ego_stamps.get(t1, t1))
        direction = 0 if change is None else change.direction
        commanded = None
        if config.action_source != "lane":
            stamp = first_within(stamps, t0, tol)
            commanded = None if stamp is None else contents.commands[stamp]
        if commanded is None:
            if config.action_source == "command":
                raise BagError(f"no recorded command for the decision at {s0.stamp:.3f} s "
                               f"(--action-source command)")
            action = _DIRECTION_ACTION[direction]
            counts["actions_from_lane"] += 1
        elif commanded not in _ACTION_DIRECTION:
            raise BagError(f"the recorded command for the decision at {s0.stamp:.3f} s has action {commanded}, "
                           f"not {int(Action.KEEP)} (keep), {int(Action.LEFT)} (left) or {int(Action.RIGHT)} (right)")
        else:
            action = commanded
            counts["actions_from_command"] += 1
        actions.append(action)
        executed.append(action != Action.KEEP and change is not None and change.completed
                        and direction == _ACTION_DIRECTION[action])
        v, v_des = s1.ego.speed, s1.ego.desired_speed
        rewards.append(1.0 - abs(v - v_des) / v_des)
    return Episode(episode, states, actions, rewards, executed, terminated=terminal)


def episodes_from_bag(path: str | Path, config: BagConversionConfig = BagConversionConfig(),
                      first_episode: int = 0) -> tuple[list[Episode], dict]:
    """All episodes of one bag and its summary (counts of scenes, decisions, action sources)."""
    contents = read_bag(path, config)
    segments = decision_segments(contents.scenes, config)
    if not segments:
        raise BagError(f"{path}: fewer than two decisions ({contents.counts['scenes']} complete scenes, "
                       f"{contents.counts['invalid_scenes']} invalid, decision period {config.decision_period} s): "
                       f"nothing to learn from")
    counts = dict(contents.counts, actions_from_command=0, actions_from_lane=0)
    episodes = []
    for k, seg in enumerate(segments):
        last = k == len(segments) - 1
        try:
            ep = episode_from_scenes(seg, contents, config, first_episode + k,
                                     terminal=last and config.bag_end == "terminal", counts=counts)
        except BagError as exc:
            raise BagError(f"{path}: {exc}") from exc
        episodes.append(ep)
    # a segment's last decision scene has no transition: its command is used by no action
    counts["commands_unused"] = unused_commands(contents.commands, [t for seg in segments for t, _ in seg[:-1]],
                                                _ns(config.sync_tolerance))
    summary = {"bag": str(path), "episodes": [ep.episode for ep in episodes],
               "transitions": sum(len(ep.actions) for ep in episodes), **counts}
    return episodes, summary


def unused_commands(commands: dict[int, int], decisions: Sequence[int], tol: int) -> int:
    """How many recorded command stamps [ns] are at none of ``decisions`` (within ``tol``): commands never used.

    ``decisions`` are the stamps of the decisions that label a transition (every decision scene but
    the last of each episode, which has no next state). A decision grid that moved (an invalid scene
    at a decision stamp shifts every later decision) strands commands recorded once per period; the
    summary says how many.
    """
    decisions = sorted(decisions)
    return sum(first_within(decisions, stamp, tol) is None for stamp in commands)


# ------------------------------------------------------------------------------ the dataset

def progress_line(i: int, n: int, bag, summary: dict, episodes: int) -> str:
    """The line convert_bags prints per bag: what was used, and what was dropped or left unused."""
    line = (f"[{i + 1}/{n}] {bag}: {summary['transitions']} transitions in {episodes} episode(s) "
            f"({summary['scenes']} scenes, {summary['invalid_scenes']} invalid")
    if summary["reordered_scenes"]:
        line += f", {summary['reordered_scenes']} dropped as out of stamp order"
    line += (f"; {summary['actions_from_command']} actions from commands, {summary['actions_from_lane']} "
             f"from lane changes")
    if summary["commands_unused"]:
        line += f"; {summary['commands_unused']} recorded command(s) label no transition, unused"
    return line + ")"


def convert_bags(bags: Sequence[str | Path], out: str | Path, config: BagConversionConfig = BagConversionConfig(),
                 progress: bool = True) -> dict:
    """Convert ``bags`` into a dataset directory ``out`` (must be empty or absent); returns the manifest."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BagError(f"{out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        raise BagError(f"{out}: output directory exists and is not empty")
    t_start = time.perf_counter()
    episodes: list[Episode] = []
    summaries = []
    for i, bag in enumerate(bags):
        eps, summary = episodes_from_bag(bag, config, first_episode=len(episodes))
        episodes.extend(eps)
        summaries.append(summary)
        if progress:
            print(progress_line(i, len(bags), bag, summary, len(eps)), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    shards = {}
    for k in range(0, len(episodes), EPISODES_PER_SHARD):
        part = episodes[k:k + EPISODES_PER_SHARD]
        name = f"shard-{k // EPISODES_PER_SHARD:05d}.npz"
        write_shard(out / name, part)
        shards[name] = {"episodes": [ep.episode for ep in part],
                        "transitions": sum(len(ep.actions) for ep in part)}
    states = [f for ep in episodes for f in ep.states]
    ranges = FeatureRanges.of_arrays(np.concatenate([f.vehicles for f in states]),
                                     np.concatenate([f.lanes for f in states]),
                                     np.stack([f.static for f in states]), source=f"dataset {out}")
    actions = np.array([a for ep in episodes for a in ep.actions], np.int64)
    cfg = dataclasses.asdict(config)
    cfg["topics"] = dict(config.topics)
    manifest = {
        "format_version": FORMAT_VERSION, "scenario": "recorded", "agent": "recorded",
        "complete": True, "source": "scene-decider dataset-from-bag", "conversion": cfg,
        "feature_config": dataclasses.asdict(config.feature_config),
        "feature_names": {"vehicle": list(VEHICLE_FEATURES), "lane": list(LANE_FEATURES),
                          "static": list(STATIC_FEATURES)},
        "feature_ranges": ranges.to_dict(), "bags": summaries, "shards": shards,
        "totals": {"episodes": len(episodes), "transitions": len(actions), "states": len(states),
                   "actions": [int(np.count_nonzero(actions == a)) for a in range(3)],
                   "executed": int(sum(sum(ep.executed) for ep in episodes))},
        "wall_s": round(time.perf_counter() - t_start, 3),
    }
    write_manifest(out, manifest)
    return manifest


def _parser() -> argparse.ArgumentParser:
    d = BagConversionConfig()
    p = argparse.ArgumentParser(prog="scene-decider dataset-from-bag", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", help="rosbag2 bag directories (bag_record / ros2 bag record output)")
    p.add_argument("--out", required=True, help="dataset directory to write (absent or empty)")
    p.add_argument("--decision-period", type=float, default=d.decision_period, help="[s] time between decisions")
    p.add_argument("--sync-policy", default=d.sync_policy, choices=("exact", "latest_map"),
                   help="how the four topics form a scene (as the nodes' sync_policy)")
    p.add_argument("--sync-tolerance", type=float, default=d.sync_tolerance, help="[s] stamp tolerance")
    p.add_argument("--map-max-age", type=float, default=d.map_max_age, help="[s] latest_map: oldest map message")
    p.add_argument("--action-source", default=d.action_source, choices=ACTION_SOURCES,
                   help="recorded command, the ego's lane change, or auto (command where recorded)")
    p.add_argument("--command-topic", default="", help=f"LaneChangeCommand topic (default: the bag's only one, "
                                                       f"or {DEFAULT_COMMAND_TOPIC})")
    p.add_argument("--topic", action="append", type=topic_override, default=[], metavar="ROLE=TOPIC",
                   help="input topic of a role (vehicles, lanes, signs, ego) when the bag has several of its type")
    p.add_argument("--bag-end", default=d.bag_end, choices=BAG_ENDS, help="what the end of a bag is")
    p.add_argument("--max-gap", type=float, default=d.max_gap, help="[s] a longer gap starts a new episode")
    p.add_argument("--frame-id", default="", help="required road frame of every message (empty: any)")
    p.add_argument("--without-signs", action="store_true",
                   help="the bags have no TrafficSignArray topic: every scene has no signs (the features read none; "
                        "the lanes carry the map)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    ns = _parser().parse_args(argv)
    try:
        config = BagConversionConfig(decision_period=ns.decision_period, sync_policy=ns.sync_policy,
                                     sync_tolerance=ns.sync_tolerance, map_max_age=ns.map_max_age,
                                     action_source=ns.action_source, command_topic=ns.command_topic,
                                     topics=tuple(ns.topic), bag_end=ns.bag_end, max_gap=ns.max_gap,
                                     frame_id=ns.frame_id, without_signs=ns.without_signs)
        manifest = convert_bags(ns.bags, ns.out, config, progress=not ns.quiet)
    except (BagError, ValueError) as exc:
        print(f"scene-decider dataset-from-bag: error: {exc}", file=sys.stderr)
        return 2
    t = manifest["totals"]
    print(f"wrote {ns.out}: {t['transitions']} transitions, {t['episodes']} episodes, actions keep/left/right "
          f"{t['actions']} ({manifest['wall_s']} s)")
    return 0
