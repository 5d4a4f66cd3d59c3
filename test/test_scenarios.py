"""Scenario generation (network geometry, signs), driver types and the a-priori placement."""
from __future__ import annotations

import math

import numpy as np
import pytest

from scene_decider.scene import SignKind, VehicleClass
from sumo_bridge import driver_types as dt
from sumo_bridge import scenarios as sc


@pytest.fixture(scope="module", autouse=True)
def _cache(sumo_cache):
    """Generated SUMO networks go to a per-module temporary cache (conftest.sumo_cache)."""


def _net(spec):
    import sumolib

    return sumolib.net.readNet(str(sc.build_scenario(spec).net))


def test_highway_ring_geometry():
    net = _net(sc.HIGHWAY)
    edges = {e.getID(): e for e in net.getEdges()}
    assert sorted(edges) == ["e0", "e1", "e2", "e3"]
    assert sum(e.getLength() for e in edges.values()) == pytest.approx(1000.0)
    for e in edges.values():
        assert e.getLaneNumber() == 3
        for lane in e.getLanes():
            assert lane.getLength() == pytest.approx(250.0)
            (con,) = lane.getOutgoing()  # every lane continues straight on the same index
            assert con.getToLane().getIndex() == lane.getIndex()
    # a closed ring: e0 -> e1 -> e2 -> e3 -> e0
    for k in range(4):
        nxt = {c.getToLane().getEdge().getID() for lane in edges[f"e{k}"].getLanes() for c in lane.getOutgoing()}
        assert nxt == {f"e{(k + 1) % 4}"}


def test_fast_lanes_only_on_two_sections_and_dead_ends():
    net = _net(sc.FAST_LANES)
    lanes = {e.getID(): e.getLaneNumber() for e in net.getEdges()}
    assert lanes == {"e0": 3, "e1": 4, "e2": 3, "e3": 4}
    for edge in ("e1", "e3"):
        fast = net.getEdge(edge).getLanes()[3]
        assert fast.getLength() == pytest.approx(250.0)
        assert fast.getOutgoing() == []  # a real dead end
        assert fast.getIncoming() == []  # entered only by a lane change
    # the base lanes keep their lateral position where the fast lane is added (fast lane on the left/inside)
    r0 = [math.hypot(*net.getEdge("e0").getLanes()[i].getShape()[-1]) for i in range(3)]
    r1 = [math.hypot(*net.getEdge("e1").getLanes()[i].getShape()[0]) for i in range(4)]
    assert r1[:3] == pytest.approx(r0, abs=0.5)
    assert r1[3] < r1[2]
    # sections and signs 200 m before every start and end
    assert [(f.start, f.end) for f in sc.FAST_LANES.fast_lanes] == [(250.0, 500.0), (750.0, 1000.0)]
    signs = {(s.kind, s.position) for s in sc.FAST_LANES.signs}
    assert signs == {(SignKind.LANE_STARTS, 50.0), (SignKind.LANE_ENDS, 300.0),
                     (SignKind.LANE_STARTS, 550.0), (SignKind.LANE_ENDS, 800.0)}
    assert all(s.distance == 200.0 and s.lane_index == 3 for s in sc.FAST_LANES.signs)
    assert sc.HIGHWAY.signs == () and sc.HIGHWAY.fast_lanes == ()


def test_build_is_cached_and_rebuilt_on_change(tmp_path):
    a = sc.build_scenario(sc.HIGHWAY, tmp_path)
    mtime = a.net.stat().st_mtime_ns
    assert sc.build_scenario(sc.HIGHWAY, tmp_path).net.stat().st_mtime_ns == mtime
    from dataclasses import replace

    b = sc.build_scenario(replace(sc.HIGHWAY, speed_limit=20.0), tmp_path)
    assert b.directory != a.directory and b.net.is_file()


def test_unknown_scenario_names_choices():
    with pytest.raises(ValueError, match="fast_lanes"):
        sc.get_scenario("autobahn")


def test_driver_type_sampling_statistics():
    rng = np.random.default_rng(123)
    n = 20000
    params = dt.sample_traffic(rng, n, dt.FAST_LANES_MIX)
    counts = dt.type_counts(params)
    assert counts["agent"] == 0
    expected = dt.FAST_LANES_MIX.probabilities()
    assert expected["truck"] == pytest.approx(0.10) and expected["motorcycle"] == pytest.approx(0.05)
    for name, p in expected.items():
        sigma = math.sqrt(n * p * (1 - p))
        assert abs(counts[name] - n * p) < 4 * sigma, name
    for name in ("passenger1", "passenger2", "passenger3", "truck", "motorcycle"):
        t = dt.DRIVER_TYPES[name]
        sub = [p for p in params if p.driver_type == name]
        speeds = np.array([p.max_speed for p in sub])
        lengths = np.array([p.length for p in sub])
        gains = np.array([p.lc_speed_gain for p in sub])
        for values, (lo, hi) in ((speeds, t.max_speed), (lengths, t.length), (gains, t.lc_speed_gain)):
            assert lo <= values.min() and values.max() <= hi
            # uniform: mean at the midpoint, standard deviation (hi - lo) / sqrt(12)
            assert values.mean() == pytest.approx((lo + hi) / 2, abs=4 * (hi - lo) / math.sqrt(12 * len(sub)))
            assert values.std() == pytest.approx((hi - lo) / math.sqrt(12), rel=0.05)
        assert all(p.lc_cooperative == t.lc_cooperative and p.accel == t.accel and p.decel == t.decel for p in sub)
    assert {p.vehicle_class for p in params} == {VehicleClass.CAR, VehicleClass.TRUCK, VehicleClass.MOTORCYCLE}
    # the table of method.md
    assert (dt.TRUCK.accel, dt.TRUCK.decel, dt.MOTORCYCLE.accel, dt.MOTORCYCLE.decel) == (1.3, 2.25, 3.0, 5.0)
    assert (dt.PASSENGER_1.lc_cooperative, dt.PASSENGER_2.lc_cooperative, dt.PASSENGER_3.lc_cooperative) == (0.2, 1.0, 0.8)
    agent = dt.sample_vehicle(rng, dt.AGENT)
    assert (agent.max_speed, agent.length, agent.accel, agent.decel) == (10.0, 4.5, 2.6, 4.5)
    assert dt.type_counts(dt.sample_traffic(rng, 500, dt.HIGHWAY_MIX))["truck"] == 0


def test_vtype_carries_method_settings():
    p = dt.sample_vehicle(np.random.default_rng(0), "truck")
    xml = dt.vtype_xml("t", p)
    for attr in ('tau="0.5"', 'minGap="2.0"', 'lcKeepRight="0.0"', 'laneChangeModel="LC2013"', 'speedDev="0"',
                 'speedFactor="1"', 'lcCooperative="0.4"', 'vClass="truck"'):
        assert attr in xml


@pytest.mark.parametrize("spec", [sc.HIGHWAY, sc.FAST_LANES], ids=lambda s: s.name)
def test_placement_is_a_function_of_the_seed(spec):
    a, b = sc.sample_placement(spec, 11), sc.sample_placement(spec, 11)
    assert a == b
    assert sc.sample_placement(spec, 12) != a
    lo, hi = spec.n_range
    ns = [len(sc.sample_placement(spec, s).traffic) for s in range(200)]
    assert lo <= min(ns) and max(ns) <= hi and len(set(ns)) > 10
    # n has its own random stream: asking for the drawn n explicitly gives the same placement
    assert sc.sample_placement(spec, 11, len(a.traffic)) == a
    # only n changes: the ego and the first vehicles stay where they are, with their values
    small, big = sc.sample_placement(spec, 5, 30), sc.sample_placement(spec, 5, 60)
    assert small.ego == big.ego and small.traffic == big.traffic[:30] and small.sumo_seed == big.sumo_seed


@pytest.mark.parametrize("seed", range(5))
def test_placement_has_no_overlaps_and_uses_base_lanes(seed):
    spec = sc.FAST_LANES
    p = sc.sample_placement(spec, seed, 90)
    assert p.ego.id == "ego" and p.ego.params.driver_type == "agent"
    by_lane: dict[int, list] = {}
    for v in p.vehicles:
        assert 0 <= v.lane_index < spec.base_lanes
        by_lane.setdefault(v.lane_index, []).append(v)
        k, front = v.edge_and_front(spec)
        assert v.params.length <= front <= spec.edge_length  # the whole vehicle on one edge
    for vs in by_lane.values():
        vs.sort(key=lambda v: v.position)
        for a, b in zip(vs, vs[1:] + vs[:1]):
            gap = (b.position - b.params.length / 2 - (a.position + a.params.length / 2)) % spec.ring_length
            assert gap >= dt.MIN_GAP - 1e-9
    with pytest.raises(ValueError, match="n_vehicles"):
        sc.sample_placement(spec, seed, 500)


def test_no_vehicle_ever_reaches_the_end_of_its_route(monkeypatch):
    """The routes of ROUTE_REPEAT laps ended (ego's after ~24,500 s: the bridge failed with "Vehicle 'ego' is
    not known", traffic left from ~18,900 s on; review s9/install F2). With 2 laps they would end after ~167 s;
    the simulation renews every route in time, so all vehicles stay, run after run."""
    from sumo_bridge.sim import SumoSimulation

    monkeypatch.setattr(sc, "ROUTE_REPEAT", 2)
    guaranteed = sc.route_time_guaranteed(sc.FAST_LANES)
    assert guaranteed == pytest.approx((2000.0 - 250.0) / 13.89)
    with SumoSimulation("fast_lanes") as sim:
        for episode in range(2):
            sim.reset(seed=episode, n_vehicles=30, warmup=0.0)
            ids = set(sim.api.vehicle.getIDList())
            assert len(ids) == 31 and sim.route_renewals == 0
            driven = sim.scene().ego.s
            for _ in range(400):  # 800 s: > 4 times what a 2-lap route allows
                sim.step(0)
                assert set(sim.api.vehicle.getIDList()) == ids, sim.time
            assert sim.scene().ego.s - driven > 2000.0, sim.scene().ego  # the ego drove more than its route
            assert sim.route_renewals == 800.0 // (guaranteed / 2)


def test_episodes_the_project_runs_never_renew_a_route():
    """Every collected or evaluated episode (<= 300 s after a warm-up of <= 3600 s) keeps SUMO's routes from
    the files untouched, so those simulations are what they were before route renewal existed."""
    assert sc.route_time_guaranteed(sc.FAST_LANES) / 2 > 3600.0 + 300.0
    assert sc.route_time_guaranteed(sc.HIGHWAY) / 2 > 3600.0 + 300.0
    assert sc.ring_route(sc.HIGHWAY, "e2")[:5] == ["e2", "e3", "e0", "e1", "e2"]
    assert len(sc.ring_route(sc.HIGHWAY, "e2")) == 4 * sc.ROUTE_REPEAT
