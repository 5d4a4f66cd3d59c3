"""The pure observation (sumo_bridge.observe) on hand-made subscription results, without SUMO.

Ring of both scenarios: 1000 m, edges e0..e3 of 250 m starting at 0, 250, 500, 750 m. Fast Lanes:
lane 3 from 250 to 500 m and from 750 to 1000 m, signs 200 m before each start and end (at 50,
300, 550, 800 m). SUMO's lane position is the front bumper; the expected values below are worked
out by hand from these numbers.
"""
from __future__ import annotations

import dataclasses
import math

import pytest
from traci.constants import (VAR_LANE_INDEX, VAR_LANEPOSITION, VAR_LANEPOSITION_LAT, VAR_ROAD_ID, VAR_SPEED,
                             VAR_SPEED_LAT)

from scene_decider.scene import Lane, SignKind, VehicleClass
from sumo_bridge.observe import EgoReading, RingSensor, VehicleInfo, perception_range
from sumo_bridge.scenarios import FAST_LANES, HIGHWAY, SignSpec

CAR = VehicleInfo(VehicleClass.CAR, 5.0, 1.8)
LIMIT = 13.89


def r(road, front, lane=0, speed=10.0, lat_speed=0.0, lat_pos=0.0):
    return {VAR_ROAD_ID: road, VAR_LANEPOSITION: front, VAR_LANE_INDEX: lane, VAR_SPEED: speed,
            VAR_SPEED_LAT: lat_speed, VAR_LANEPOSITION_LAT: lat_pos}


def reading(laps=0, last_ring=0.0, lat=0.0, lat_speed=0.0, requested=0):
    return EgoReading(laps=laps, last_ring=last_ring, lateral_position=lat, lateral_speed=lat_speed,
                      requested_direction=requested, desired_speed=10.0)


def observe(results, spec=HIGHWAY, ego=None, **kw):
    info = {vid: CAR for vid in results}
    return RingSensor(spec, 80.0).scene(results, info, ego or reading(), 12.5, **kw)


def test_range_and_unwrapping_at_the_seam():
    # ego centre at 750 + 240 - 2.5 = 987.5 m, 2 laps done: s = 2987.5
    results = {"ego": r("e3", 240.0, lane=1, speed=9.0),
               "ahead": r("e0", 30.0),  # centre 27.5: 40 m ahead across the seam
               "edge_behind": r("e3", 160.0),  # centre 907.5: exactly 80 m behind (listed)
               "just_out": r("e3", 159.0),  # 81 m behind
               "far": r("e2", 200.0),  # centre 697.5: 290 m behind
               "edge_ahead": r("e0", 70.0)}  # centre 67.5: exactly 80 m ahead (listed)
    scene = observe(results, ego=reading(laps=2, last_ring=987.0))
    assert scene.stamp == 12.5
    assert scene.ego.s == 2987.5 and scene.ego.lane_index == 1 and scene.ego.speed == 9.0
    got = {v.id: v.s - scene.ego.s for v in scene.vehicles}
    assert got == {"ahead": 40.0, "edge_behind": -80.0, "edge_ahead": 80.0}
    assert all(v.x is None and v.y is None for v in scene.vehicles)


def test_odometer_counts_a_wrap_since_its_last_update():
    # the odometer saw the ego at 995 m after 1 lap; it is now at 7.5 - 2.5 = 5 m: a lap later
    scene = observe({"ego": r("e0", 7.5), "v": r("e3", 247.5)}, ego=reading(laps=1, last_ring=995.0))
    assert scene.ego.s == 2005.0
    assert [(v.id, v.s) for v in scene.vehicles] == [("v", 1995.0)]
    # and backwards: seen at 5 m after 2 laps, now at 995 m (a step back across the seam)
    assert observe({"ego": r("e3", 247.5)}, ego=reading(laps=2, last_ring=5.0)).ego.s == 1995.0


def test_lane_indices_and_fast_lanes_from_the_signs():
    base = [Lane(i, True, 0.0, None, LIMIT) for i in range(3)]

    lanes_at = RingSensor(FAST_LANES, 80.0).lanes
    assert lanes_at(40.0) == tuple(base)  # before the start sign (at 50 m)
    assert lanes_at(100.0) == (*base, Lane(3, False, 150.0, None, LIMIT))  # announced, begins at 250
    assert lanes_at(260.0) == (*base, Lane(3, True, 0.0, None, LIMIT))  # on it, end sign (300) not passed
    assert lanes_at(310.0) == (*base, Lane(3, True, 0.0, 190.0, LIMIT))  # end known: 500 - 310
    assert lanes_at(600.0) == (*base, Lane(3, False, 150.0, None, LIMIT))  # second section, begins at 750
    assert lanes_at(990.0) == (*base, Lane(3, True, 0.0, 10.0, LIMIT))  # it ends at the seam
    assert RingSensor(HIGHWAY, 80.0).lanes(260.0) == tuple(base)
    # the lanes are measured from the ego's front (lane position 10 on e1 = 260 m), not its centre
    scene = observe({"ego": r("e1", 10.0, lane=3), "v": r("e1", 20.0, lane=3)}, spec=FAST_LANES)
    assert scene.lanes == (*base, Lane(3, True, 0.0, None, LIMIT))
    assert scene.ego.lane_index == 3 and [v.lane_index for v in scene.vehicles] == [3]


def test_lane_distances_come_from_the_scenario_signs():
    # a fast lane 250..500 m whose only sign announces its end 50 m before (at 450 m)
    spec = dataclasses.replace(FAST_LANES, fast_lanes=FAST_LANES.fast_lanes[:1],
                               signs=(SignSpec("end", SignKind.LANE_ENDS, 450.0, 3, 50.0),))
    sensor = RingSensor(spec, 80.0)
    base = tuple(Lane(i, True, 0.0, None, LIMIT) for i in range(3))
    assert sensor.lanes(249.0) == base  # no start sign: the lane is not announced
    assert sensor.lanes(400.0) == (*base, Lane(3, True, 0.0, None, LIMIT))  # 100 m left, sign not passed
    assert sensor.lanes(460.0) == (*base, Lane(3, True, 0.0, 40.0, LIMIT))
    # signs within 80 m ahead of the ego's centre (402.5 - 2.5 = 400), at ego.s + distance ahead
    scene = RingSensor(spec, 80.0).scene({"ego": r("e1", 152.5)}, {"ego": CAR}, reading(laps=1, last_ring=399.0),
                                         0.0)
    assert [(s.id, s.kind, s.s, s.lane_index, s.distance) for s in scene.signs] == [
        ("end", SignKind.LANE_ENDS, 1450.0, 3, 50.0)]
    assert RingSensor(spec, 80.0).scene({"ego": r("e1", 112.5)}, {"ego": CAR}, reading(last_ring=360.0),
                                        0.0).signs == ()  # 90 m before it


def test_signs_ahead_across_the_seam():
    scene = observe({"ego": r("e3", 240.0)}, spec=FAST_LANES, ego=reading(last_ring=987.5))  # centre 987.5
    assert [(s.id, s.s) for s in scene.signs] == [("fast0_start", 1050.0)]  # 62.5 m ahead


def test_lateral_velocity_and_lane_change_direction_of_others():
    results = {"ego": r("e0", 100.0),
               "left": r("e0", 110.0, lat_speed=0.6, lat_pos=0.25),
               "right": r("e0", 120.0, lat_speed=-0.7, lat_pos=-0.5),
               "centred": r("e0", 130.0, lat_speed=0.5, lat_pos=0.0),  # on its lane's centre: not changing
               "still": r("e0", 140.0, lat_speed=0.0, lat_pos=0.4)}  # off the centre but not moving
    got = {v.id: (v.lateral_velocity, v.lane_change_direction) for v in observe(results).vehicles}
    assert got == {"left": (0.6, 1), "right": (-0.7, -1), "centred": (0.5, 0), "still": (0.0, 0)}


@pytest.mark.parametrize("lat, lat_speed, requested, expected", [
    (0.0, 0.0, 1, (False, 0)),  # on the centre: no change, whatever was requested
    (0.3, 0.4, -1, (True, 1)),  # the lateral speed says left
    (-0.3, -0.4, 1, (True, -1)),
    (0.5, 0.0, -1, (True, -1)),  # off the centre, not moving sideways: the requested direction
])
def test_ego_lane_change_in_progress(lat, lat_speed, requested, expected):
    ego = observe({"ego": r("e0", 100.0)}, ego=reading(lat=lat, lat_speed=lat_speed, requested=requested)).ego
    assert (ego.lane_change_in_progress, ego.lane_change_direction) == expected
    assert ego.desired_speed == 10.0 and ego.length == 5.0 and ego.width == 1.8


def test_perception_range_is_the_sensor_range_less_half_the_longest_vehicle():
    assert perception_range(80.0) == 80.0 - 14.5 / 2  # the longest driver type is 14.5 m
    for blind in (5.0, 14.5 / 2, 7.5, 7.99, math.nan):  # (almost) no range, or 0 = "unknown" (review s9/install F1)
        with pytest.raises(ValueError, match="sensor_range must be >= 8 m"):  # the bridge's bound (review s9/diff L8)
            perception_range(blind)
    assert perception_range(8.0) == 0.75
    assert observe({"ego": r("e0", 100.0)}).perception_range == 72.75


def test_positions_come_from_the_callback_only_for_listed_vehicles():
    calls = []

    def centre_xy(vid, length):
        calls.append((vid, length))
        return 1.0, 2.0

    scene = observe({"ego": r("e0", 100.0), "near": r("e0", 120.0), "far": r("e2", 100.0)}, centre_xy=centre_xy)
    assert calls == [("near", 5.0)] and [(v.x, v.y) for v in scene.vehicles] == [(1.0, 2.0)]


def test_bad_results_are_reported():
    sensor = RingSensor(HIGHWAY, 80.0)
    with pytest.raises(ValueError, match="lack the ego"):
        sensor.scene({"v": r("e0", 1.0)}, {"v": CAR}, reading(), 0.0)
    with pytest.raises(ValueError, match=r"no VehicleInfo for the vehicles \['v'\]"):
        sensor.scene({"ego": r("e0", 1.0), "v": r("e0", 5.0)}, {"ego": CAR}, reading(), 0.0)
    with pytest.raises(ValueError, match="road ':j0_0' is not one of the ring's edges"):
        sensor.scene({"ego": r("e0", 1.0), "v": r(":j0_0", 5.0)}, {"ego": CAR, "v": CAR}, reading(), 0.0)
