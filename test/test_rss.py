"""The safety gate's pure checks: RSS distance, every reason code, order of the checks."""
from __future__ import annotations

import dataclasses
import math

import pytest
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.safety.rss import (LongitudinalDynamics, Proposal, Reason, RssParams, gate_decision, neighbours,
                                      safe_longitudinal_distance)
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
    lanes = (Lane(0, True), Lane(1, True), Lane(2, True, distance_to_end=15.0))
    assert gate_decision(scene(lanes=lanes), left(), 100.0, PARAMS).approved
    strict = dataclasses.replace(PARAMS, min_distance_to_lane_end=20.0)
    assert gate_decision(scene(lanes=lanes), left(), 100.0, strict).reason == Reason.LANE_NOT_PASSABLE


def test_no_new_change_while_one_is_in_progress():
    assert gate_decision(scene(in_progress=True), left(), 100.0, PARAMS).reason == Reason.CHANGE_IN_PROGRESS
    r = gate_decision(scene(), left(), 100.0, PARAMS, last_change_stamp=99.0)
    assert r.reason == Reason.CHANGE_IN_PROGRESS and "1.000 s ago" in r.text
    assert gate_decision(scene(), left(), 100.0, PARAMS, last_change_stamp=98.0).approved


def test_stale_input_and_stale_proposal():
    assert gate_decision(None, left(), 100.0, PARAMS).reason == Reason.STALE_INPUT
    r = gate_decision(scene(stamp=99.0), left(), 100.0, PARAMS)
    assert r.reason == Reason.STALE_INPUT and "1.000 s old" in r.text
    assert gate_decision(scene(stamp=100.0), left(99.0), 100.0, PARAMS).reason == Reason.STALE_PROPOSAL
    lax = dataclasses.replace(PARAMS, max_input_age=0.0, max_proposal_age=0.0)  # 0 disables
    assert gate_decision(scene(stamp=0.0), left(0.0), 100.0, lax).approved


def test_order_of_checks():
    # stale input beats every scene-based reason; in-progress beats an unsafe leader
    bad = scene(car("x", 505.0, 2), ego_lane=1, stamp=0.0, in_progress=True)
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.STALE_INPUT
    bad = dataclasses.replace(bad, stamp=100.0)
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.CHANGE_IN_PROGRESS
    bad = dataclasses.replace(bad, ego=dataclasses.replace(bad.ego, lane_change_in_progress=False))
    assert gate_decision(bad, left(), 100.0, PARAMS).reason == Reason.UNSAFE_LEADER


def test_neighbours():
    s = scene(car("a", 520.0, 2), car("b", 540.0, 2), car("c", 480.0, 2), car("d", 450.0, 2), car("e", 510.0, 1))
    leader, follower = neighbours(s, 2)
    assert (leader.id, follower.id) == ("a", "c")
    assert neighbours(s, 0) == (None, None)


@pytest.mark.parametrize("field,value", [("min_distance", -1.0), ("max_input_age", math.nan),
                                         ("min_time_between_changes", -0.1)])
def test_param_validation(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(PARAMS, **{field: value}).validate()
    with pytest.raises(ValueError, match="ego.brake_min"):
        RssParams(ego=LongitudinalDynamics(brake_min=0.0)).validate()
    PARAMS.validate()
