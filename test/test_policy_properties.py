"""Any scene the decider accepts gets a sound answer from both shipped policies (hypothesis).

A perception stack or another simulator can send scenes SUMO never produces: a road with many lanes
or lane indices with gaps, an odometer far from zero, a standing ego, a vehicle beside the ego, a
lane that ends at the ego's front, signs for lanes that do not exist, 0 or 60 vehicles. Whatever
``validate_scene`` lets through (the decider's own check before the policy) must give an action in
{KEEP, LEFT, RIGHT} with three finite Q-values, counts of out-of-range inputs that are positive
integers, the same answer for the same scene, and a masked choice the gate approves (the
decider's default ``gate+lane_end`` mask). Checked for the shipped DeepScene-Q and Graph-Q.
"""
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from scene_decider.policy import load
from scene_decider.safety.action_mask import MaskSettings, best_approved_action
from scene_decider.safety.gate_params import gate_params
from scene_decider.safety.rss import Proposal, gate_decision
from scene_decider.scene import (Action, EgoState, Lane, Scene, SceneValidationError, SignKind, TrafficSign, Vehicle,
                                 VehicleClass, validate_scene)

EXAMPLES = int(os.environ.get("POLICY_PROPERTY_EXAMPLES", "120"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
POLICIES = {name: load(f"scene_decider/policies/{name}") for name in ("deepscene_q_fast_lanes", "graph_q_highway")}
MASK_PARAMS, EXIT = MaskSettings().check_params(gate_params(), "gate+lane_end")  # the shipped gate config

_finite = {"allow_nan": False, "allow_infinity": False}


@st.composite
def scenes(draw):
    origin = draw(st.sampled_from([0.0, 512.5, -3.0e4, 9.9e8]))  # [m] odometers far from the ring's
    n_lanes = draw(st.integers(1, 8))
    first = draw(st.sampled_from([0, 0, 0, 2, 40]))
    indices = sorted(draw(st.sets(st.integers(first, first + 10), min_size=n_lanes, max_size=n_lanes)))
    lanes = tuple(Lane(i, draw(st.booleans()), draw(st.sampled_from([0.0, 0.0, 35.0, 2.0e5])),
                       draw(st.one_of(st.none(), st.sampled_from([0.0, 0.5, 60.0, 149.0, 151.0, 9.0e3]))),
                       draw(st.sampled_from([13.89, 5.0, 41.7]))) for i in indices)
    ego_lane = draw(st.sampled_from(indices))
    ego = EgoState(origin, ego_lane, draw(st.sampled_from([0.0, 0.3, 9.0, 40.0])),
                   draw(st.sampled_from([0.5, 13.0, 45.0])), draw(st.sampled_from([4.5, 18.0])),
                   lane_change_in_progress=draw(st.booleans()), lane_change_direction=draw(st.sampled_from([-1, 0, 1])))
    n_vehicles = draw(st.sampled_from([0, 1, 3, 12, 60]))
    vehicles = tuple(
        Vehicle(f"v{i}", draw(st.sampled_from(list(VehicleClass))),
                origin + draw(st.floats(-150.0, 150.0, **_finite)),
                draw(st.sampled_from(indices + [indices[-1] + 1, 0])),
                draw(st.floats(0.0, 45.0, **_finite)), draw(st.sampled_from([1.8, 4.5, 12.0, 30.0])),
                lateral_velocity=draw(st.sampled_from([0.0, 1.5, -3.0])),
                lane_change_direction=draw(st.sampled_from([-1, 0, 1])))
        for i in range(n_vehicles))
    signs = tuple(TrafficSign(f"s{i}", draw(st.sampled_from(list(SignKind))), origin + draw(st.floats(0.0, 300.0, **_finite)),
                              draw(st.integers(0, 60)), draw(st.sampled_from([0.0, 200.0])),
                              draw(st.sampled_from([0.0, 13.89])))
                  for i in range(draw(st.integers(0, 4))))
    return Scene(draw(st.sampled_from([0.0, 1.7e9])), ego, vehicles, lanes, signs,
                 perception_range=draw(st.sampled_from([0.0, 80.0, 200.0])))


@pytest.mark.parametrize("name", sorted(POLICIES))
@SETTINGS
@given(sc=scenes(), last_change_ago=st.one_of(st.none(), st.sampled_from([0.5, 3.0, 10.0])))
def test_every_accepted_scene_gets_a_sound_answer(name, sc, last_change_ago):
    try:
        validate_scene(sc)
    except SceneValidationError:
        assume(False)  # the decider answers these with KEEP before the policy (tested in test_nodes_*)
    pol = POLICIES[name]
    action, q = pol(sc)
    assert action in (0, 1, 2)
    q = np.asarray(q, dtype=np.float64)
    assert q.shape == (3,) and np.isfinite(q).all(), q
    assert action == int(np.argmax(q))
    outside = dict(pol.last_outside)
    assert all(isinstance(v, int) and v > 0 for v in outside.values()), outside
    again_action, again_q = pol(sc)
    assert again_action == action and np.array_equal(np.asarray(again_q, dtype=np.float64), q)  # no hidden state
    last = None if last_change_ago is None else sc.stamp - last_change_ago
    choice = best_approved_action(q, sc, sc.stamp, MASK_PARAMS, last_change_stamp=last,
                                  leave_ending_lane_within=EXIT)
    if choice.action != Action.KEEP:
        assert gate_decision(sc, Proposal(choice.action, sc.stamp), sc.stamp, MASK_PARAMS,
                             last_change_stamp=last).approved
    assert math.isfinite(float(q[choice.action]))
