"""Property test of the gate's supervision (GateSupervisor) over random interleavings of input sets (valid,
invalid, reordered, restarts), proposals (for the newest / a pending / an older set, within sync_tolerance,
between two sets, from the future, repeated, from before a restart; KEEP, changes, decider fallbacks),
ticks with and without simulation time and liveliness events, for several timing configurations and a smaller answered-stamp memory.

Written by an independent reviewer of the one-command-per-set change (2026-12-15), with its own oracle:
(a) no input set's stamp gets two commands (the KEEPs that answer no set included); (b) every set gets a
command within watchdog_timeout + one tick; (c) no approved change for a stamp no set of the current time
line had; (d) every approved change is approved by the pure check ``gate_decision`` on the newest scene,
and changes are at least min_time_between_changes apart. Two documented exceptions are left out
(docs/ros.md, "Watchdog"): a set superseded by a newer one before its answer is answered by the newer
set's command (b), and a decider fallback for a stamp no set had yet does not use up that stamp (a).
It found three defects of the change (a LEFT approved after the dead-decider KEEP for its set with
liveliness_grace < proposal_wait; clock-stamped KEEPs reusing a set's stamp under simulation time; a
flood of unmatched proposals evicting an answered set from memory), fixed with it.
"""
from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scene_decider.safety.rss import LongitudinalDynamics, Proposal, Reason, RssParams, gate_decision
from scene_decider.safety.supervisor import NS, GateConfig, GateSupervisor, ProposalIn
from scene_decider.scene import Action, EgoState, Lane, Scene, Vehicle, VehicleClass

SUMO = LongitudinalDynamics(accel_max=2.6, brake_min=4.5, brake_max=4.5, response_time=0.5)
PARAMS = RssParams(ego=SUMO, other=SUMO, min_time_between_changes=2.0)
MS = 1_000_000
EXAMPLES = int(os.environ.get("GATE_SUPERVISOR_EXAMPLES", "300"))  # per configuration


class FakeClock:
    def __init__(self) -> None:
        self.now = 100 * NS
        self.mono = 5 * NS

    def now_ns(self) -> int:
        return self.now

    def monotonic_ns(self) -> int:
        return self.mono


def scene(stamp_ns: int, kind: int) -> Scene:
    ego = EgoState(s=500.0, lane_index=1, speed=10.0, desired_speed=12.0,
                   lane_change_in_progress=(kind == 2))
    veh = ()
    if kind == 1:  # vehicles beside the ego on both sides: every change unsafe
        veh = (Vehicle("a", VehicleClass.CAR, 500.0, 0, 10.0, 4.5), Vehicle("b", VehicleClass.CAR, 500.0, 2, 10.0, 4.5))
    return Scene(stamp=stamp_ns / NS, ego=ego, vehicles=veh, lanes=tuple(Lane(i, True) for i in range(3)))


_set = st.tuples(st.just("set"), st.sampled_from(["valid", "valid", "valid", "invalid", "reordered", "restart",
                                                "match_future"]),
              st.integers(0, 2), st.integers(1, 120))
_prop = st.tuples(st.just("prop"), st.sampled_from(["newest", "newest", "pending", "older", "within", "between",
                                                 "future", "repeat", "old_epoch"]),
              st.sampled_from([0, 1, 2]), st.sampled_from(["normal", "normal", "normal", "fallback"]))
_wait = st.tuples(st.just("wait"), st.integers(1, 40), st.booleans(), st.sampled_from([1, 5, 10]))
_live = st.tuples(st.just("live"), st.integers(0, 1))
op = st.one_of(_set, _prop, _prop, _wait, _live)


class Violation(AssertionError):
    pass


def run(ops, CFG, final_wait=True):  # noqa: N803 (the config under test)
    clock = FakeClock()
    sup = GateSupervisor(PARAMS, CFG, clock)
    epoch = 0
    sets = {}  # (epoch, stamp) -> dict(arrival mono, kind)
    order = []  # received non-reordered set stamps of the epoch, in order
    old_stamps = []
    newest = None  # (stamp, scene or None)
    cmds = []  # (epoch, stamp, action, approved, reason, mono, clock_stamped, text)
    proposals = []
    future_props = []
    swallowed = set()
    last_change = None  # oracle's last approved change time (ns)
    violations = []

    def record(out, op_desc):
        nonlocal last_change
        for c in out:
            # KEEPs that answer no set: the input timeout's and a liveliness loss's with nothing pending
            clock_stamped = c.proposal is None and ("own input timeout" in c.result.text
                                                    or c.result.text.startswith("decider liveliness lost ("))
            cmds.append((epoch, c.stamp_ns, int(c.action), c.result.approved, c.result.reason, clock.mono,
                         clock_stamped, c.result.text, c.proposal))
            if c.result.approved and c.action != Action.KEEP:
                # (c) the stamp of an approved change is a received set's stamp (this time line)
                if (epoch, c.stamp_ns) not in sets:
                    violations.append(("c", f"approved {c.action} for stamp {c.stamp_ns} no set had", op_desc))
                # (d) the pure check approves it on the newest scene
                if newest is None or newest[1] is None:
                    violations.append(("d", f"approved with newest={newest and newest[0]} invalid/none", op_desc))
                else:
                    p = c.proposal
                    r = gate_decision(newest[1], Proposal(action=p.action, stamp=p.stamp_ns / NS,
                                                          q_values=tuple(p.q_values), confidence=p.confidence,
                                                          fallback=p.reason == int(Reason.DECIDER_FALLBACK)),
                                      clock.now / NS, PARAMS)
                    if not r.approved:
                        violations.append(("d", f"pure check rejects: {r.reason.name} {r.text}", op_desc))
                if last_change is not None and clock.now - last_change < PARAMS.min_time_between_changes * NS:
                    violations.append(("d", f"second change {(clock.now - last_change) / NS} s after the last",
                                       op_desc))
                last_change = clock.now

    last_stamp = None
    ops = [("set", "valid", 0, 1)] + list(ops)
    for i, o in enumerate(ops):
        desc = (i, o)
        kind = o[0]
        pend_before = set(sup.pending)
        ep_before = epoch
        if kind == "set":
            _, sk, scene_kind, dt_ms = o
            last = last_stamp
            if sk == "reordered":
                if last is None:
                    continue
                stamp = last - dt_ms * MS if dt_ms % 3 else last
                record(sup.on_input_set(stamp, scene(stamp, scene_kind), reordered=True, previous_ns=last), desc)
                continue
            if sk == "restart":
                clock.now -= 5 * NS
                stamp = clock.now
                for s in sup.pending:
                    swallowed.add((epoch, s))  # dropped by the restart (documented)
                epoch += 1
                old_stamps += order
                order, newest = [], None
                if last_change is not None:
                    last_change = clock.now
                last_stamp = stamp
                record(sup.on_input_set(stamp, scene(stamp, scene_kind), reordered=True,
                                        previous_ns=last, restarted=True), desc)
                continue
            stamp = max(clock.now, (last or 0) + MS)
            if sk == "match_future":
                cands = [s for s in future_props if last is None or s > last]
                if cands:
                    stamp = min(cands)
            last_stamp = stamp
            sets[(epoch, stamp)] = dict(mono=clock.mono, kind=sk)
            order.append(stamp)
            if sk == "invalid":
                newest = (stamp, None)
                record(sup.on_input_set(stamp, None, "bad"), desc)
            else:
                sc = scene(stamp, scene_kind)
                newest = (stamp, sc)
                record(sup.on_input_set(stamp, sc), desc)
        elif kind == "prop":
            _, target, action, flavor = o
            n = order[-1] if order else None
            if target == "newest":
                stamp = n
            elif target == "pending":
                stamp = next(iter(sup.pending), None)
            elif target == "older":
                stamp = order[-2] if len(order) > 1 else None
            elif target == "within":
                stamp = None if n is None else n + 3 * MS
            elif target == "between":
                stamp = None if len(order) < 2 else (order[-2] + order[-1]) // 2
            elif target == "future":
                stamp = clock.now + (len(ops) % 7 + 1) * 11 * MS
                future_props.append(stamp)
            elif target == "repeat":
                stamp = proposals[-1] if proposals else None
            else:
                stamp = old_stamps[-1] if old_stamps else None
            if stamp is None:
                continue
            fb = flavor == "fallback"
            if fb:
                action = 0
            proposals.append(stamp)
            p = ProposalIn(stamp_ns=stamp, action=action, q_values=(0.0, 1.0, 0.0), confidence=0.5,
                           reason=int(Reason.DECIDER_FALLBACK) if fb else 0)
            before = set(sup.pending)
            record(sup.on_proposal(p), desc)
            gone = before - set(sup.pending)
            for s in gone:
                if s != stamp and not any(c[1] == s and c[0] == epoch for c in cmds):
                    swallowed.add((epoch, s))
        elif kind == "wait":
            _, n, sim, step = o
            for _ in range(n):
                clock.mono += step * MS
                if sim:
                    clock.now += step * MS
                before = set(sup.pending)
                record(sup.tick(), desc)
                for s in before - set(sup.pending):
                    if not any(c[1] == s and c[0] == epoch for c in cmds):
                        swallowed.add((epoch, s))
        else:
            record(sup.on_liveliness(o[1]), desc)
        if epoch == ep_before:
            for s_ in pend_before - set(sup.pending):
                if not any(c[1] == s_ and c[0] == epoch for c in cmds):
                    swallowed.add((epoch, s_))
        if violations:
            break
    if final_wait and not violations:
        for _ in range(60):
            clock.mono += 10 * MS
            clock.now += 10 * MS
            record(sup.tick(), ("final", None))
    # (a) at most one command per set stamp
    by_stamp = {}
    for c in cmds:
        by_stamp.setdefault((c[0], c[1]), []).append(c)
    for key in sets:
        cs = by_stamp.get(key, [])  # the KEEPs that answer no set included
        # documented exception: a decider fallback for a stamp no set had yet does not use it up
        cs = [c for c in cs if c[8] is None or c[8].reason != int(Reason.DECIDER_FALLBACK) or c is cs[-1]]
        if len(cs) > 1:
            violations.append(("a", f"set {key} got {len(cs)} commands: " + "; ".join(
                f"{Action(c[2]).name} approved={c[3]} {c[4].name} '{c[7][:70]}'" for c in cs), None))
    # (b) every set gets a command within watchdog_timeout + a tick (10 ms; ticks of <= 10 ms here)
    for key, info in sets.items():
        if key in swallowed:  # documented: answered by a newer set's command (or dropped by a restart)
            continue
        cs = by_stamp.get(key, [])
        horizon = clock.mono
        if not cs:
            if horizon - info["mono"] > (CFG.watchdog_timeout + 0.011) * NS:
                violations.append(("b", f"set {key} ({info['kind']}) got no command "
                                        f"(swallowed={key in swallowed})", None))
        elif cs[0][5] - info["mono"] > (CFG.watchdog_timeout + 0.011) * NS and cs[0][5] >= info["mono"]:
            violations.append(("b", f"set {key} first command after {(cs[0][5] - info['mono']) / NS} s", None))
    return violations


CONFIGS = {
    "defaults": GateConfig(),
    "grace 0, wait 0.1": GateConfig(liveliness_grace=0.0, proposal_wait=0.1),
    "grace 0, wait 0": GateConfig(liveliness_grace=0.0, proposal_wait=0.0),
    # not a tiny answered_memory: "no stamp twice" holds while a stamp is among the last answered_memory (256)
    # remembered ones (a set that takes the stamp of a proposal evicted since gets its own command;
    # test_supervisor.py's flood test covers what the memory must never forget)
    "memory 40": GateConfig(answered_memory=40),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_gate_supervisor_contract(name):
    cfg = CONFIGS[name]

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(op, min_size=1, max_size=40))
    def check(ops):
        v = run(ops, cfg)
        if v:
            raise Violation(repr(v[:3]))

    check()
