"""A seeded fuzzer against the real ``decider`` and ``safety_gate`` processes over DDS (used by
test/test_nodes_fuzz.py with a few hundred rounds and by bench/fuzz_nodes.py with thousands).

Each round publishes one input set, valid or malformed (malformed: NaN/inf/huge/
negative values in every field, empty lists, no lanes, 10,000 objects, duplicate ids, unknown enums,
wrong frames, far-past/future/reordered/duplicated stamps, a topic missing for seconds, bursts of 200
sets), or a malformed proposal sent straight to the gate, and then a valid *probe* scene with a free
left lane. The decider runs a policy that always proposes LEFT, so the gate approves every probe
unless it is broken. Half the rounds are malformed, so a third of all
sets (bursts aside) is. Checked per round: the probe is answered with an approved LEFT (a new probe every
0.15 s until one is; the time it takes is recorded against the ``RECOVERY`` goal of 1 s); no command for a
malformed set or proposal is an approved change; the decider
answers malformed sets with KEEP. At the end: both processes alive, one command for the last scene and the gate's /diagnostics
when inputs stop, memory growth of each process.
"""
from __future__ import annotations

import dataclasses
import math
import random
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from scene_decider_msgs.msg import LaneChangeCommand as Cmd
from scene_decider_msgs.msg import Lane as LaneMsg
from scene_decider_msgs.msg import TrafficSign as SignMsg
from scene_decider_msgs.msg import Vehicle as VehicleMsg

from node_harness import RosPeer, car, simple_scene
from scene_decider.nodes import common
from scene_decider.nodes.convert import command_msg, scene_to_messages, seconds_to_stamp, stamp_to_ns

RECOVERY = 1.0  # [s] goal: a valid scene after any malformed input is decided normally within this
GIVE_UP = 10.0  # [s] a probe not decided normally within this is a failure (a loaded machine may miss the goal)
NON_FINITE = (math.nan, math.inf, -math.inf)
HUGE = (1e300, -1e300, 1.7976931348623157e308)
NEGATIVE = (-5.0, -0.2)
#: field -> values that make it invalid (positions may be negative, x/y and sign values any finite number)
VEHICLE_BAD = {"s": NON_FINITE + HUGE, "speed": NON_FINITE + HUGE + NEGATIVE, "length": NON_FINITE + HUGE + NEGATIVE,
               "width": NON_FINITE + HUGE + NEGATIVE, "lateral_velocity": NON_FINITE + HUGE,
               "x": NON_FINITE, "y": NON_FINITE}
EGO_BAD = {"s": NON_FINITE + HUGE, "speed": NON_FINITE + HUGE + NEGATIVE,
           "desired_speed": NON_FINITE + HUGE + NEGATIVE, "length": NON_FINITE + HUGE + NEGATIVE,
           "width": NON_FINITE + HUGE + NEGATIVE}
LANE_BAD = {"distance_to_start": NON_FINITE + HUGE + NEGATIVE, "distance_to_end": NON_FINITE + HUGE + NEGATIVE,
            "speed_limit": NON_FINITE + HUGE + NEGATIVE}
SIGN_BAD = {"s": NON_FINITE + HUGE, "distance": NON_FINITE + HUGE + NEGATIVE, "value": NON_FINITE}


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def base_scene(now: float):
    """A valid scene with traffic, the left lane free of anything the RSS check could object to."""
    return simple_scene(now, vehicles=(car("a", 160.0, 0), car("b", 40.0, 0, speed=6.0), car("c", 130.0, 1)))


def field_mutation(rng: random.Random):
    """One NaN/inf/huge/negative/unknown value in one field of one message (the set is then invalid)."""
    topic = rng.choice(("vehicles", "ego", "lanes", "signs", "enum"))

    def pick(table: dict) -> tuple[str, float]:
        name = rng.choice(sorted(table))
        return name, rng.choice(table[name])

    def mutate(m):
        if topic == "vehicles":
            v = m["vehicles"].vehicles[rng.randrange(len(m["vehicles"].vehicles))]
            name, value = pick(VEHICLE_BAD)
            v.has_xy = v.has_xy or name in ("x", "y")
            setattr(v, name, value)
        elif topic == "ego":
            setattr(m["ego"], *pick(EGO_BAD))
        elif topic == "lanes":
            lane = m["lanes"].lanes[rng.randrange(len(m["lanes"].lanes))]
            lane.end_known = True
            setattr(lane, *pick(LANE_BAD))
        elif topic == "signs":
            m["signs"].signs = [SignMsg(id="s0", kind=1, s=150.0, lane_index=2, distance=10.0)]
            setattr(m["signs"].signs[0], *pick(SIGN_BAD))
        else:
            which = rng.randrange(5)
            if which == 0:
                m["vehicles"].vehicles[0].vehicle_class = 42
            elif which == 1:
                m["signs"].signs = [SignMsg(id="s0", kind=9, s=150.0, lane_index=2)]
            elif which == 2:
                m["vehicles"].vehicles[0].lane_change_direction = 5
            elif which == 3:
                m["ego"].lane_change_direction = -3
            else:
                m["vehicles"].perception_range = math.nan
    return f"field {topic}", mutate


def structure_mutation(rng: random.Random):
    kind = rng.randrange(7)
    if kind == 0:
        def mutate(m):
            m["vehicles"].vehicles, m["lanes"].lanes, m["signs"].signs = [], [], []
        return "empty lists", mutate
    if kind == 1:
        def mutate(m):
            m["lanes"].lanes = []
        return "0 lanes", mutate
    if kind == 2:
        def mutate(m):
            m["vehicles"].vehicles = [VehicleMsg(id=f"x{i}", vehicle_class=1, s=float(i % 500), lane_index=i % 3,
                                                 speed=5.0, length=4.0, width=1.8) for i in range(10_000)]
        return "10,000 objects", mutate
    if kind == 3:
        def mutate(m):
            m["vehicles"].vehicles = list(m["vehicles"].vehicles) + [m["vehicles"].vehicles[0]]
        return "duplicate vehicle ids", mutate
    if kind == 4:
        def mutate(m):
            m["lanes"].lanes = list(m["lanes"].lanes) + [LaneMsg(index=2, passable=False, speed_limit=13.0)]
        return "duplicate lane index", mutate
    if kind == 5:
        def mutate(m):
            for t in rng.sample(("vehicles", "lanes", "signs", "ego"), rng.randint(1, 4)):
                m[t].header.frame_id = rng.choice(("map", "", "odom"))
        return "wrong frame", mutate

    def mutate(m):
        m["vehicles"].vehicles[0].lane_index = -1
    return "negative lane index", mutate


class Fuzzer:
    """Drives the rounds; ``t`` is a RosPeer listening on the proposal and command topics."""

    def __init__(self, t: RosPeer, proposals: list, commands: list, proposal_topic: str, seed: int,
                 procs: tuple = ()) -> None:
        self.t, self.proposals, self.commands, self.procs = t, proposals, commands, procs
        self.rng = random.Random(seed)
        self.inject = t.node.create_publisher(Cmd, proposal_topic, common.command_qos(0.1))
        self.bad_stamps: dict[int, str] = {}  # ns stamps of malformed sets and proposals -> what was wrong
        self.sets = self.malformed = self.bad_proposals = self.malformed_sets = self.burst_sets = 0
        self.failures: list[str] = []
        self.recovery: list[float] = []  # [s] per probe until a valid scene was decided normally
        self.slow: list[str] = []  # probes that took longer than RECOVERY
        self.kinds: dict[str, int] = {}
        self.last_valid_ns: int | None = None
        self._current = ""

    # -------------------------------------------------------------- publishing
    def _publish(self, scene, mutate=None, stamp_ns: int | None = None, skip: tuple[str, ...] = ()) -> int:
        msgs = scene_to_messages(scene)._asdict()
        if mutate is not None:
            mutate(msgs)
        if stamp_ns is not None:
            for m in msgs.values():
                m.header.stamp = seconds_to_stamp(stamp_ns / 1e9) if stamp_ns >= 0 else m.header.stamp
        for topic in ("vehicles", "lanes", "signs", "ego"):
            if topic not in skip:
                self.t.inputs[topic].publish(msgs[topic])
        self.sets += 1
        return stamp_to_ns(msgs["vehicles"].header.stamp)

    def _bad(self, stamp_ns: int, what: str = "") -> None:
        self.bad_stamps[stamp_ns] = what or self._current
        if not what.startswith("proposal"):
            self.malformed_sets += 1

    def _note(self, kind: str) -> None:
        self.kinds[kind] = self.kinds.get(kind, 0) + 1

    def probe(self, after: str) -> None:
        """Valid scenes (a new one every 0.15 s): one must be an approved LEFT within RECOVERY seconds."""
        t0 = time.monotonic()
        deadline = t0 + GIVE_UP
        last = "nothing"
        while time.monotonic() < deadline:
            seen = len(self.commands)  # the answer comes after the publication: scan only what is new
            stamp_ns = self._publish(base_scene(self.t.now()))
            self.last_valid_ns = stamp_ns
            resend = min(deadline, time.monotonic() + 0.15)
            answer = None
            while answer is None and time.monotonic() < resend:
                self.t.executor.spin_once(timeout_sec=0.005)
                new = self.commands[seen:]
                seen += len(new)
                answer = next((c for c in new if stamp_to_ns(c.header.stamp) == stamp_ns), None)
            if answer is None:
                continue
            if answer.approved and answer.action == Cmd.LEFT and answer.reason == Cmd.REASON_NONE:
                took = time.monotonic() - t0
                self.recovery.append(took)
                if took > RECOVERY:
                    self.slow.append(f"{took:.2f} s after {after}")
                return
            last = f"reason {answer.reason} {answer.reason_text!r}"
        self.failures.append(f"no valid scene decided normally within {GIVE_UP} s after {after} (last: {last})")

    # -------------------------------------------------------------- rounds
    def round(self) -> None:
        r = self.rng.random()
        if r < 0.5:  # half the rounds add one malformed input to their valid probe: a third of all sets
            self._note("valid")
            self.probe("a valid scene")
            return
        self.malformed += 1
        roll = self.rng.random()
        self._current = f"round {self.malformed}"
        now = self.t.now()
        if roll < 0.40:
            kind, mutate = field_mutation(self.rng)
            self._bad(self._publish(base_scene(now), mutate), kind)
        elif roll < 0.60:
            kind, mutate = structure_mutation(self.rng)
            self._bad(self._publish(base_scene(now), mutate), kind)
        elif roll < 0.75:
            kind = self._stamp_round(now)
        elif roll < 0.80:
            kind = "topic missing for 2 s"
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                self._bad(self._publish(base_scene(self.t.now()), skip=(self.rng.choice(
                    ("vehicles", "lanes", "signs", "ego")),)), kind)
                self.t.spin(0.1)
        elif roll < 0.83:
            kind = "burst of 200"
            for _ in range(200):
                self._publish(base_scene(self.t.now()))
            self.burst_sets += 200
            self.t.spin(0.05)
        else:
            kind = self._bad_proposal()
        self._note(kind)
        self.t.spin(0.02)
        self.probe(kind)

    def _stamp_round(self, now: float) -> str:
        which = self.rng.randrange(5)
        if which == 0:
            stamp = now + self.rng.choice((1.0, 3600.0, 1e6))
            self._bad(self._publish(base_scene(stamp)), "future stamp")
            return "future stamp"
        if which == 1:
            self._bad(self._publish(base_scene(now - self.rng.choice((2.0, 3600.0, 1e6)))), "far-past stamp")
            return "far-past stamp"
        if which == 2 and self.last_valid_ns is not None:
            older = (self.last_valid_ns - 50_000_000) / 1e9
            self._bad(self._publish(base_scene(older)), "reordered stamp")
            return "reordered stamp"
        if which == 3 and self.last_valid_ns is not None:
            self._publish(base_scene(self.last_valid_ns / 1e9))  # same stamp again: its answer stands
            return "duplicated stamp"

        def mutate(m):
            for msg in m.values():
                msg.header.stamp.nanosec = 1_500_000_000
        self._bad(self._publish(base_scene(now), mutate), "nanosec")
        return "nanosec >= 1e9"

    def _bad_proposal(self) -> str:
        """A malformed proposal straight to the gate, for a stamp just after the newest scene."""
        if self.last_valid_ns is None:
            return "no proposal yet"
        stamp_ns = self.last_valid_ns + self.rng.randint(1, 5_000_000)
        choice = self.rng.randrange(8)
        fields = dict(q_values=[0.0, 1.0, 0.0], confidence=0.6)
        action = Cmd.LEFT
        reason = Cmd.REASON_NONE
        if choice == 0:
            fields["q_values"] = [math.nan, 1.0, 0.0]
        elif choice == 1:
            fields["q_values"] = [1.0] * self.rng.choice((1, 7))
        elif choice == 2:
            fields["confidence"] = self.rng.choice((5.0, -1.0, math.nan))
        elif choice == 3:
            action, reason = self.rng.choice((Cmd.LEFT, Cmd.RIGHT)), Cmd.REASON_DECIDER_FALLBACK
        elif choice == 4:
            action = self.rng.choice((3, 7, 255))
        elif choice == 5:
            stamp_ns = self.last_valid_ns + int(self.rng.choice((2.0, 60.0)) * 1e9)  # seconds into the future
        elif choice == 6:
            fields["q_values"] = [math.inf, 0.0, 0.0]
        msg = command_msg(0, seconds_to_stamp(stamp_ns / 1e9), "/fuzz", reason=reason, **fields)
        msg.action = action
        if choice == 7:
            msg.header.stamp.nanosec += 1_000_000_000  # an unusable stamp: nanosec >= 1e9
        self.inject.publish(msg)
        self._bad(stamp_to_ns(msg.header.stamp), f"proposal {choice}")
        self.bad_proposals += 1
        self.t.spin(0.08)  # past proposal_wait, so a deferred one is answered before the probe
        return "malformed proposal"

    # -------------------------------------------------------------- checks
    def approved_for_malformed(self) -> list[str]:
        return [f"{self.bad_stamps.get(stamp_to_ns(c.header.stamp))}: {c.reason_text}" for c in self.commands
                if c.approved and c.action != Cmd.KEEP and stamp_to_ns(c.header.stamp) in self.bad_stamps]

    def decider_changes_for_malformed(self) -> list[str]:
        return [f"{self.bad_stamps.get(stamp_to_ns(p.header.stamp))}" for p in self.proposals
                if p.source != "/fuzz" and p.action != Cmd.KEEP and stamp_to_ns(p.header.stamp) in self.bad_stamps]


def silence_reported_delay(t: RosPeer, commands: list, input_timeout: float) -> float:
    """Stop all input after one last scene: it gets exactly one command (its answer; no second, contradicting
    KEEP for its stamp when the silence is noticed), and the gate reports the silence on /diagnostics.
    Returns [s] of wall time from the last input to the receipt of that WARN.

    The WARN counted is the first after an OK of the gate that follows the last scene (a WARN of an earlier
    silence can still be in flight when the scene goes out). Measured from just before the last input is
    published: the gate cannot have received it earlier, so the delay is a lower bound of the gate's own."""
    t.spin(min(0.2, input_timeout / 2))  # let the last answers drain (shorter than input_timeout: no silence)
    scene = base_scene(t.now())
    stamp = stamp_to_ns(seconds_to_stamp(scene.stamp))
    n, d = len(commands), len(t.diagnostics)
    t_last = time.monotonic()
    t.publish_scene(scene)

    def gate_status(level: bytes, start: int) -> int | None:
        return next((i for i in range(start, len(t.diagnostics)) if t.diagnostics[i].level == level
                     and t.diagnostics[i].name.startswith("/safety_gate")), None)

    t.wait_for("the gate's OK after the last scene", lambda: gate_status(DiagnosticStatus.OK, d) is not None, 10.0)
    ok = gate_status(DiagnosticStatus.OK, d)
    t.wait_for("the gate's /diagnostics on the silence",
               lambda: any("no complete input set" in s.message for s in t.diagnostics[ok:]), 10.0)
    delay = time.monotonic() - t_last
    t.spin(input_timeout)
    for_last = [c for c in commands[n:] if stamp_to_ns(c.header.stamp) == stamp]
    assert len(for_last) == 1, [(c.action, c.reason, c.reason_text) for c in for_last]
    assert not any("own input timeout" in c.reason_text for c in commands[n:])
    return delay


__all__ = ["Fuzzer", "RECOVERY", "base_scene", "dataclasses", "silence_reported_delay", "rss_kb"]
