"""Every transition of the gate's and the decider's supervision, with a fake clock (no ROS, no DDS)."""
from __future__ import annotations

import dataclasses

import pytest

from scene_decider.safety.decider_supervisor import DeciderConfig, DeciderSupervisor
from scene_decider.safety.rss import LongitudinalDynamics, Reason, RssParams
from scene_decider.safety.supervisor import NS, GateConfig, GateSupervisor, ProposalIn, stamp_problem
from scene_decider.scene import Action, EgoState, Lane, Scene, Vehicle

SUMO = LongitudinalDynamics(accel_max=2.6, brake_min=4.5, brake_max=4.5, response_time=0.5)
PARAMS = RssParams(ego=SUMO, other=SUMO, min_time_between_changes=2.0)
MS = 1_000_000


class FakeClock:
    def __init__(self, now_s: float = 100.0) -> None:
        self.now = round(now_s * NS)
        self.mono = 5 * NS

    def now_ns(self) -> int:
        return self.now

    def monotonic_ns(self) -> int:
        return self.mono

    def advance(self, seconds: float, *, sim: bool = True) -> None:
        """Wall time passes; with ``sim`` the ROS clock moves with it."""
        self.mono += round(seconds * NS)
        if sim:
            self.now += round(seconds * NS)


def scene_at(stamp_ns: int, *vehicles: Vehicle) -> Scene:
    return Scene(stamp=stamp_ns / NS, ego=EgoState(s=500.0, lane_index=1, speed=10.0, desired_speed=12.0),
                 vehicles=vehicles, lanes=tuple(Lane(i, True) for i in range(3)))


def prop(stamp_ns: int, action: int = Action.LEFT, **kw) -> ProposalIn:
    return ProposalIn(stamp_ns=stamp_ns, action=int(action), q_values=(0.0, 1.0, 0.0), confidence=0.5, **kw)


@pytest.fixture
def gate():
    clock = FakeClock()
    return GateSupervisor(PARAMS, GateConfig(), clock), clock


def only(cmds):
    assert len(cmds) == 1, cmds
    return cmds[0]


def test_proposal_for_pending_object_lists_is_checked_and_answers_them(gate):
    sup, clock = gate
    assert sup.on_input_set(clock.now, scene_at(clock.now)) == []
    assert clock.now in sup.pending
    clock.advance(0.01)
    c = only(sup.on_proposal(prop(clock.now - 10 * MS)))
    assert (c.action, c.result.approved, c.result.reason) == (Action.LEFT, True, Reason.NONE)
    assert not sup.pending and sup.answered(c.stamp_ns)
    assert sup.on_proposal(prop(c.stamp_ns)) == []
    assert sup.counts["late_proposals"] == 1 and sup.counts["approved_changes"] == 1


def test_unanswered_object_lists_get_a_watchdog_keep_after_watchdog_timeout(gate):
    sup, clock = gate
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))
    clock.advance(0.19)
    assert sup.tick() == []
    clock.advance(0.02)
    c = only(sup.tick())
    assert (c.action, c.stamp_ns, c.result.reason) == (Action.KEEP, stamp, Reason.WATCHDOG)
    assert sup.on_proposal(prop(stamp)) == []  # the real proposal is late now
    clock.advance(0.5)
    assert sup.tick() == []  # that KEEP stands for the silence after it too


def test_no_input_keep_before_any_input_then_one_command_per_input_set(gate):
    sup, clock = gate
    assert sup.tick() == []
    clock.advance(3.01)  # input_timeout
    c = only(sup.tick())  # nothing ever arrived: one KEEP, stamped now
    assert (c.action, c.stamp_ns, c.result.reason) == (Action.KEEP, clock.now, Reason.WATCHDOG)
    assert "own input timeout" in c.result.text
    clock.advance(5.0)
    assert sup.tick() == []  # once per silence
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))
    assert only(sup.on_proposal(prop(stamp))).result.approved  # an approved LEFT for this set
    clock.advance(0.21)
    assert sup.tick() == [] and sup.status()[0] == "OK"  # inputs every 2 s (the realtime loop) are no silence
    clock.advance(2.8)
    # the silence after an answered set gives no second command for its stamp (a KEEP 0.2 s after the LEFT
    # for the same scene contradicted it for a consumer acting on the newest command: outside review
    # 2026-12-15, every scene of the realtime closed loop got one); it is reported instead
    assert sup.tick() == []
    assert sup.status() == ("WARN", "no complete input set for 3.0 s")
    assert "no second command" in sup.last_event and sup.counts["input_silences"] == 2
    clock.advance(10.0)
    assert sup.tick() == [] and sup.counts["input_silences"] == 2  # once per silence
    sup.on_input_set(clock.now, scene_at(clock.now))
    clock.advance(0.21)
    c = only(sup.tick())  # a set without an answer still gets its own watchdog KEEP ...
    assert (c.stamp_ns, c.result.reason) == (clock.now - round(0.21 * NS), Reason.WATCHDOG)
    clock.advance(3.0)
    assert sup.tick() == [] and sup.counts["input_silences"] == 3  # ... and the silence after it is counted
    assert sup.counts["no_input_keeps"] == 1


def test_a_clock_stamped_keep_never_reuses_an_answered_stamp(gate):
    """Review of the change: with simulation time standing still, the liveliness KEEP (nothing pending) was
    stamped with the gate's clock, the stamp of the set whose LEFT it had just approved."""
    sup, clock = gate
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))
    assert only(sup.on_proposal(prop(stamp))).result.approved
    clock.advance(0.2, sim=False)  # sim time stands still: the gate's clock still reads the set's stamp
    assert sup.on_liveliness(0) == []
    clock.advance(0.06, sim=False)
    assert sup.tick() == [] and not sup.decider_alive  # the loss is confirmed, but no second command for the stamp
    assert "answered set" in sup.last_event and sup.status()[0] == "ERROR"


def test_a_deferred_change_is_dropped_once_its_set_has_a_command(gate):
    """Review of the change: with liveliness_grace < proposal_wait a LEFT deferred for a set was approved after the
    dead-decider path had answered the set with KEEP."""
    clock = FakeClock()
    sup = GateSupervisor(PARAMS, GateConfig(liveliness_grace=0.0, proposal_wait=0.1), clock)
    old = clock.now
    sup.on_input_set(old, scene_at(old))
    only(sup.on_proposal(prop(old, Action.KEEP)))
    clock.advance(0.1)
    new = clock.now
    assert sup.on_proposal(prop(new)) == [] and new in sup.deferred
    clock.advance(0.01)
    assert only(sup.on_liveliness(0)).result.reason == Reason.WATCHDOG  # decider dead at once (grace 0)
    c = only(sup.on_input_set(new, scene_at(new)))  # its set: KEEP at once
    assert (c.stamp_ns, c.action, c.result.reason) == (new, Action.KEEP, Reason.WATCHDOG)
    clock.advance(0.2)
    assert sup.tick() == [] and sup.counts["approved_changes"] == 0


def test_a_flood_of_unmatched_proposals_never_makes_the_gate_forget_an_answered_set(gate):
    clock = FakeClock()
    sup = GateSupervisor(PARAMS, GateConfig(answered_memory=3), clock)
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))
    assert only(sup.on_proposal(prop(stamp))).result.approved
    for k in range(10):  # changes stamped with no set's stamp: refused, remembered apart
        assert not only(sup.on_proposal(prop(stamp - (k + 1) * MS))).result.approved
    assert sup.on_proposal(prop(stamp)) == []  # still late
    clock.advance(3.01)
    assert sup.tick() == []  # and the silence gives no second command for it


def test_a_set_superseded_before_its_answer_is_answered_by_the_newer_one(gate):
    sup, clock = gate
    st1 = clock.now
    sup.on_input_set(st1, scene_at(st1))
    clock.advance(0.05)
    st2 = clock.now
    sup.on_input_set(st2, scene_at(st2))
    assert only(sup.on_proposal(prop(st2))).result.approved  # checked on the newest scene, answers st1 as well
    assert not sup.pending and sup.answered(st1)
    assert sup.on_proposal(prop(st1)) == [] and sup.counts["late_proposals"] == 1  # late, not "no input set"


def test_every_input_set_gets_exactly_one_command(gate):
    """Scenes at 1-5 Hz (gaps longer than watchdog_timeout), answered or not: one command per stamp."""
    sup, clock = gate
    commands = []
    for gap, answer in [(0.5, Action.LEFT), (0.25, None), (1.0, Action.KEEP), (0.3, Action.RIGHT), (2.0, None),
                        (0.2, Action.LEFT)]:
        stamp = clock.now
        commands += sup.on_input_set(stamp, scene_at(stamp))
        if answer is not None:
            commands += sup.on_proposal(prop(stamp, answer))
        for _ in range(round(gap / 0.01)):
            clock.advance(0.01)
            commands += sup.tick()
    stamps = [c.stamp_ns for c in commands]
    assert len(stamps) == len(set(stamps)) == 6, [(c.stamp_ns, c.action, c.result.reason) for c in commands]


def test_a_change_for_a_stamp_no_input_set_had_is_not_approved(gate):
    """Outside review 2026-12-15: a LEFT stamped between two sets was approved and the older set got no
    command at all; now the change is refused and each set gets its own answer."""
    sup, clock = gate
    st1 = clock.now
    sup.on_input_set(st1, scene_at(st1))
    clock.advance(0.04)
    st2 = clock.now
    sup.on_input_set(st2, scene_at(st2))
    c = only(sup.on_proposal(prop(st1 + 10 * MS)))
    assert (c.action, c.result.approved, c.result.reason) == (Action.KEEP, False, Reason.INVALID_INPUT)
    assert "answers no input set" in c.result.text and sup.counts["approved_changes"] == 0
    assert set(sup.pending) == {st1, st2}  # both still wait for their own answer
    assert only(sup.on_proposal(prop(st2))).result.approved  # the newest set's own proposal is checked as usual
    assert sup.on_proposal(prop(st1 + 10 * MS)) == []  # a repeat is late


def test_no_input_timeout_runs_on_wall_time_while_sim_time_stands_still(gate):
    sup, clock = gate
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))  # not answered: its watchdog KEEP comes on wall time
    clock.advance(0.25, sim=False)
    c = only(sup.tick())
    assert (c.stamp_ns, c.result.reason) == (stamp, Reason.WATCHDOG)
    sup.on_input_set(stamp + NS, scene_at(stamp + NS))
    only(sup.on_proposal(prop(stamp + NS, Action.KEEP)))
    clock.advance(3.01, sim=False)  # and the silence after an answered set is seen on wall time too
    assert sup.tick() == [] and sup.status()[0] == "WARN" and sup.counts["input_silences"] == 1


def test_proposal_ahead_of_its_object_lists_waits_for_them(gate):
    sup, clock = gate
    old = clock.now
    sup.on_input_set(old, scene_at(old))
    only(sup.on_proposal(prop(old, Action.KEEP)))
    clock.advance(0.1)
    new = clock.now
    assert sup.on_proposal(prop(new)) == [] and new in sup.deferred
    c = only(sup.on_input_set(new, scene_at(new)))  # released by its object lists
    assert (c.stamp_ns, c.result.approved) == (new, True) and not sup.pending
    # a deferred proposal whose object lists never come is checked after proposal_wait (here: stale input)
    clock.advance(0.6)
    later = clock.now
    assert sup.on_proposal(prop(later)) == []
    clock.advance(0.04)
    assert [c for c in sup.tick() if c.proposal] == []
    clock.advance(0.02)
    c = next(c for c in sup.tick() if c.proposal)
    assert (c.stamp_ns, c.result.reason) == (later, Reason.STALE_INPUT)


def test_reordered_sets_are_counted_and_not_answered(gate):
    sup, clock = gate
    assert sup.on_input_set(clock.now - NS, None, reordered=True, previous_ns=clock.now) == []
    assert sup.counts["reordered_inputs"] == 1 and not sup.pending


def test_invalid_newest_object_lists_reject_changes_but_keep_passes(gate):
    sup, clock = gate
    sup.on_input_set(clock.now, None, "vehicles[0].speed must be finite")
    c = only(sup.on_proposal(prop(clock.now)))
    assert (c.action, c.result.reason) == (Action.KEEP, Reason.INVALID_INPUT) and "speed" in c.result.text
    assert sup.status()[0] == "WARN"
    clock.advance(0.1)
    sup.on_input_set(clock.now, None, "bad")
    c = only(sup.on_proposal(prop(clock.now, Action.KEEP)))
    assert (c.result.approved, c.result.reason) == (True, Reason.NONE)
    clock.advance(0.1)  # a valid scene is decided normally right after
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.approved


def test_malformed_proposals_are_never_approved(gate):
    sup, clock = gate
    for bad in [dict(q_values=(float("nan"), 0.0, 0.0)), dict(q_values=(1.0,)), dict(confidence=5.0),
                dict(action=int(Action.RIGHT), reason=int(Reason.DECIDER_FALLBACK)), dict(action=7)]:
        clock.advance(0.1)
        sup.on_input_set(clock.now, scene_at(clock.now))
        fields = dict(stamp_ns=clock.now, action=int(Action.LEFT), q_values=(0.0, 1.0, 0.0), confidence=0.5)
        fields.update(bad)
        c = only(sup.on_proposal(ProposalIn(**fields)))
        assert (c.action, c.result.approved, c.result.reason) == (Action.KEEP, False, Reason.INVALID_INPUT), bad
    clock.advance(0.1)
    future = clock.now + 3 * NS
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert sup.on_proposal(prop(future)) == []  # deferred: no object lists for it
    clock.advance(0.06)
    c = next(c for c in sup.tick() if c.proposal)
    assert (c.action, c.result.reason) == (Action.KEEP, Reason.STALE_PROPOSAL)


def test_a_proposal_with_an_unusable_stamp_is_invalid(gate):
    sup, clock = gate
    sup.on_input_set(clock.now, scene_at(clock.now))
    c = only(sup.on_proposal(prop(clock.now, stamp_problem="stamp nanosec 1500000000 is not in [0, 1e9)")))
    assert (c.action, c.result.reason) == (Action.KEEP, Reason.INVALID_INPUT) and "nanosec" in c.result.text


def test_decider_fallback_is_passed_on_and_a_fallback_for_no_scene_uses_up_no_stamp(gate):
    sup, clock = gate
    stamp = clock.now
    sup.on_input_set(stamp, scene_at(stamp))
    c = only(sup.on_proposal(prop(stamp, Action.KEEP, reason=int(Reason.DECIDER_FALLBACK), reason_text="stale")))
    assert (c.result.approved, c.result.reason, c.result.text) == (True, Reason.DECIDER_FALLBACK, "stale")
    # a missing-input fallback stamped with a time no scene had: answered, but the stamp stays free
    ahead = stamp + 4 * NS
    clock.advance(4.0)
    only(sup.on_proposal(prop(ahead, Action.KEEP, reason=int(Reason.DECIDER_FALLBACK), reason_text="missing")))
    sup.on_input_set(ahead, scene_at(ahead))
    assert only(sup.on_proposal(prop(ahead))).result.approved  # the scene's real proposal is not "late"


def test_min_time_between_changes_and_a_clock_that_jumps_back(gate):
    sup, clock = gate
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.approved
    clock.advance(1.0)
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.reason == Reason.CHANGE_IN_PROGRESS
    clock.now -= 50 * NS  # replay restarted (or any backward jump): the wait restarts on the new clock
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.reason == Reason.CHANGE_IN_PROGRESS
    clock.advance(1.9)
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.reason == Reason.CHANGE_IN_PROGRESS
    clock.advance(0.2)
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.approved


def test_a_short_backward_jump_does_not_clear_the_time_between_changes(gate):
    """A clock stepping back 0.1 s right after an approval must not allow a second change 0.3 s later."""
    sup, clock = gate
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.approved
    clock.now -= 100 * MS
    sup.on_input_set(clock.now + 1, scene_at(clock.now + 1))
    assert only(sup.on_proposal(prop(clock.now + 1, Action.RIGHT))).result.reason == Reason.CHANGE_IN_PROGRESS
    clock.advance(0.3)
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now, Action.RIGHT))).result.reason == Reason.CHANGE_IN_PROGRESS


def test_an_old_lane_list_counts_in_the_lane_end_check(gate):
    """latest_map: the lane list is older than the vehicles; the ego has driven on since it said "ends in 70 m"."""
    sup, clock = gate
    ego = EgoState(s=500.0, lane_index=1, speed=13.0, desired_speed=14.0)
    need_now = 13.0 * 0.5 + 2.6 * 0.25 / 2 + (13.0 + 2.6 * 0.5) ** 2 / (2 * 4.5)  # RSS stopping distance, SUMO params
    scene = Scene(stamp=clock.now / NS, ego=ego, lanes=(Lane(0, True), Lane(1, True), Lane(2, True, 0.0, need_now + 1.0)))
    sup.on_input_set(clock.now, scene)
    assert only(sup.on_proposal(prop(clock.now))).result.approved  # a fresh map: 1 m to spare
    clock.advance(2.5)
    scene = dataclasses.replace(scene, stamp=clock.now / NS)
    sup.on_input_set(clock.now, scene, ages_ns={"vehicles": 0, "ego": 0, "lanes": 900 * MS, "signs": 900 * MS})
    res = only(sup.on_proposal(prop(clock.now))).result  # the same distance, measured 0.9 s ago: ~12 m less now
    assert (res.approved, res.reason) == (False, Reason.LANE_NOT_PASSABLE), res
    clock.advance(2.5)
    scene = dataclasses.replace(scene, stamp=clock.now / NS)
    sup.on_input_set(clock.now, scene, ages_ns={"vehicles": 0, "ego": 0, "lanes": -5 * MS, "signs": 0})
    assert only(sup.on_proposal(prop(clock.now))).result.approved  # stamped after the vehicles: counts as 0


def test_an_older_ego_state_counts_in_the_scenes_age(gate):
    """The ego message stamped 0.2 s before the vehicles: RSS must assume the scene is 0.2 s older."""
    sup, clock = gate
    from scene_decider.safety.rss import safe_longitudinal_distance

    need = safe_longitudinal_distance(10.0, 10.0, SUMO, SUMO, 0.0, 0.0)
    need_older = safe_longitudinal_distance(10.0, 10.0, SUMO, SUMO, 0.0, 0.2)
    assert need_older > need + 0.1
    gap = (need + need_older) / 2
    leader = Vehicle("l", 1, 500.0 + 4.5 + gap, 2, 10.0, 4.5)
    sup.on_input_set(clock.now, scene_at(clock.now, leader))
    assert only(sup.on_proposal(prop(clock.now))).result.approved
    clock.advance(2.5)
    sup.on_input_set(clock.now, scene_at(clock.now, leader), ages_ns={"vehicles": 0, "ego": 200 * MS, "lanes": 0})
    res = only(sup.on_proposal(prop(clock.now))).result
    assert (res.approved, res.reason) == (False, Reason.UNSAFE_LEADER), res


@pytest.mark.parametrize("base_s", [1.7e9, 9.0e11])
def test_large_stamps_lose_no_precision_in_the_age(base_s):
    """Unix-time (and larger) stamps: the age is computed in integer nanoseconds, so RSS sees the exact age."""
    from fractions import Fraction as F

    from scene_decider.safety.rss import safe_longitudinal_distance

    params = dataclasses.replace(PARAMS, perception_horizon=1e5)
    clock = FakeClock(base_s)
    sup = GateSupervisor(params, GateConfig(), clock)
    scene_ns = clock.now + 123_456_789
    age_ns = 437_777_777  # [ns] whose float difference of the two Unix-time stamps is off by ~1e-7 s
    clock.now = scene_ns + age_ns
    v = 40.0
    dyn = SUMO
    rho = F(dyn.response_time) + F(age_ns, NS)
    ve = F(v) + F(dyn.accel_max) * rho
    exact = F(v) * rho + F(dyn.accel_max) * rho * rho / 2 + ve * ve / (2 * F(dyn.brake_min))  # to a stopped leader
    assert abs(float(exact) - safe_longitudinal_distance(v, 0.0, dyn, dyn, 0.0, age_ns / NS)) < 1e-9
    ego = EgoState(s=0.0, lane_index=1, speed=v, desired_speed=v)
    for short_m, approved in ((-1e-5, True), (1e-5, False)):  # 10 um either side of the exact RSS distance
        gap = float(exact) - short_m
        leader = Vehicle("l", 1, 2.25 + gap + 2.25, 2, 0.0, 4.5)
        scene = Scene(stamp=scene_ns / NS, ego=dataclasses.replace(ego), vehicles=(leader,),
                      lanes=tuple(Lane(i, True, speed_limit=1.0) for i in range(3)))
        sup.last_change_ns = None
        sup.on_input_set(scene_ns, scene)
        res = only(sup.on_proposal(prop(scene_ns))).result
        assert res.approved is approved, (short_m, res)
        scene_ns += 1  # a new set each time (answered stamps are not answered again)


def test_liveliness_loss_counts_after_the_grace_and_blips_are_ignored(gate):
    sup, clock = gate
    assert sup.on_liveliness(1) == [] and sup.decider_alive
    assert sup.on_liveliness(0) == []  # suspect
    clock.advance(0.03)
    assert sup.tick() == []
    assert sup.on_liveliness(1) == []  # regained within the grace: a blip, no KEEP
    assert sup.counts["liveliness_blips"] == 1 and sup.counts["watchdog"] == 0
    sup.on_liveliness(0)
    clock.advance(0.03)
    sup.on_proposal(prop(clock.now, Action.KEEP))  # a proposal proves life as well
    clock.advance(0.05)
    assert [c for c in sup.tick() if "liveliness" in c.result.text] == []
    sup.on_liveliness(0)  # now really dead: KEEP stamped now, once the grace is over
    clock.advance(0.049)
    assert sup.tick() == []
    clock.advance(0.002)
    c = only(sup.tick())
    assert (c.action, c.stamp_ns, c.result.reason) == (Action.KEEP, clock.now, Reason.WATCHDOG)
    assert "liveliness" in c.result.text and sup.status()[0] == "ERROR"
    clock.advance(0.01)
    c = only(sup.on_input_set(clock.now, scene_at(clock.now)))  # new object lists: KEEP at once
    assert (c.stamp_ns, c.result.reason) == (clock.now, Reason.WATCHDOG)
    sup.on_liveliness(1)  # a new decider
    clock.advance(0.01)
    assert sup.on_input_set(clock.now, scene_at(clock.now)) == []


def test_a_lost_decider_answers_pending_object_lists(gate):
    sup, clock = gate
    sup.on_liveliness(1)
    a, b = clock.now, clock.now + 10 * MS
    sup.on_input_set(a, scene_at(a))
    sup.on_input_set(b, scene_at(b))
    sup.on_liveliness(0)
    clock.advance(0.06)
    assert sorted(c.stamp_ns for c in sup.tick()) == [a, b]


def test_grace_zero_confirms_at_once(gate):
    sup, clock = gate
    sup.config = dataclasses.replace(sup.config, liveliness_grace=0.0)
    sup.on_liveliness(1)
    assert only(sup.on_liveliness(0)).result.reason == Reason.WATCHDOG


def test_a_proposal_before_the_first_liveliness_event_means_alive():
    """Item 7: the first proposal can be processed before the 'alive' event; that is no loss."""
    clock = FakeClock()
    sup = GateSupervisor(PARAMS, GateConfig(), clock)
    sup.on_input_set(clock.now, scene_at(clock.now))
    only(sup.on_proposal(prop(clock.now, Action.KEEP)))
    clock.advance(0.1)
    assert sup.on_input_set(clock.now, scene_at(clock.now)) == []  # pending, not a watchdog KEEP
    assert sup.on_liveliness(1) == []


def test_stamp_screen_before_the_synchronizer():
    now = 100 * NS
    assert stamp_problem(100, 0, now, 50 * MS) is None
    assert stamp_problem(100, 40 * MS, now, 50 * MS) is None
    assert "future" in stamp_problem(3700, 0, now, 50 * MS)
    assert "nanosec" in stamp_problem(100, 1_500_000_000, now, 50 * MS)
    clock = FakeClock(100.0)
    sup = GateSupervisor(PARAMS, GateConfig(), clock)
    assert not sup.screen("vehicles", 3700, 0) and sup.counts["screened_inputs"] == 1
    assert sup.screen("vehicles", 100, 0)


# ----------------------------------------------------------------------------------------- decider

@pytest.fixture
def decider():
    clock = FakeClock()
    sup = DeciderSupervisor(DeciderConfig(max_input_age=0.5, input_timeout=3.0), clock)
    sup.activate()
    return sup, clock


def test_decider_decides_fresh_sets_and_falls_back_on_stale_future_reordered(decider):
    sup, clock = decider
    assert sup.on_matched(clock.now, False, None) is None
    sup.decided()
    assert sup.status() == ("OK", "deciding")
    f = sup.on_matched(clock.now - NS, False, None)
    assert (f.kind, f.stamp_ns) == ("stale_input", clock.now - NS) and "max_input_age" in f.text
    assert sup.on_matched(clock.now + NS, False, None).text.startswith("inputs are stamped 1.000 s in the future")
    f = sup.on_matched(clock.now, True, clock.now + 1)
    assert f.kind == "reordered_input" and sup.fallbacks["reordered_input"] == 1
    assert not sup.screen("ego", clock.now // NS + 3600, 0) and sup.screened_inputs == 1


def test_decider_diagnostics_stay_warn_while_inputs_are_stale(decider):
    sup, clock = decider
    for _ in range(5):  # stale inputs for 5 s: WARN the whole time (not back to OK after a second)
        clock.advance(1.0)
        sup.on_matched(clock.now - 2 * NS, False, None)
        assert sup.status()[0] == "WARN" and "stale_input" in sup.status()[1]
    sup.on_matched(clock.now, False, None)
    sup.decided()
    assert sup.status()[0] == "OK"


def test_missing_input_runs_on_wall_time_once_per_timeout(decider):
    sup, clock = decider
    clock.advance(2.9)
    assert sup.tick() is None
    clock.advance(0.2)
    f = sup.tick("missing signs")
    assert f.kind == "missing_input" and "missing signs" in f.text and f.stamp_ns == clock.now
    assert sup.status()[0] == "WARN" and "missing signs" in sup.status()[1]
    clock.advance(1.0)
    assert sup.tick() is None
    clock.advance(2.1)
    assert sup.tick().kind == "missing_input"
    sup.deactivate()
    clock.advance(10.0)
    assert sup.tick() is None and sup.status() == ("WARN", "inactive")


@pytest.mark.parametrize("period", [2.0, 4.0, 8.0])
def test_decision_periods_longer_than_input_timeout_lose_no_decision_with_sim_time(decider, period):
    """Item 6: /clock jumps by the decision period (sync mode) while little wall time passes."""
    sup, clock = decider
    for _ in range(20):
        clock.now += round(period * NS)  # /clock for the next scene
        clock.mono += 20 * MS  # the bridge stepped SUMO for 20 ms
        assert sup.tick() is None
        assert sup.on_matched(clock.now, False, None) is None
        sup.decided()
    assert sup.decisions == 20 and sum(sup.fallbacks.values()) == 0


def test_the_supervision_and_the_deployed_policy_are_ros_free():
    import subprocess
    import sys

    code = ("import sys, scene_decider.safety.supervisor, scene_decider.safety.decider_supervisor, "
            "scene_decider.deployed_policy; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_restart_of_the_inputs_forgets_the_old_time_line(gate):
    """Stamps and clock went back (the synchronizer says restarted): old scenes, pending sets, deferred proposals
    and answered stamps are dropped, the wait between changes restarts, and later sets are checked again."""
    sup, clock = gate
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.approved
    old = clock.now
    sup.on_input_set(old + 100 * MS, scene_at(old + 100 * MS))  # pending, unanswered
    clock.now -= 490 * NS  # the simulation restarted
    restart = clock.now
    assert sup.on_input_set(restart, scene_at(restart), reordered=True, previous_ns=old + 100 * MS,
                            restarted=True) == []
    assert sup.counts["input_restarts"] == 1 and "inputs restarted" in sup.last_event
    assert sup.newest.stamp_ns is None and not sup.pending and not sup.deferred
    clock.advance(0.1)
    sup.on_input_set(clock.now, scene_at(clock.now))
    assert only(sup.on_proposal(prop(clock.now))).result.reason == Reason.CHANGE_IN_PROGRESS  # the wait restarted
    clock.advance(2.0)
    sup.on_input_set(clock.now, scene_at(clock.now))
    c = only(sup.on_proposal(prop(clock.now)))
    assert c.result.approved and c.stamp_ns == clock.now
    assert sup.tick() == []  # the dropped pending set of the old time line gets no late watchdog KEEP
