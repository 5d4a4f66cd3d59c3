"""Messages <-> Scene conversion (no DDS): lossless round trips and validation naming the field."""
from __future__ import annotations

import math

import pytest
from scene_decider_msgs.msg import LaneChangeCommand, TrafficSign, Vehicle

from scene_decider.nodes.convert import (InputError, command_msg, scene_from_messages, scene_to_messages,
                                         seconds_to_stamp, stamp_to_seconds)
from scene_decider.nodes.sync import SceneSynchronizer
from scene_decider.scene import EgoState, Lane, Scene, SignKind, TrafficSign as SceneSign, Vehicle as SceneVehicle
from scene_decider.scene import VehicleClass


def full_scene(stamp: float = 1234.5) -> Scene:
    """A scene that uses every field and every optional value (set and unset)."""
    return Scene(
        stamp=stamp,
        ego=EgoState(s=1003.25, lane_index=2, speed=9.125, desired_speed=10.0, length=4.5, width=1.75,
                     lane_change_in_progress=True, lane_change_direction=-1),
        vehicles=(SceneVehicle("v001", VehicleClass.TRUCK, 1040.0625, 1, 3.5, 12.75, 2.5, x=-12.5, y=400.125),
                  SceneVehicle("v002", VehicleClass.MOTORCYCLE, 960.5, 3, 10.25, 2.25, 0.8, lateral_velocity=-0.75,
                               lane_change_direction=-1),
                  SceneVehicle("v003", VehicleClass.UNKNOWN, 1000.0, 0, 0.0, 4.0, 1.8, x=0.0, y=0.0),
                  SceneVehicle("v004", VehicleClass.CAR, 1079.999, 2, 7.0, 4.4, 1.8)),
        lanes=(Lane(0, True), Lane(1, True, 0.0, None, 13.89), Lane(2, True, 0.0, 123.5, 12.0),
               Lane(3, False, 87.25, 337.25, 13.89)),
        signs=(SceneSign("fast0_start", SignKind.LANE_STARTS, 1050.0, 3, 200.0),
               SceneSign("limit", SignKind.SPEED_LIMIT, 1070.0, 1, 0.0, 11.11)),
        frame_id="road", perception_range=71.75)


def msgs_of(scene: Scene) -> dict:
    return scene_to_messages(scene)._asdict()


def test_round_trip_is_lossless():
    scene = full_scene()
    back = scene_from_messages(*scene_to_messages(scene))
    assert back == scene


@pytest.mark.parametrize("stamp", [0.0, 0.5, 12.3, 1797161804.25, 1797161804.123456789, 86400.000000001])
def test_stamps_round_trip_to_the_nanosecond(stamp):
    t = seconds_to_stamp(stamp)
    assert 0 <= t.nanosec < 1_000_000_000
    assert abs(stamp_to_seconds(t) - stamp) <= 1e-9 + abs(stamp) * 2 ** -52
    assert stamp_to_seconds(seconds_to_stamp(stamp_to_seconds(t))) == stamp_to_seconds(t)


def test_simulation_stamps_round_trip_exactly():
    for k in range(2000):
        stamp = k * 0.5
        assert stamp_to_seconds(seconds_to_stamp(stamp)) == stamp


def test_optional_fields_map_to_flags():
    m = msgs_of(full_scene())
    v = m["vehicles"].vehicles
    assert (v[0].has_xy, v[0].x, v[0].y) == (True, -12.5, 400.125)
    assert (v[1].has_xy, v[1].x) == (False, 0.0)
    lanes = m["lanes"].lanes
    assert (lanes[0].end_known, lanes[2].end_known, lanes[2].distance_to_end) == (False, True, 123.5)
    assert all(x.header.frame_id == "road" for x in m.values())


def test_any_frame_accepted_when_not_configured_but_all_must_agree():
    scene = full_scene()
    m = msgs_of(scene)
    for x in m.values():
        x.header.frame_id = "map"
    assert scene_from_messages(**m, frame_id=None).frame_id == "map"
    m["ego"].header.frame_id = "odom"
    with pytest.raises(InputError, match=r"ego.header.frame_id is 'odom', expected 'map'"):
        scene_from_messages(**m, frame_id=None)


def _set(path: str, value):
    def mutate(m):
        topic, rest = path.split(".", 1)
        obj = m[topic]
        parts = rest.split(".")
        for p in parts[:-1]:
            obj = obj[int(p)] if p.isdigit() else getattr(obj, p)
        setattr(obj, parts[-1], value)
    return mutate


@pytest.mark.parametrize("path,value,match", [
    ("vehicles.vehicles.0.s", math.nan, r"vehicles\[0\]\.s must be finite"),
    ("vehicles.vehicles.1.speed", math.inf, r"vehicles\[1\]\.speed must be finite"),
    ("vehicles.vehicles.1.speed", -0.5, r"vehicles\[1\]\.speed must be >= 0 \(noise down to -0.1 m/s"),
    ("vehicles.vehicles.1.speed", 1e300, r"vehicles\[1\]\.speed must be in \[0, 150\]"),
    ("vehicles.vehicles.1.lateral_velocity", math.nan, r"vehicles\[1\]\.lateral_velocity must be finite"),
    ("vehicles.vehicles.1.lane_change_direction", 5, r"vehicles\[1\]\.lane_change_direction must be -1, 0 or"),
    ("vehicles.perception_range", -1.0, r"vehicles\.perception_range must be >= 0"),
    ("vehicles.header.stamp.nanosec", 1_500_000_000, r"vehicles\.header\.stamp\.nanosec 1500000000 is not in"),
    ("ego.s", 1e300, r"ego\.s must be in"),
    ("vehicles.vehicles.2.length", -4.0, r"vehicles\[2\]\.length must be > 0"),
    ("vehicles.vehicles.2.width", 0.0, r"vehicles\[2\]\.width must be > 0"),
    ("vehicles.vehicles.0.x", -math.inf, r"vehicles\[0\]\.x must be finite"),
    ("vehicles.vehicles.3.vehicle_class", 7, r"vehicles\[3\]\.vehicle_class 7 is unknown"),
    ("vehicles.vehicles.3.lane_index", -1, r"vehicles\[3\]\.lane_index must be >= 0"),
    ("vehicles.vehicles.3.id", "v001", r"vehicles\[3\]: duplicate 'v001'"),
    ("lanes.lanes.2.distance_to_end", math.nan, r"lanes\[2\]\.distance_to_end must be finite"),
    ("lanes.lanes.3.distance_to_start", -1.0, r"lanes\[3\]\.distance_to_start must be >= 0"),
    ("lanes.lanes.1.speed_limit", 0.0, r"lanes\[1\]\.speed_limit must be > 0"),
    ("lanes.lanes.1.index", 0, r"lanes\[1\]: duplicate 0"),
    ("signs.signs.0.kind", 9, r"signs\[0\]\.kind 9 is unknown"),
    ("signs.signs.1.value", math.inf, r"signs\[1\]\.value must be finite"),
    ("signs.signs.1.distance", -3.0, r"signs\[1\]\.distance must be >= 0"),
    ("ego.speed", math.nan, r"ego\.speed must be finite"),
    ("ego.desired_speed", 0.0, r"ego\.desired_speed must be > 0"),
    ("ego.length", -4.5, r"ego\.length must be > 0"),
    ("ego.lane_change_direction", 2, r"ego\.lane_change_direction must be -1, 0 or \+1"),
    ("ego.lane_index", 7, r"ego\.lane_index 7 is not in lanes"),
    ("vehicles.header.frame_id", "map", r"vehicles\.header\.frame_id is 'map', expected 'road'"),
    ("signs.header.frame_id", "", r"signs\.header\.frame_id is '', expected 'road'"),
])
def test_bad_fields_raise_naming_the_field(path, value, match):
    m = msgs_of(full_scene())
    _set(path, value)(m)
    with pytest.raises(InputError, match=match):
        scene_from_messages(**m)


def test_empty_lanes_are_invalid_but_empty_object_lists_are_a_scene():
    m = msgs_of(full_scene())
    m["vehicles"].vehicles = []
    m["signs"].signs = []
    scene = scene_from_messages(**m)
    assert scene.vehicles == () and scene.signs == ()
    m["lanes"].lanes = []
    with pytest.raises(InputError, match=r"ego.lane_index 2 is not in lanes \(indices \[\]\)"):
        scene_from_messages(**m)


def test_too_many_objects():
    m = msgs_of(full_scene())
    m["vehicles"].vehicles = [Vehicle(id=f"x{i}", vehicle_class=1, s=float(i), lane_index=0, speed=1.0, length=4.0,
                                      width=1.8) for i in range(10_000)]
    with pytest.raises(InputError, match=r"10000 vehicles \+ 4 lanes \+ 2 signs = 10006 objects exceed the limit "
                                         r"of 1000"):
        scene_from_messages(**m)
    assert len(scene_from_messages(**m, max_objects=20_000).vehicles) == 10_000


def test_message_constants_match_scene_enums():
    assert {c.value for c in VehicleClass} == {Vehicle.CLASS_UNKNOWN, Vehicle.CLASS_CAR, Vehicle.CLASS_TRUCK,
                                               Vehicle.CLASS_MOTORCYCLE}
    assert [k.value for k in SignKind] == [TrafficSign.KIND_UNKNOWN, TrafficSign.KIND_LANE_STARTS,
                                           TrafficSign.KIND_LANE_ENDS, TrafficSign.KIND_SPEED_LIMIT]


def test_command_msg_fields():
    cmd = command_msg(LaneChangeCommand.LEFT, seconds_to_stamp(3.5), "/decider", q_values=[0.1, 0.9, -0.2],
                      confidence=0.5)
    assert (cmd.action, cmd.proposed_action, cmd.approved, cmd.reason) == (1, 1, False, 0)
    assert list(cmd.q_values) == pytest.approx([0.1, 0.9, -0.2])
    assert stamp_to_seconds(cmd.header.stamp) == 3.5 and cmd.header.frame_id == "road"


# ------------------------------------------------------------------------------ synchronizer

def test_sync_matches_by_stamp_in_any_order_and_flags_reordered_sets():
    sync = SceneSynchronizer(tolerance_ns=0)
    a, b = msgs_of(full_scene(10.0)), msgs_of(full_scene(9.0))
    assert sync.add("ego", a["ego"], 1) is None
    assert sync.add("lanes", a["lanes"], 2) is None
    assert sync.add("vehicles", b["vehicles"], 3) is None  # a different stamp does not complete stamp 10
    assert sync.add("signs", a["signs"], 4) is None
    m = sync.add("vehicles", a["vehicles"], 5)
    assert m is not None and m.stamp_ns == 10_000_000_000 and not m.reordered and m.completed_ns == 5
    assert m.messages.ego is a["ego"] and m.messages.vehicles is a["vehicles"]
    # messages older than a matched set were dropped with it (b's vehicles); an older set that arrives
    # afterwards completes and is returned, flagged
    for t in ("lanes", "signs", "ego"):
        assert sync.add(t, b[t], 6) is None
    m = sync.add("vehicles", b["vehicles"], 7)
    assert m is not None and m.reordered and m.previous_ns == 10_000_000_000 and m.stamp_ns == 9_000_000_000
    assert sync.last_stamp_ns == 10_000_000_000


def test_sync_tolerance():
    sync = SceneSynchronizer(tolerance_ns=5_000_000)
    a = msgs_of(full_scene(10.0))
    a["ego"].header.stamp = seconds_to_stamp(10.004)
    for t in ("vehicles", "lanes", "signs"):
        assert sync.add(t, a[t], 0) is None
    m = sync.add("ego", a["ego"], 0)
    assert m is not None and m.stamp_ns == 10_000_000_000
    sync = SceneSynchronizer(tolerance_ns=1_000_000)
    for t in ("vehicles", "lanes", "signs", "ego"):
        assert sync.add(t, a[t], 0) is None
    assert sync.missing_since(None) == []
    assert sync.missing_since(0) == ["vehicles", "lanes", "signs", "ego"]
    sync.add("lanes", a["lanes"], 5)
    assert sync.missing_since(0) == ["vehicles", "signs", "ego"]
    assert SceneSynchronizer().missing_since(None) == ["vehicles", "lanes", "signs", "ego"]


def test_small_negative_speeds_are_clamped_and_noted():
    m = msgs_of(full_scene())
    m["vehicles"].vehicles[1].speed = -0.01
    m["ego"].speed = -0.1
    noted: list[str] = []
    scene = scene_from_messages(**m, clamped=noted)
    assert scene.vehicles[1].speed == 0.0 and scene.ego.speed == 0.0
    assert len(noted) == 2 and "vehicles[1].speed -0.01 clamped to 0" in noted[1]
    m["ego"].speed = -0.1000001
    with pytest.raises(InputError, match="ego.speed must be >= 0"):
        scene_from_messages(**m)
    m["ego"].speed = -0.3
    assert scene_from_messages(**m, negative_speed_tolerance=0.5).ego.speed == 0.0


def test_scene_from_node_inputs_reads_the_three_input_parameters():
    """The decider's and the gate's one scene builder: "" frame_id accepts any common frame,
    max_objects and negative_speed_tolerance come from the node's parameters."""
    from scene_decider.nodes.convert import scene_from_node_inputs

    def messages(scene):
        m = scene_to_messages(scene)
        return (m.vehicles, m.lanes, m.signs, m.ego)

    params = {"frame_id": "", "max_objects": 100, "negative_speed_tolerance": 0.5}
    scene = full_scene()
    msgs = messages(scene)
    for x in msgs:
        x.header.frame_id = "map"
    assert scene_from_node_inputs(msgs, params.__getitem__) == scene_from_messages(*msgs, frame_id=None)
    with pytest.raises(InputError, match="road"):
        scene_from_node_inputs(msgs, {**params, "frame_id": "road"}.__getitem__)
    with pytest.raises(InputError, match="10 objects"):
        scene_from_node_inputs(msgs, {**params, "max_objects": 9}.__getitem__)
    msgs[0].vehicles[0].speed = -0.25
    clamped: list[str] = []
    assert scene_from_node_inputs(msgs, params.__getitem__, clamped).vehicles[0].speed == 0.0 and len(clamped) == 1
    with pytest.raises(InputError, match="speed"):
        scene_from_node_inputs(msgs, {**params, "negative_speed_tolerance": 0.1}.__getitem__)
