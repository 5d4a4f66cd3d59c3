"""The Cartesian adapter of docs/integration.md: map matching, lane order, curvilinear s, messages."""
import math

import numpy as np
import pytest

from scene_decider.integration.cartesian import (
    CartesianAdapter,
    EgoPose,
    MapLane,
    MapSign,
    TrackedObject,
    left_counted_to_ours,
)
from scene_decider.integration.horizon import required_range, table
from scene_decider.scene import SignKind, VehicleClass


def straight_map():
    """Three lanes along +x, numbered from the LEFT as many datasets do (L0 leftmost, y = +3.5);
    a fourth, right lane (R) begins at x = 300 and ends at x = 500."""
    lanes = [MapLane(f"L{k}", [(0.0, 3.5 * (1 - k)), (1000.0, 3.5 * (1 - k))], speed_limit=30.0) for k in range(3)]
    lanes.append(MapLane("R", [(300.0, -7.0), (500.0, -7.0)], speed_limit=25.0, ends=True))
    return CartesianAdapter(lanes, perception_range=100.0)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, None])
def test_a_perception_range_that_would_read_unknown_is_refused(bad):
    """0 in the Scene means 'unknown' (the gate then assumes its horizon): an adapter never states it."""
    lane = MapLane("L0", [(0.0, 0.0), (100.0, 0.0)], speed_limit=30.0)
    with pytest.raises(ValueError, match="perception_range must be a finite number of metres > 0"):
        CartesianAdapter([lane], perception_range=bad)


def test_lane_order_is_geometric_with_lane_0_rightmost():
    a = straight_map()
    assert [a.lane_index(i) for i in ("R", "L2", "L1", "L0")] == [0, 1, 2, 3]
    assert left_counted_to_ours(0, 3) == 2 and left_counted_to_ours(2, 3) == 0
    with pytest.raises(ValueError):
        left_counted_to_ours(3, 3)


def test_objects_become_vehicles_in_the_road_frame():
    a = straight_map()
    ego = EgoPose(x=250.0, y=0.2, speed=20.0, desired_speed=30.0)
    objects = [TrackedObject("lead", 290.0, 0.6, 18.0, 1.0, 4.6),  # own lane, drifting left at 1 m/s
               TrackedObject("left", 240.0, 3.4, 25.0, 0.0, 4.4, vehicle_class=VehicleClass.MOTORCYCLE),
               TrackedObject("reverse", 230.0, -3.5, -0.3, 0.0, 4.5),  # sensor noise: along-lane speed < 0
               TrackedObject("offroad", 260.0, 12.0, 20.0, 0.0, 4.5),  # on no lane
               TrackedObject("far", 400.0, 0.0, 20.0, 0.0, 4.5),  # beyond the 100 m range
               TrackedObject("edge", 148.0, 0.0, 20.0, 0.0, 4.5)]  # centre 102 m behind, its front 99.75 m
    r = a.scene(12.5, ego, objects)
    s = r.scene
    assert s.frame_id == "road" and s.stamp == 12.5
    assert (s.ego.s, s.ego.lane_index, s.ego.speed) == (pytest.approx(250.0), 2, 20.0)
    v = {x.id: x for x in s.vehicles}
    assert set(v) == {"lead", "left", "reverse", "edge"} and sorted(r.dropped) == ["far", "offroad"]
    assert r.clamped_speeds == ["reverse"] and v["reverse"].speed == 0.0 and v["reverse"].lane_index == 1
    assert v["lead"].s == pytest.approx(290.0) and v["lead"].lane_index == 2 and v["lead"].speed == pytest.approx(18.0)
    assert v["left"].lane_index == 3 and v["left"].vehicle_class == VehicleClass.MOTORCYCLE
    if hasattr(v["lead"], "lateral_velocity"):
        assert v["lead"].lateral_velocity == pytest.approx(1.0)
    assert (v["lead"].x, v["lead"].y) == (290.0, 0.6)
    # lanes at the ego: the right lane begins 50 m ahead and ends 250 m ahead
    lanes = {ln.index: ln for ln in s.lanes}
    assert sorted(lanes) == [0, 1, 2, 3]
    assert not lanes[0].passable and lanes[0].distance_to_start == pytest.approx(50.0)
    assert lanes[0].distance_to_end == pytest.approx(250.0) and lanes[0].speed_limit == 25.0
    assert lanes[2].passable and lanes[2].distance_to_start == 0.0 and lanes[2].distance_to_end is None
    # once past x = 500 the ended lane is gone
    later = a.scene(13.0, EgoPose(x=600.0, y=0.0, speed=20.0, desired_speed=30.0), []).scene
    assert sorted(ln.index for ln in later.lanes) == [1, 2, 3]
    with pytest.raises(ValueError, match="on no lane"):
        a.scene(0.0, EgoPose(x=100.0, y=20.0, speed=1.0, desired_speed=10.0), [])


def test_curved_road_uses_arc_length_and_the_left_normal():
    """A 90-degree left curve of radius 200 m (the inner lane is the LEFT lane, to the centre's side)."""
    def arc(radius, n=2000):
        return [(radius * math.sin(t), 200.0 - radius * math.cos(t)) for t in np.linspace(0, math.pi / 2, n)]

    a = CartesianAdapter([MapLane("outer", arc(201.75)), MapLane("inner", arc(198.25))], reference=arc(200.0))
    assert (a.lane_index("outer"), a.lane_index("inner")) == (0, 1)
    theta = 0.3  # [rad] along the curve: s = 200 * 0.3 = 60 m
    ego = EgoPose(x=201.75 * math.sin(theta), y=200 - 201.75 * math.cos(theta), speed=10.0, desired_speed=10.0)
    t2 = 0.45
    tangent = (math.cos(t2), math.sin(t2))
    obj = TrackedObject("o", 198.25 * math.sin(t2), 200 - 198.25 * math.cos(t2), 12 * tangent[0] - 0.5 * tangent[1],
                        12 * tangent[1] + 0.5 * tangent[0], 4.5)
    s = a.scene(0.0, ego, [obj]).scene
    assert s.ego.s == pytest.approx(60.0, abs=0.05) and s.ego.lane_index == 0
    (v,) = s.vehicles
    assert v.s == pytest.approx(90.0, abs=0.05) and v.lane_index == 1 and v.speed == pytest.approx(12.0, abs=1e-3)
    if hasattr(v, "lateral_velocity"):
        assert v.lateral_velocity == pytest.approx(0.5, abs=0.01)  # polyline tangent


def test_adapter_scene_goes_through_the_messages_the_policy_and_the_gate():
    from scene_decider.nodes.convert import scene_from_messages, scene_to_messages
    from scene_decider.policy import load
    from scene_decider.safety.rss import Proposal, Reason, gate_decision

    a = straight_map()
    signs = [MapSign("ends", SignKind.LANE_ENDS, 300.0, -9.0, "R", distance=200.0)]
    r = a.scene(5.0, EgoPose(x=320.0, y=-7.1, speed=20.0, desired_speed=30.0),
                [TrackedObject("x", 340.0, -3.6, 22.0, 0.0, 4.5)], signs)
    back = scene_from_messages(*scene_to_messages(r.scene))
    assert back == r.scene and back.signs[0].s == pytest.approx(300.0) and back.signs[0].lane_index == 0
    from pathlib import Path

    import scene_decider.policy as pm
    pol = load(Path(pm.__file__).parent / "policies" / "deepscene_q_fast_lanes")
    action, q = pol(back)
    assert action in (0, 1, 2) and np.all(np.isfinite(q))
    # the gate judges the adapter's scene: a left change with the "x" car 20 m ahead on lane 1 is unsafe
    result = gate_decision(back, Proposal(action=1, stamp=5.0), now=5.0)
    assert not result.approved and result.reason == Reason.UNSAFE_LEADER and "x" in result.text


def test_required_range_table():
    from scene_decider.integration.horizon import SUMO_DYNAMICS
    from scene_decider.safety.rss import RssParams

    r = required_range(20.0, 25.0, RssParams(ego=SUMO_DYNAMICS, other=SUMO_DYNAMICS))
    # ego at 20 m/s: 20 * 0.5 + 2.6 * 0.125 + 21.3^2 / 9 - 0 = 60.74 m, plus half the ego
    assert r.ahead == pytest.approx(2.25 + 20 * 0.5 + 0.5 * 2.6 * 0.25 + (20 + 1.3) ** 2 / 9.0, rel=1e-9)
    assert "| 36 | 43.2 |" in table()
