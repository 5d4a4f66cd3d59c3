"""The SUMO bridge's observation states what the safety gate needs: the range it covers, lateral motion."""
from __future__ import annotations

import pytest

from sumo_bridge.driver_types import MAX_VEHICLE_LENGTH
from sumo_bridge.sim import SumoSimulation


@pytest.fixture(scope="module")
def sim(sumo_cache):
    s = SumoSimulation("highway")
    yield s
    s.close()


def test_perception_range_and_lateral_state_of_other_vehicles(sim):
    sim.reset(seed=3, n_vehicles=60)
    longest = max(v.params.length for v in sim.placement.vehicles)
    assert longest <= MAX_VEHICLE_LENGTH
    changing = 0
    for _ in range(120):
        scene = sim.scene()
        assert scene.perception_range == pytest.approx(sim.config.sensor_range - MAX_VEHICLE_LENGTH / 2)
        for v in scene.vehicles:
            assert v.lane_change_direction in (-1, 0, 1)
            if v.lane_change_direction:
                changing += 1
                assert (v.lateral_velocity > 0) == (v.lane_change_direction > 0)  # REP-103: left is positive
        sim.advance(1)
    assert changing > 0  # SUMO's drivers change lanes in 60 s of dense traffic


@pytest.mark.parametrize("sensor_range", [1.0, 7.0, MAX_VEHICLE_LENGTH / 2, 7.5, 7.99])
def test_a_sensor_range_that_guarantees_no_range_is_refused(sensor_range):
    """perception_range would be 0 = 'unknown', and the gate would assume its 80 m horizon (review s9/install F1);
    SimConfig took 7.25 < sensor_range < 8 m, which the bridge's parameter refuses: one bound, 8 m (review s9/diff L8)."""
    from sumo_bridge.sim import SimConfig

    with pytest.raises(ValueError, match=r"SimConfig.sensor_range must be a finite number >= 8 \(half the longest"):
        SimConfig(sensor_range=sensor_range)


def test_the_shortest_accepted_sensor_range_states_a_positive_range(sumo_cache):
    from sumo_bridge.sim import SimConfig

    with SumoSimulation("fast_lanes", SimConfig(sensor_range=8.0)) as s:
        s.reset(seed=1, n_vehicles=20)
        assert s.scene().perception_range == pytest.approx(0.75)
