"""The safety gate's pure checks: RSS distance, every reason code, order of the checks."""
from __future__ import annotations

import dataclasses
import math

import pytest
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.safety.rss import (LongitudinalDynamics, Proposal, Reason, RssParams, gate_decision, safe_longitudinal_distance)
from scene_decider.scene import Action, EgoState, Lane, Scene, Vehicle, VehicleClass

SUMO = LongitudinalDynamics(accel_max=2.6, brake_min=4.5, brake_max=4.5, response_time=0.5)
PARAMS = RssParams(ego=SUMO, other=SUMO)


def scene(*vehicles: Vehicle, ego_lane: int = 1, ego_speed: float = 10.0, stamp: float = 100.0,
          lanes=None, in_progress: bool = False) -> Scene:
    lanes = lanes if lanes is not None else tuple(Lane(i, True) for i in range(3))
    return Scene(stamp=stamp, ego=EgoState(s=500.0, lane_index=ego_lane, speed=ego_speed, desired_speed=10.0,
                                           length=4.5, lane_change_in_progress=in_progress),
                 vehicles=tuple(vehicles), lanes=lanes)


def car(vid, s, lane, speed=10.0, length=4.5):
    return Vehicle(vid, VehicleClass.CAR, s, lane, speed, length)


def left(stamp=100.0):
    return Proposal(Action.LEFT, stamp)


def test_reason_codes_equal_the_message_constants():
    for r in Reason:
        assert getattr(LaneChangeCommand, f"REASON_{r.name}") == r.value


def test_rss_distance_by_hand():
    # ego rear at 10 m/s, front at 10 m/s, SUMO dynamics: 5 + 0.325 + 11.3^2/9 - 100/9
    d = safe_longitudinal_distance(10.0, 10.0, SUMO, SUMO)
    assert d == pytest.approx(10 * 0.5 + 0.5 * 2.6 * 0.25 + 11.3 ** 2 / 9.0 - 100 / 9.0)
    # ad-rss reference dynamics, 20 m/s behind 20 m/s, rho = 1 s
    ref = LongitudinalDynamics()
    assert safe_longitudinal_distance(20.0, 20.0, ref, ref) == pytest.approx(
        20 + 0.5 * 3.5 + 23.5 ** 2 / 8.0 - 400 / 16.0)
    # a much faster front vehicle: no distance needed, except the minimum
    assert safe_longitudinal_distance(5.0, 30.0, ref, ref) == 0.0
    assert safe_longitudinal_distance(5.0, 30.0, ref, ref, min_distance=2.0) == 2.0


def test_rss_speed_cap_during_response():
    dyn = LongitudinalDynamics(accel_max=2.0, brake_min=4.0, brake_max=8.0, response_time=1.0,
                               max_speed_on_acceleration=11.0)
    # reaches 11 m/s after 0.5 s, then drives 11 m/s for 0.5 s, then brakes from 11 m/s
    expected = (10 * 0.5 + 0.5 * 2 * 0.25) + 11 * 0.5 + 11 ** 2 / 8.0
    assert safe_longitudinal_distance(10.0, 0.0, dyn, dyn) == pytest.approx(expected)


def test_rss_distance_grows_with_rear_speed_and_shrinks_with_front_speed():
    ref = LongitudinalDynamics()
    ds = [safe_longitudinal_distance(v, 10.0, ref, ref) for v in (0, 5, 10, 15, 20)]
    assert ds == sorted(ds) and ds[-1] > ds[0]
    ds = [safe_longitudinal_distance(10.0, v, ref, ref) for v in (0, 5, 10, 15)]
    assert ds == sorted(ds, reverse=True)


def test_ad_rss_reference_values():
    p = RssParams.ad_rss_reference()
    assert (p.ego.accel_max, p.ego.brake_min, p.ego.brake_max, p.ego.response_time) == (3.5, 4.0, 8.0, 1.0)
    assert p.other.response_time == 2.0 and p.ego.max_speed_on_acceleration == 100.0
    assert RssParams() == p


def test_keep_is_always_approved_even_without_a_scene():
    assert gate_decision(None, Proposal(Action.KEEP, 0.0), 1e9, PARAMS) == (True, Reason.NONE, "keep lane")


def test_free_target_lane_is_approved():
    ok, reason, text = gate_decision(scene(car("far", 600.0, 2), car("behind", 400.0, 2)), left(), 100.1, PARAMS)
    assert (ok, reason) == (True, Reason.NONE), text


@pytest.mark.parametrize("s,speed,reason", [
    (510.0, 10.0, Reason.UNSAFE_LEADER),  # gap 5.5 m < 8.4 m
    (518.0, 10.0, None),  # gap 13.5 m > 8.4 m
    (510.0, 16.0, None),  # faster leader: gap 5.5 m enough
    (490.0, 10.0, Reason.UNSAFE_FOLLOWER),
    (480.0, 10.0, None),
    (485.0, 14.0, Reason.UNSAFE_FOLLOWER),  # a fast follower needs far more room
    (501.0, 10.0, Reason.UNSAFE_LEADER),  # side by side, slightly ahead
    (499.0, 10.0, Reason.UNSAFE_FOLLOWER),  # side by side, slightly behind
])
def test_leader_and_follower_rss(s, speed, reason):
    ok, got, text = gate_decision(scene(car("x", s, 2, speed)), left(), 100.0, PARAMS)
    if reason is None:
        assert ok and got == Reason.NONE, text
    else:
        assert not ok and got == reason, text
        assert "x" in text and "RSS" in text


def test_every_vehicle_on_the_target_lane_counts():
    # the immediate leader is fast and far enough; a stopped vehicle just beyond it is not
    s = scene(car("fast", 510.0, 2, speed=16.0), car("stopped", 520.0, 2, speed=0.0))
    ok, reason, text = gate_decision(s, left(), 100.0, PARAMS)
    assert (ok, reason) == (False, Reason.UNSAFE_LEADER) and "stopped" in text


def test_vehicles_on_other_lanes_do_not_matter():
    s = scene(car("own", 505.0, 1), car("right", 500.0, 0))
    assert gate_decision(s, left(), 100.0, PARAMS).approved
    assert not gate_decision(s, Proposal(Action.RIGHT, 100.0), 100.0, PARAMS).approved


def test_target_lane_missing_or_not_passable():
    assert gate_decision(scene(ego_lane=2), left(), 100.0, PARAMS).reason == Reason.NO_TARGET_LANE
    assert gate_decision(scene(ego_lane=0), Proposal(Action.RIGHT, 100.0), 100.0, PARAMS).reason == \
        Reason.NO_TARGET_LANE
    lanes = (Lane(0, True), Lane(1, True), Lane(2, False))
    assert gate_decision(scene(lanes=lanes), left(), 100.0, PARAMS).reason == Reason.LANE_NOT_PASSABLE
    lanes = (Lane(0, True), Lane(1, True), Lane(2, True, distance_to_start=30.0))
    r = gate_decision(scene(lanes=lanes), left(), 100.0, PARAMS)
    assert r.reason == Reason.LANE_NOT_PASSABLE and "starts in 30.0 m" in r.text
    # a dead end: the lane must continue at least the ego's stopping distance, 10 m/s -> 5 + 0.325 + 11.3^2/9
    stop = 10 * 0.5 + 0.5 * 2.6 * 0.25 + 11.3 ** 2 / 9.0
    for d_end, ok in ((15.0, False), (stop - 0.01, False), (stop + 0.01, True), (25.0, True)):
        lanes = (Lane(0, True), Lane(1, True), Lane(2, True, distance_to_end=d_end))
        r = gate_decision(scene(lanes=lanes), left(), 100.0, PARAMS)
        assert r.approved == ok and (ok or (r.reason == Reason.LANE_NOT_PASSABLE and "stopping distance" in r.text))
    strict = dataclasses.replace(PARAMS, min_distance_to_lane_end=20.0)  # a margin on top of it
    assert gate_decision(scene(lanes=lanes), left(), 100.0, strict).reason == Reason.LANE_NOT_PASSABLE


def test_no_new_change_while_one_is_in_progress():
    assert gate_decision(scene(in_progress=True), left(), 100.0, PARAMS).reason == Reason.CHANGE_IN_PROGRESS
    r = gate_decision(scene(), left(), 100.0, PARAMS, last_change_stamp=99.0)
    assert r.reason == Reason.CHANGE_IN_PROGRESS and "1.000 s ago" in r.text
    assert gate_decision(scene(), left(), 100.0, PARAMS, last_change_stamp=98.0).approved


@pytest.mark.parametrize("direction", [-1, 1])
def test_a_lane_change_direction_without_the_in_progress_flag_counts_as_a_change(direction):
    """Contradictory ego state (direction set, flag clear): either signal means a change is under way."""
    sc = _ego(scene(), lane_change_direction=direction)
    r = gate_decision(sc, left(), 100.0, PARAMS)
    assert (r.approved, r.reason) == (False, Reason.CHANGE_IN_PROGRESS) and "lane_change_direction" in r.text


def test_older_ego_and_lane_list_count_in_the_ages():
    """ego_age counts in the staleness and the RSS age; map_age (latest_map) in the lane-end check."""
    assert gate_decision(scene(stamp=99.6), left(100.0), 100.0, PARAMS).approved
    r = gate_decision(scene(stamp=99.6), left(100.0), 100.0, PARAMS, ego_age=0.2)  # ego stamped at 99.4
    assert r.reason == Reason.STALE_INPUT and "0.600 s old" in r.text
    need = safe_longitudinal_distance(10.0, 0.0, SUMO, SUMO, 0.0, 0.0)  # ego stopping distance, fresh
    ends = scene(lanes=(Lane(0, True), Lane(1, True), Lane(2, True, 0.0, need + 2.0)))
    assert gate_decision(ends, left(), 100.0, PARAMS).approved
    assert gate_decision(ends, left(), 100.0, PARAMS, map_age=0.1).approved  # 1 m travelled, 2 m to spare
    r = gate_decision(ends, left(), 100.0, PARAMS, map_age=0.3)
    assert r.reason == Reason.LANE_NOT_PASSABLE, r
    assert gate_decision(ends, left(), 100.0, PARAMS, map_age=-5.0).approved  # stamped later: counts as 0
    for bad in (math.nan, math.inf, "0.1", True):
        r = gate_decision(ends, left(), 100.0, PARAMS, map_age=bad)
        assert r.reason == Reason.INVALID_INPUT, bad
        assert gate_decision(ends, left(), 100.0, PARAMS, ego_age=bad).reason == Reason.INVALID_INPUT


def test_a_scene_whose_lists_change_after_a_check_is_validated_again():
    """Scene is frozen but a list inside it is not: the validation cache must not trust mutable contents."""
    lanes = [Lane(0, True), Lane(1, True), Lane(2, False)]
    sc = scene(lanes=lanes)
    assert gate_decision(sc, left(), 100.0, PARAMS).reason == Reason.LANE_NOT_PASSABLE
    lanes.insert(2, Lane(2, True))  # now a duplicate lane index: invalid
    assert gate_decision(sc, left(), 100.0, PARAMS).reason == Reason.INVALID_INPUT


def test_stale_input_and_stale_proposal():
    assert gate_decision(None, left(), 100.0, PARAMS).reason == Reason.STALE_INPUT
    r = gate_decision(scene(stamp=99.0), left(), 100.0, PARAMS)
    assert r.reason == Reason.STALE_INPUT and "1.000 s old" in r.text
    assert gate_decision(scene(stamp=100.0), left(99.0), 100.0, PARAMS).reason == Reason.STALE_PROPOSAL
    lax = dataclasses.replace(PARAMS, max_input_age=0.0, max_proposal_age=0.0)  # 0 disables
    assert gate_decision(scene(stamp=99.4), left(99.4), 100.0, lax).approved
    # ... but the age still counts (added to the response times): 100 s old, nothing is safe
    assert gate_decision(scene(stamp=0.0), left(0.0), 100.0, lax).reason == Reason.BEYOND_HORIZON


def test_order_of_checks():
    # stale input beats every scene-based reason; in-progress beats an unsafe leader
    bad = scene(car("x", 505.0, 2), ego_lane=1, stamp=0.0, in_progress=True)
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.STALE_INPUT
    bad = dataclasses.replace(bad, stamp=100.0)
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.CHANGE_IN_PROGRESS
    bad = dataclasses.replace(bad, ego=dataclasses.replace(bad.ego, lane_change_in_progress=False))
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.UNSAFE_LEADER


@pytest.mark.parametrize("field,value", [("min_distance", -1.0), ("max_input_age", math.nan),
                                         ("min_time_between_changes", -0.1)])
def test_param_validation(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(PARAMS, **{field: value}).validate()
    with pytest.raises(ValueError, match="ego.brake_min"):
        RssParams(ego=LongitudinalDynamics(brake_min=0.0)).validate()
    with pytest.raises(ValueError, match=r"other.brake_max .* must be >= other.brake_min"):  # ad-rss-lib's rule
        RssParams(other=LongitudinalDynamics(brake_min=4.5, brake_max=0.01)).validate()
    LongitudinalDynamics(brake_min=4.5, brake_max=4.5).validate()  # equal is allowed (SUMO's own)
    PARAMS.validate()


# ------------------------------------------------------------------ soundness under any input (issue 9)

def _ego(sc_: Scene, **kw) -> Scene:
    return dataclasses.replace(sc_, ego=dataclasses.replace(sc_.ego, **kw))


def _veh(sc_: Scene, **kw) -> Scene:
    return dataclasses.replace(sc_, vehicles=(dataclasses.replace(sc_.vehicles[0], **kw),) + sc_.vehicles[1:])


FAR = car("far", 600.0, 2)  # a harmless vehicle whose fields the cases below break


@pytest.mark.parametrize("name,make", [
    ("huge vehicle speed", lambda: _veh(scene(FAR), speed=1e300)),
    ("huge ego speed", lambda: _ego(scene(FAR), speed=1e300)),
    ("max float speed", lambda: _veh(scene(FAR), speed=1.7976931348623157e308)),
    ("nan vehicle speed", lambda: _veh(scene(car("near", 501.0, 2)), speed=math.nan)),
    ("inf vehicle speed", lambda: _veh(scene(FAR), speed=math.inf)),
    ("negative speed", lambda: _veh(scene(FAR), speed=-1.0)),
    ("negative ego speed", lambda: _ego(scene(FAR), speed=-0.5)),
    ("zero length", lambda: _veh(scene(FAR), length=0.0)),
    ("negative ego length", lambda: _ego(scene(FAR), length=-4.5)),
    ("nan position", lambda: _veh(scene(FAR), s=math.nan)),
    ("huge position", lambda: _veh(scene(FAR), s=1e300)),
    ("nan ego position", lambda: _ego(scene(FAR), s=math.nan)),
    ("nan lateral speed", lambda: _veh(scene(FAR), lateral_velocity=math.nan)),
    ("bad lane-change direction", lambda: _veh(scene(FAR), lane_change_direction=3)),
    ("negative lane index", lambda: _veh(scene(FAR), lane_index=-1)),
    ("duplicate ids", lambda: scene(FAR, FAR)),
    ("duplicate lane indices", lambda: scene(lanes=(Lane(0, True), Lane(1, True), Lane(2, True), Lane(2, False)))),
    ("ego lane missing", lambda: scene(lanes=(Lane(0, True), Lane(2, True)))),
    ("nan lane end", lambda: scene(lanes=(Lane(0, True), Lane(1, True), Lane(2, True, distance_to_end=math.nan)))),
    ("nan speed limit", lambda: scene(lanes=(Lane(0, True), Lane(1, True), Lane(2, True, speed_limit=math.nan)))),
    ("nan stamp", lambda: scene(stamp=math.nan)),
    ("huge negative stamp", lambda: scene(stamp=-1e300)),
    ("nan perception range", lambda: dataclasses.replace(scene(), perception_range=math.nan)),
    ("unknown class", lambda: _veh(scene(FAR), vehicle_class=42)),
])
def test_malformed_scenes_are_rejected_never_approved_never_raise(name, make):
    r = gate_decision(make(), left(), 100.0, PARAMS)
    assert (r.approved, r.reason) == (False, Reason.INVALID_INPUT), (name, r)


def test_rss_distance_is_overflow_and_nan_safe():
    ref = LongitudinalDynamics()
    for v_rear, v_front in ((1e300, 0.0), (1e300, 1e300), (1.7976931348623157e308, 1e308), (math.nan, 1.0),
                            (1.0, math.nan), (math.inf, math.inf), (-1.0, 0.0), (10.0, -1.0)):
        assert safe_longitudinal_distance(v_rear, v_front, ref, ref) == math.inf, (v_rear, v_front)
    huge = LongitudinalDynamics(response_time=1e300, accel_max=1e300)
    assert safe_longitudinal_distance(10.0, 10.0, huge, ref) >= 1e300  # huge but no overflow, no NaN


@pytest.mark.parametrize("proposal,reason", [
    (Proposal(Action.LEFT, 100.0, q_values=(math.nan, 1.0, 0.0)), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, q_values=(0.0, math.inf, 0.0)), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, q_values=(1.0,)), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, q_values=tuple(range(7))), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, confidence=5.0), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, confidence=-1.0), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 100.0, confidence=math.nan), Reason.INVALID_INPUT),
    (Proposal(Action.RIGHT, 100.0, fallback=True), Reason.INVALID_INPUT),
    (Proposal(7, 100.0), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, math.nan), Reason.INVALID_INPUT),
    (Proposal(Action.LEFT, 103.0), Reason.STALE_PROPOSAL),  # seconds into the future
    (Proposal(Action.KEEP, 100.0, confidence=5.0), Reason.INVALID_INPUT),  # KEEP is executed, but reported
])
def test_malformed_or_future_proposals_are_rejected(proposal, reason):
    r = gate_decision(scene(), proposal, 100.0, PARAMS)
    assert (r.approved, r.reason) == (False, reason), r
    assert gate_decision(scene(), Proposal(Action.LEFT, 100.0, q_values=(0.0, 1.0, 0.0), confidence=0.6), 100.0,
                         PARAMS).approved  # the well-formed one is
    assert gate_decision(scene(), Proposal(Action.LEFT, 100.0, q_values=()), 100.0, PARAMS).approved  # none given


def test_future_stamped_object_lists_are_stale_beyond_the_tolerance():
    assert gate_decision(scene(stamp=100.04), left(100.0), 100.0, PARAMS).approved  # clock skew within 0.05 s
    r = gate_decision(scene(stamp=3700.0), left(100.0), 100.0, PARAMS)
    assert (r.approved, r.reason) == (False, Reason.STALE_INPUT) and "future" in r.text
    assert gate_decision(scene(), left(), math.nan, PARAMS).reason == Reason.INVALID_INPUT
    assert gate_decision(scene(), left(), 100.0, PARAMS, last_change_stamp=math.nan).reason == \
        Reason.CHANGE_IN_PROGRESS


def test_decider_fallback_keep_is_approved_and_reported():
    r = gate_decision(None, Proposal(Action.KEEP, 1.0, fallback=True, text="stale_input: old"), 1.0, PARAMS)
    assert r == (True, Reason.DECIDER_FALLBACK, "stale_input: old")


def test_invalid_parameters_reject_instead_of_raising():
    bad = dataclasses.replace(PARAMS, ego=LongitudinalDynamics(brake_min=math.nan))
    assert gate_decision(scene(), left(), 100.0, bad).reason == Reason.INVALID_INPUT


def test_input_age_is_added_to_the_response_times():
    # a follower that is just safe for a current scene is not for a 0.4 s old one
    need = safe_longitudinal_distance(12.0, 10.0, SUMO, SUMO)
    s = scene(car("f", 500.0 - 4.5 - need - 0.05, 2, speed=12.0))
    assert gate_decision(s, left(), 100.0, PARAMS).approved
    r = gate_decision(dataclasses.replace(s, stamp=99.6), left(99.6), 100.0, PARAMS)
    assert r.reason == Reason.UNSAFE_FOLLOWER, r
    aged = safe_longitudinal_distance(12.0, 10.0, SUMO, SUMO, extra_response_time=0.4)
    assert aged == pytest.approx(safe_longitudinal_distance(12.0, 10.0, dataclasses.replace(SUMO, response_time=0.9),
                                                            SUMO))


def test_perception_horizon():
    ref = RssParams()  # ad-rss dynamics: a follower at 1.2 x 13.89 m/s with a 2 s response needs ~110 m
    r = gate_decision(scene(), left(), 100.0, ref)
    assert (r.approved, r.reason) == (False, Reason.BEYOND_HORIZON) and "unseen follower" in r.text
    assert gate_decision(scene(), left(), 100.0, dataclasses.replace(ref, perception_horizon=200.0)).approved
    # the scene's own, shorter range lowers the parameter; a longer one does not raise it
    s = dataclasses.replace(scene(), perception_range=30.0)
    assert gate_decision(s, left(), 100.0, PARAMS).reason == Reason.BEYOND_HORIZON
    s = dataclasses.replace(scene(ego_speed=25.0), perception_range=500.0)  # ego needs ~52 m ahead
    assert gate_decision(s, left(), 100.0, dataclasses.replace(PARAMS, perception_horizon=50.0)).reason == \
        Reason.BEYOND_HORIZON


@pytest.mark.parametrize("vehicle,reason", [
    (Vehicle("m", VehicleClass.CAR, 505.0, 3, 10.0, 4.5, lane_change_direction=-1), Reason.UNSAFE_LEADER),
    (Vehicle("m", VehicleClass.CAR, 497.0, 3, 10.0, 4.5, lateral_velocity=-1.0), Reason.UNSAFE_FOLLOWER),
    (Vehicle("m", VehicleClass.CAR, 505.0, 1, 10.0, 4.5, lane_change_direction=1), Reason.UNSAFE_LEADER),
    (Vehicle("m", VehicleClass.CAR, 505.0, 3, 10.0, 4.5, lateral_velocity=-0.1), None),  # below the threshold
    (Vehicle("m", VehicleClass.CAR, 505.0, 3, 10.0, 4.5, lane_change_direction=1), None),  # moving away
])
def test_vehicles_changing_into_the_target_lane_occupy_it(vehicle, reason):
    lanes = tuple(Lane(i, True) for i in range(4))
    r = gate_decision(scene(vehicle, lanes=lanes), left(), 100.0, PARAMS)
    if reason is None:
        assert r.approved, r
    else:
        assert (r.approved, r.reason) == (False, reason) and "changing from lane" in r.text, r
