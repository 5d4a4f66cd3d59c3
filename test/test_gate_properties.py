"""Property-based test of the pure safety gate against an RSS oracle written here, independently.

The oracle (``oracle``) re-derives the gate's decision from the RSS definition in exact rational
arithmetic (``fractions.Fraction`` of the very floats the gate sees), without importing any formula
from ``scene_decider.safety.rss``. Properties, over generated scenes and proposals:

* soundness: whenever the oracle rejects, the gate rejects (no tolerance at all);
* exactness: when every distance comparison the oracle made is decided by more than 1e-4 m, the gate
  agrees on approved and on the reason;
* malformed input (NaN, inf, huge, negative, non-positive lengths, duplicates, unknown enums,
  malformed proposals, future stamps) is rejected with INVALID_INPUT / STALE_*, never raises.

Generated boundaries: gaps at / just below / just above the RSS distance, side by side, several
vehicles on the target lane with the unsafe one not the nearest, lanes 0 and 2 only, the ego on
the edge lanes, vehicles on lanes that do not exist, duplicated lane indices, vehicles changing
into the target lane, input ages up to and beyond max_input_age, short perception ranges, dead ends.

Examples per property: ``GATE_PROPERTY_EXAMPLES`` (default 300 in the suite);
``bench/gate_properties.py`` runs >= 100,000.
"""
from __future__ import annotations

import dataclasses
import math
import os
from fractions import Fraction as F

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scene_decider.safety.rss import LongitudinalDynamics, Proposal, Reason, RssParams, gate_decision
from scene_decider.scene import Action, EgoState, Lane, Scene, Vehicle, VehicleClass

EXAMPLES = int(os.environ.get("GATE_PROPERTY_EXAMPLES", "300"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 1000, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
BAND = F(1, 10_000)  # [m] comparisons closer than this may go either way (the gate then rejects, see soundness)
NOW = 1000.0


# ----------------------------------------------------------------------------------------- the oracle

class Verdict:
    def __init__(self) -> None:
        self.slack = None  # smallest |have - need| over the distance comparisons made [m], exact

    def need(self, have: F, need: F) -> bool:
        d = abs(have - need)
        self.slack = d if self.slack is None else min(self.slack, d)
        return have >= need


def worst_case_stop(v: F, dyn: LongitudinalDynamics, age: F) -> F:
    """Distance a rear vehicle covers until it stands: accelerates (capped) for its response time + age,
    then brakes with brake_min. Exact."""
    rho, a = F(dyn.response_time) + age, F(dyn.accel_max)
    cap = max(v, F(dyn.max_speed_on_acceleration))
    if a == 0 or v + a * rho <= cap:
        travelled, v_end = v * rho + a * rho * rho / 2, v + a * rho
    else:
        t_cap = (cap - v) / a
        travelled, v_end = v * t_cap + a * t_cap * t_cap / 2 + cap * (rho - t_cap), cap
    return travelled + v_end * v_end / (2 * F(dyn.brake_min))


def rss_need(v_rear: F, v_front: F, rear: LongitudinalDynamics, front: LongitudinalDynamics, p: RssParams,
             age: F) -> F:
    front_stop = v_front * v_front / (2 * F(front.brake_max))
    return max(worst_case_stop(v_rear, rear, age) - front_stop, F(0), F(p.min_distance))


def oracle(scene: Scene, prop: Proposal, now: float, p: RssParams, last_change: float | None):
    """(approved, reason, verdict) for a valid scene and well-formed, non-future proposal."""
    v = Verdict()
    now_f, stamp = F(now), F(scene.stamp)
    if F(prop.stamp) - now_f > F(p.max_future_stamp):
        return False, Reason.STALE_PROPOSAL, v
    if prop.action == Action.KEEP:
        return True, Reason.NONE, v
    age = now_f - stamp
    if age < -F(p.max_future_stamp) or (p.max_input_age > 0 and age > F(p.max_input_age)):
        return False, Reason.STALE_INPUT, v
    if p.max_proposal_age > 0 and now_f - F(prop.stamp) > F(p.max_proposal_age):
        return False, Reason.STALE_PROPOSAL, v
    ego = scene.ego
    if ego.lane_change_in_progress:
        return False, Reason.CHANGE_IN_PROGRESS, v
    if last_change is not None and now_f - F(last_change) < F(p.min_time_between_changes):
        return False, Reason.CHANGE_IN_PROGRESS, v
    target = ego.lane_index + (1 if prop.action == Action.LEFT else -1)
    lanes = [ln for ln in scene.lanes if ln.index == target]
    if not lanes:
        return False, Reason.NO_TARGET_LANE, v
    lane = lanes[0]
    age = max(age, F(0))
    v_ego = F(ego.speed)
    if not lane.passable or lane.distance_to_start > 0:
        return False, Reason.LANE_NOT_PASSABLE, v
    if lane.distance_to_end is not None and not v.need(
            F(lane.distance_to_end), worst_case_stop(v_ego, p.ego, age) + F(p.min_distance_to_lane_end)):
        return False, Reason.LANE_NOT_PASSABLE, v

    def moves_into_target(x: Vehicle) -> bool:
        if x.lane_index == target:
            return True
        if x.lane_change_direction != 0 and x.lane_index + x.lane_change_direction == target:
            return True
        lat = F(x.lateral_velocity)
        return (lat > F(p.lateral_speed_threshold) and x.lane_index + 1 == target) or \
            (lat < -F(p.lateral_speed_threshold) and x.lane_index - 1 == target)

    ego_front, ego_rear = F(ego.s) + F(ego.length) / 2, F(ego.s) - F(ego.length) / 2
    violations = []  # (distance from the ego, reason)
    for x in scene.vehicles:
        if not moves_into_target(x):
            continue
        if x.s >= ego.s:
            ok = v.need(F(x.s) - F(x.length) / 2 - ego_front, rss_need(v_ego, F(x.speed), p.ego, p.other, p, age))
            reason = Reason.UNSAFE_LEADER
        else:
            ok = v.need(ego_rear - F(x.s) - F(x.length) / 2, rss_need(F(x.speed), v_ego, p.other, p.ego, p, age))
            reason = Reason.UNSAFE_FOLLOWER
        if not ok:
            violations.append((abs(F(x.s) - F(ego.s)), reason))
    if violations:
        return False, min(violations, key=lambda t: t[0])[1], v
    horizon = F(p.perception_horizon)
    if scene.perception_range > 0:
        horizon = min(horizon, F(scene.perception_range))
    room = horizon - F(ego.length) / 2
    if not v.need(room, rss_need(v_ego, F(0), p.ego, p.other, p, age)):
        return False, Reason.BEYOND_HORIZON, v
    unseen = F(p.unseen_speed_factor) * F(lane.speed_limit)
    if not v.need(room, rss_need(unseen, v_ego, p.other, p.ego, p, age)):
        return False, Reason.BEYOND_HORIZON, v
    return True, Reason.NONE, v


# ----------------------------------------------------------------------------------------- strategies

dyn = st.builds(LongitudinalDynamics, accel_max=st.sampled_from([0.0, 1.0, 2.6, 3.5]),
                brake_min=st.sampled_from([2.0, 4.0, 4.5]), brake_max=st.sampled_from([4.5, 8.0]),
                response_time=st.sampled_from([0.0, 0.5, 1.0, 2.0]),
                max_speed_on_acceleration=st.sampled_from([11.0, 20.0, 100.0]))
params_st = st.builds(RssParams, ego=dyn, other=dyn, min_distance=st.sampled_from([0.0, 2.0]),
                      min_distance_to_lane_end=st.sampled_from([0.0, 10.0]),
                      perception_horizon=st.sampled_from([60.0, 80.0, 150.0, 1000.0]),
                      unseen_speed_factor=st.sampled_from([1.0, 1.2]),
                      max_input_age=st.sampled_from([0.0, 0.5]), max_proposal_age=st.sampled_from([0.0, 0.5]))
speed = st.one_of(st.sampled_from([0.0, 5.0, 13.89, 30.0]), st.floats(0.0, 40.0))
LANE_SETS = [(0, 1, 2), (0, 2), (0, 1), (1, 2), (0,), (0, 1, 2, 3)]


@st.composite
def lanes_st(draw, ego_lane: int, indices: tuple[int, ...]):
    out = []
    for i in indices:
        passable = draw(st.booleans()) if draw(st.integers(0, 9)) == 0 else True
        start = draw(st.sampled_from([0.0, 0.0, 0.0, 30.0]))
        end = draw(st.sampled_from([None, None, None, 5.0, 40.0, 300.0]))
        out.append(Lane(i, passable or i == ego_lane, start if i != ego_lane else 0.0, end,
                        draw(st.sampled_from([13.89, 20.0, 33.0]))))
    return tuple(out)


@st.composite
def case(draw):
    """(scene, proposal, now, params, last_change) with boundary placements relative to the exact need."""
    p = draw(params_st)
    indices = draw(st.sampled_from(LANE_SETS))
    ego_lane = draw(st.sampled_from(indices))
    age = draw(st.sampled_from([0.0, 0.0, 0.0, 0.01, 0.3, 0.49, 0.6, -0.03, -0.2]))
    stamp = NOW - age
    ego = EgoState(s=draw(st.sampled_from([0.0, 500.0, 123456.789, 1e8])), lane_index=ego_lane, speed=draw(speed),
                   desired_speed=14.0, length=draw(st.sampled_from([4.5, 12.0])),
                   lane_change_in_progress=draw(st.integers(0, 19)) == 0)
    action = draw(st.sampled_from([Action.LEFT, Action.RIGHT, Action.LEFT, Action.RIGHT, Action.KEEP]))
    target = ego_lane + (1 if action == Action.LEFT else -1)
    vehicles = []
    n = draw(st.integers(0, 5))
    for i in range(n):
        lane = max(0, draw(st.one_of(st.just(target), st.just(target), st.integers(0, 6))))
        v_speed = draw(speed)
        length = draw(st.sampled_from([4.5, 4.5, 16.5]))
        lcd = draw(st.sampled_from([0, 0, 0, -1, 1]))
        lat = draw(st.sampled_from([0.0, 0.0, 0.0, 0.1, -0.1, 0.2, -0.2, 0.5, -0.5, 1.5, -1.5]))
        ahead = draw(st.booleans())
        placement = draw(st.sampled_from(["boundary", "boundary", "free", "side"]))
        a = F(max(age, 0.0))
        if placement == "side":
            ds = F(draw(st.floats(-3.0, 3.0)))
        else:
            if ahead:
                need = rss_need(F(ego.speed), F(v_speed), p.ego, p.other, p, a)
            else:
                need = rss_need(F(v_speed), F(ego.speed), p.other, p.ego, p, a)
            delta = F(draw(st.sampled_from([0.0, 1e-9, -1e-9, 1e-3, -1e-3, 0.5, -0.5]))) if placement == "boundary" \
                else F(draw(st.floats(-60.0, 60.0)))
            dist = F(ego.length) / 2 + need + delta + F(length) / 2
            ds = dist if ahead else -dist
        vehicles.append(Vehicle(f"v{i}", VehicleClass.CAR, float(F(ego.s) + ds), lane, v_speed, length,
                                lateral_velocity=lat, lane_change_direction=lcd))
    scene = Scene(stamp=stamp, ego=ego, vehicles=tuple(vehicles), lanes=draw(lanes_st(ego_lane, indices)),
                  perception_range=draw(st.sampled_from([0.0, 0.0, 40.0, 77.75, 500.0])))
    p_stamp = stamp - draw(st.sampled_from([0.0, 0.0, 0.0, 0.0, 0.2, 0.6]))
    proposal = Proposal(action, p_stamp, q_values=(0.0, 1.0, 0.0), confidence=0.5)
    last_change = draw(st.sampled_from([None, None, None, None, NOW - 1.0, NOW - 2.0, NOW - 5.0]))
    return scene, proposal, NOW, p, last_change


@SETTINGS
@given(case())
def test_gate_is_sound_and_exact_against_the_rss_oracle(c):
    scene, proposal, now, p, last_change = c
    got = gate_decision(scene, proposal, now, p, last_change_stamp=last_change)
    approved, reason, verdict = oracle(scene, proposal, now, p, last_change)
    if not approved:
        assert not got.approved, (reason, got)  # soundness: no tolerance
    if verdict.slack is None or verdict.slack > BAND:
        assert (got.approved, got.reason) == (approved, reason), (got, reason, float(verdict.slack or -1))


# ----------------------------------------------------------------------------------------- malformed input

BAD_FLOATS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1.7976931348623157e308, -1.0, -0.0001]
SCENE_FIELDS = [("ego", "s"), ("ego", "speed"), ("ego", "length"), ("ego", "width"), ("ego", "desired_speed"),
                ("vehicle", "s"), ("vehicle", "speed"), ("vehicle", "length"), ("vehicle", "width"),
                ("vehicle", "lateral_velocity"), ("lane", "distance_to_start"), ("lane", "distance_to_end"),
                ("lane", "speed_limit"), ("scene", "stamp"), ("scene", "perception_range")]
BAD_INTS = [("vehicle", "lane_change_direction", 2), ("vehicle", "lane_index", -1), ("ego", "lane_index", -3),
            ("vehicle", "vehicle_class", 9), ("ego", "lane_change_direction", -2), ("lane", "index", -1)]
# values that are fine for these fields (negative positions, 0 speed, huge distances stay in range)
ALLOWED = {("ego", "s"): (-1.0, -0.0001), ("vehicle", "s"): (-1.0, -0.0001),
           ("vehicle", "lateral_velocity"): (-1.0, -0.0001),
           ("scene", "stamp"): (-1.0, -0.0001)}  # an old stamp, stale only when max_input_age > 0


def _corrupt(scene: Scene, where: str, name: str, value) -> Scene:
    if where == "scene":
        return dataclasses.replace(scene, **{name: value})
    if where == "ego":
        return dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, **{name: value}))
    if where == "vehicle":
        return dataclasses.replace(scene, vehicles=(dataclasses.replace(scene.vehicles[0], **{name: value}),)
                                   + scene.vehicles[1:])
    lanes = list(scene.lanes)
    lanes[-1] = dataclasses.replace(lanes[-1], **{name: value})
    return dataclasses.replace(scene, lanes=tuple(lanes))


@SETTINGS
@given(case(), st.one_of(
    st.tuples(st.sampled_from(SCENE_FIELDS), st.sampled_from(BAD_FLOATS)).filter(
        lambda t: t[1] not in ALLOWED.get(t[0], ())).map(lambda t: (*t[0], t[1])),
    st.sampled_from(BAD_INTS),
    st.just(("duplicate", "lane", None)), st.just(("duplicate", "vehicle", None))))
def test_malformed_scenes_are_invalid_input(c, corruption):
    scene, proposal, now, p, last_change = c
    proposal = dataclasses.replace(proposal, action=Action.LEFT if proposal.action == Action.KEEP else proposal.action,
                                   stamp=now)
    if not scene.vehicles:
        scene = dataclasses.replace(scene, vehicles=(Vehicle("x", VehicleClass.CAR, scene.ego.s + 300, 0, 5.0, 4.5),))
    where, name, value = corruption
    if where == "duplicate":
        bad = dataclasses.replace(scene, lanes=scene.lanes + scene.lanes[-1:]) if name == "lane" else \
            dataclasses.replace(scene, vehicles=scene.vehicles + scene.vehicles[:1])
    else:
        bad = _corrupt(scene, where, name, value)
    got = gate_decision(bad, proposal, now, p, last_change_stamp=last_change)
    assert not got.approved, (corruption, got)
    allowed = (Reason.INVALID_INPUT, Reason.STALE_INPUT) if name == "stamp" else (Reason.INVALID_INPUT,)
    assert got.reason in allowed, (corruption, got)


@SETTINGS
@given(case(), st.sampled_from([
    {"q_values": (math.nan, 0.0, 0.0)}, {"q_values": (0.0, math.inf, 0.0)}, {"q_values": (1.0,)},
    {"q_values": tuple(range(7))}, {"confidence": 5.0}, {"confidence": -1.0}, {"confidence": math.nan},
    {"fallback": True}, {"action": 7}, {"action": -1}, {"stamp": math.nan}, {"stamp": math.inf},
    {"stamp_offset": 3.0}, {"stamp_offset": 3600.0}]))
def test_malformed_or_future_proposals_are_never_approved(c, change):
    scene, proposal, now, p, last_change = c
    if proposal.action == Action.KEEP:
        proposal = dataclasses.replace(proposal, action=Action.RIGHT)
    change = dict(change)
    if "stamp_offset" in change:
        change = {"stamp": now + change.pop("stamp_offset")}
    got = gate_decision(scene, dataclasses.replace(proposal, **change), now, p, last_change_stamp=last_change)
    assert not got.approved, (change, got)
    assert got.reason in (Reason.INVALID_INPUT, Reason.STALE_PROPOSAL), (change, got)


@SETTINGS
@given(case(), st.sampled_from([0.051, 1.0, 3600.0, 1e9]))
def test_future_stamped_object_lists_are_stale(c, ahead):
    scene, proposal, now, p, last_change = c
    if proposal.action == Action.KEEP:
        proposal = dataclasses.replace(proposal, action=Action.LEFT)
    got = gate_decision(dataclasses.replace(scene, stamp=now + ahead), dataclasses.replace(proposal, stamp=now),
                        now, p, last_change_stamp=last_change)
    assert (got.approved, got.reason) == (False, Reason.STALE_INPUT), got
