"""The gate-check action mask: the best action the gate approves, KEEP always available."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scene_decider.safety.action_mask import best_approved_action
from scene_decider.safety.rss import LongitudinalDynamics, Reason, RssParams
from scene_decider.scene import Action, EgoState, Lane, Scene, Vehicle, VehicleClass

SUMO = LongitudinalDynamics(accel_max=2.6, brake_min=4.5, brake_max=4.5, response_time=0.5)
PARAMS = RssParams(ego=SUMO, other=SUMO)


def scene(*vehicles, ego_lane=1, lanes=None, stamp=50.0, in_progress=False):
    lanes = lanes if lanes is not None else tuple(Lane(i, True) for i in range(3))
    return Scene(stamp=stamp, ego=EgoState(s=500.0, lane_index=ego_lane, speed=10.0, desired_speed=10.0,
                                           lane_change_in_progress=in_progress),
                 vehicles=tuple(vehicles), lanes=lanes)


def car(vid, s, lane, speed=10.0):
    return Vehicle(vid, VehicleClass.CAR, s, lane, speed, 4.5)


def test_free_road_keeps_the_argmax():
    c = best_approved_action([1.0, 3.0, 2.0], scene(), 50.0, PARAMS)
    assert (c.action, c.argmax, c.masked, c.overridden) == (Action.LEFT, Action.LEFT, (), False)


def test_a_rejected_argmax_falls_to_the_next_best_approved_action():
    blocked_left = scene(car("l", 501.0, 2))  # beside the ego on the left lane: RSS rejects LEFT
    c = best_approved_action([1.0, 3.0, 2.0], blocked_left, 50.0, PARAMS)
    assert (c.action, c.argmax, c.masked, c.overridden) == (Action.RIGHT, Action.LEFT, (Action.LEFT,), True)
    assert c.reasons[0] in (Reason.UNSAFE_LEADER, Reason.UNSAFE_FOLLOWER)


def test_rightmost_lane_without_a_left_gap_keeps():
    # lane 0: no lane to the right; a car beside on the left
    c = best_approved_action([0.0, 5.0, 9.0], scene(car("l", 499.0, 1), ego_lane=0), 50.0, PARAMS)
    assert c.action == Action.KEEP and set(c.masked) == {Action.LEFT, Action.RIGHT}
    assert dict(zip(c.masked, c.reasons))[Action.RIGHT] == Reason.NO_TARGET_LANE


def test_a_lane_that_ends_soon_is_masked_with_the_gate_parameter():
    lanes = (Lane(0, True), Lane(1, True), Lane(2, True, 0.0, 150.0))  # the left lane ends 150 m ahead
    q = [0.0, 1.0, -1.0]
    assert best_approved_action(q, scene(lanes=lanes), 50.0, PARAMS).action == Action.LEFT
    strict = RssParams(ego=SUMO, other=SUMO, min_distance_to_lane_end=200.0)
    c = best_approved_action(q, scene(lanes=lanes), 50.0, strict)
    assert (c.action, c.masked, c.reasons) == (Action.KEEP, (Action.LEFT,), (Reason.LANE_NOT_PASSABLE,))


def test_an_old_lane_list_masks_what_the_gate_would_reject_with_it():
    """latest_map: the lane list 0.5 s older than the vehicles. The gate counts that age in its lane-end check,
    so the mask, given the same ages, must not propose the change the gate would then refuse."""
    from scene_decider.safety.rss import stopping_distance

    ends = stopping_distance(10.0, SUMO) + 2.0  # 2 m to spare with a fresh lane list, 5 m short with a 0.5 s old one
    sc = scene(lanes=(Lane(0, True), Lane(1, True), Lane(2, True, 0.0, ends)))
    q = [0.0, 1.0, -1.0]
    assert best_approved_action(q, sc, 50.0, PARAMS).action == Action.LEFT
    c = best_approved_action(q, sc, 50.0, PARAMS, map_age=0.5)
    assert (c.action, c.masked, c.reasons) == (Action.KEEP, (Action.LEFT,), (Reason.LANE_NOT_PASSABLE,))
    c = best_approved_action([0.0, 1.0, 0.5], scene(lanes=sc.lanes, stamp=49.7), 50.0, PARAMS, ego_age=0.4)
    assert c.action == Action.KEEP and c.reasons == (Reason.STALE_INPUT, Reason.STALE_INPUT)  # 0.7 s old in all


def test_recent_change_masks_both_changes():
    c = best_approved_action([0.0, 2.0, 1.0], scene(), 50.0, PARAMS, last_change_stamp=49.0)
    assert c.action == Action.KEEP and c.masked == (Action.LEFT, Action.RIGHT)
    assert c.reasons == (Reason.CHANGE_IN_PROGRESS, Reason.CHANGE_IN_PROGRESS)
    assert best_approved_action([0.0, 2.0, 1.0], scene(stamp=52.5), 52.5, PARAMS, last_change_stamp=49.0,
                                ).action == Action.LEFT


def test_ties_go_to_the_lower_index_as_numpy_argmax():
    assert best_approved_action([1.0, 1.0, 1.0], scene(), 50.0, PARAMS).action == Action.KEEP
    assert best_approved_action([0.0, 1.0, 1.0], scene(), 50.0, PARAMS).action == Action.LEFT


@pytest.mark.parametrize("q", [[1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [math.nan, 0.0, 0.0], [0.0, math.inf, 0.0]])
def test_bad_q_values_are_refused(q):
    with pytest.raises(ValueError, match="Q-values"):
        best_approved_action(q, scene(), 50.0, PARAMS)


lane_counts = st.integers(1, 4)


@st.composite
def scenes(draw):
    n_lanes = draw(lane_counts)
    ego_lane = draw(st.integers(0, n_lanes - 1))
    lanes = tuple(Lane(i, draw(st.booleans()), 0.0, draw(st.one_of(st.none(), st.floats(0, 300))))
                  for i in range(n_lanes))
    cars = [car(f"v{i}", 500.0 + draw(st.floats(-60, 60)), draw(st.integers(0, n_lanes - 1)),
                draw(st.floats(0, 15))) for i in range(draw(st.integers(0, 6)))]
    return scene(*cars, ego_lane=ego_lane, lanes=lanes, in_progress=draw(st.booleans()))


@settings(max_examples=300, deadline=None)
@given(scenes(), st.lists(st.floats(-100, 100), min_size=3, max_size=3),
       st.one_of(st.none(), st.floats(40.0, 50.0)), st.sampled_from([0.0, 100.0]))
def test_the_choice_is_the_best_action_the_gate_approves(sc, q, last, exit_within):
    from scene_decider.safety.rss import Proposal, gate_decision

    c = best_approved_action(q, sc, 50.0, PARAMS, last_change_stamp=last, leave_ending_lane_within=exit_within)
    # oracle: ask the gate about every action, then take the highest Q among the approved ones
    approved = [a for a in Action
                if gate_decision(sc, Proposal(a, sc.stamp), 50.0, PARAMS, last_change_stamp=last).approved]
    assert Action.KEEP in approved
    assert c.action in approved
    if c.lane_end_exit:  # a change away from an own lane that ends within the distance, to one that goes on
        own, target = sc.lane(sc.ego.lane_index), sc.lane(sc.ego.lane_index + (1 if c.action == Action.LEFT else -1))
        assert exit_within > 0 and c.action != Action.KEEP and own.distance_to_end < exit_within
        assert target.distance_to_end is None or target.distance_to_end > own.distance_to_end
    else:
        assert q[c.action] == max(q[a] for a in approved)
    assert set(c.masked) == set(Action) - set(approved)
    assert c.argmax == max(Action, key=lambda a: (q[a], -int(a)))
    assert c.overridden == (c.action != c.argmax)
    if not c.lane_end_exit:
        assert c.overridden == (c.argmax not in approved)


def test_leaving_a_lane_that_ends_soon():
    ending = (Lane(0, True), Lane(1, True), Lane(2, True, 0.0, 60.0))  # the ego's lane 2 ends 60 m ahead
    q = [1.0, -1.0, 0.0]  # the policy prefers KEEP
    assert best_approved_action(q, scene(ego_lane=2, lanes=ending), 50.0, PARAMS).action == Action.KEEP
    c = best_approved_action(q, scene(ego_lane=2, lanes=ending), 50.0, PARAMS, leave_ending_lane_within=100.0)
    assert (c.action, c.lane_end_exit, c.overridden) == (Action.RIGHT, True, True)
    # farther from the end than the distance: the Q-values decide
    assert best_approved_action(q, scene(ego_lane=2, lanes=ending), 50.0, PARAMS,
                                leave_ending_lane_within=50.0).action == Action.KEEP
    # the gate rejects the change (a car beside on the right): KEEP, no exit
    c = best_approved_action(q, scene(car("r", 500.0, 1), ego_lane=2, lanes=ending), 50.0, PARAMS,
                             leave_ending_lane_within=100.0)
    assert (c.action, c.lane_end_exit) == (Action.KEEP, False)
    # the lane to the right ends even sooner: not a way out
    worse = (Lane(0, True), Lane(1, True, 0.0, 30.0), Lane(2, True, 0.0, 60.0))
    assert best_approved_action(q, scene(ego_lane=2, lanes=worse), 50.0, PARAMS,
                                leave_ending_lane_within=100.0).action == Action.KEEP
    with pytest.raises(ValueError, match="leave_ending_lane_within"):
        best_approved_action(q, scene(), 50.0, PARAMS, leave_ending_lane_within=-1.0)


# ----------------------------------------------------------------------- MaskSettings: floors over the gate


def test_settings_are_floors_over_the_gate_parameters():
    from dataclasses import replace

    from scene_decider.safety.action_mask import MaskSettings

    params, exit_distance = MaskSettings(2.0, 4.0, 150.0).check_params(PARAMS, "gate")
    assert (params.min_distance, params.min_time_between_changes, exit_distance) == (2.0, 4.0, 0.0)
    assert params.min_distance_to_lane_end == PARAMS.min_distance_to_lane_end  # "gate": no lane-end rule
    assert replace(params, min_distance=0.0, min_time_between_changes=2.0) == PARAMS  # nothing else changes
    params, exit_distance = MaskSettings(2.0, 4.0, 150.0).check_params(PARAMS, "gate+lane_end")
    assert (params.min_distance_to_lane_end, exit_distance) == (150.0, 150.0)
    stricter_gate = replace(PARAMS, min_distance=5.0, min_time_between_changes=6.0, min_distance_to_lane_end=300.0)
    params, _ = MaskSettings(2.0, 4.0, 150.0).check_params(stricter_gate, "gate+lane_end")
    assert (params.min_distance, params.min_time_between_changes, params.min_distance_to_lane_end) == (5.0, 6.0, 300.0)
    assert MaskSettings.gate_exact().check_params(PARAMS, "gate")[0] == PARAMS
    with pytest.raises(ValueError, match="mode"):
        MaskSettings().check_params(PARAMS, "none")


@pytest.mark.parametrize("field, value", [("min_distance", -1.0), ("min_time_between_changes", math.nan),
                                          ("lane_end_exit_distance", math.inf), ("min_distance", True),
                                          ("min_distance", "2")])
def test_bad_settings_are_refused(field, value):
    from scene_decider.safety.action_mask import MaskSettings

    with pytest.raises(ValueError, match=f"MaskSettings.{field}"):
        MaskSettings(**{field: value})


def test_the_floors_mask_a_short_gap_and_a_change_soon_after_the_last():
    from scene_decider.safety.action_mask import MaskSettings

    # a slow leader 6.5 m ahead in the left lane (bumper gap 2 m at 0 m/s): RSS alone needs less than 2 m
    slow = scene(car("l", 506.5, 2, speed=0.0), stamp=50.0)
    slow = Scene(stamp=50.0, ego=EgoState(s=500.0, lane_index=1, speed=0.0, desired_speed=10.0),
                 vehicles=slow.vehicles, lanes=slow.lanes)
    q = [0.0, 1.0, -1.0]
    assert best_approved_action(q, slow, 50.0, PARAMS).action == Action.LEFT
    strict, _ = MaskSettings(2.5, 0.0).check_params(PARAMS, "gate")
    assert best_approved_action(q, slow, 50.0, strict).action == Action.KEEP
    # a change 2 s ago: the gate (2 s) allows the next one, the mask's 4 s floor does not
    assert best_approved_action(q, scene(), 50.0, PARAMS, last_change_stamp=48.0).action == Action.LEFT
    strict, _ = MaskSettings(0.0, 4.0).check_params(PARAMS, "gate")
    assert best_approved_action(q, scene(), 50.0, strict, last_change_stamp=48.0).action == Action.KEEP
    assert best_approved_action(q, scene(), 50.0, strict, last_change_stamp=46.0).action == Action.LEFT


def test_gate_lane_end_does_not_enter_a_lane_it_would_leave():
    from scene_decider.safety.action_mask import MaskSettings

    lanes = (Lane(0, True), Lane(1, True), Lane(2, True, 0.0, 140.0))  # the left lane ends 140 m ahead
    q = [0.0, 1.0, -1.0]
    params, exit_distance = MaskSettings(2.0, 4.0, 150.0).check_params(PARAMS, "gate+lane_end")
    c = best_approved_action(q, scene(lanes=lanes), 50.0, params, leave_ending_lane_within=exit_distance)
    assert (c.action, c.masked, c.reasons) == (Action.KEEP, (Action.LEFT,), (Reason.LANE_NOT_PASSABLE,))
    params, exit_distance = MaskSettings(2.0, 4.0, 150.0).check_params(PARAMS, "gate")
    assert best_approved_action(q, scene(lanes=lanes), 50.0, params).action == Action.LEFT  # "gate" enters it
    far = (Lane(0, True), Lane(1, True), Lane(2, True, 0.0, 400.0))
    params, exit_distance = MaskSettings(2.0, 4.0, 150.0).check_params(PARAMS, "gate+lane_end")
    assert best_approved_action(q, scene(lanes=far), 50.0, params,
                                leave_ending_lane_within=exit_distance).action == Action.LEFT


@st.composite
def mask_settings(draw):
    from scene_decider.safety.action_mask import MaskSettings

    return MaskSettings(draw(st.floats(0, 20)), draw(st.floats(0, 10)), draw(st.floats(0, 400)))


@settings(max_examples=300, deadline=None)
@given(scenes(), st.lists(st.floats(-100, 100), min_size=3, max_size=3),
       st.one_of(st.none(), st.floats(40.0, 50.0)), mask_settings(), st.sampled_from(["gate", "gate+lane_end"]),
       st.sampled_from([0.0, 0.05, 0.4]), st.sampled_from([0.0, 0.3, 1.0]))
def test_the_mask_with_floors_never_proposes_what_the_gate_rejects(sc, q, last, ms, mode, ego_age, map_age):
    """Oracle: the gate itself with its own parameters (and the same input ages: an old lane list with
    latest_map); whatever the floors, the proposal passes it."""
    from scene_decider.safety.rss import Proposal, gate_decision

    params, exit_distance = ms.check_params(PARAMS, mode)
    ages = {"ego_age": ego_age, "map_age": map_age}
    c = best_approved_action(q, sc, 50.0, params, last_change_stamp=last, leave_ending_lane_within=exit_distance,
                             **ages)
    assert gate_decision(sc, Proposal(c.action, sc.stamp), 50.0, PARAMS, last_change_stamp=last, **ages).approved
    assert gate_decision(sc, Proposal(c.action, sc.stamp), 50.0, params, last_change_stamp=last, **ages).approved
