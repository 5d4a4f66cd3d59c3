"""sumo_bridge.drive_metrics (pure): what closed_loop prints, computed by hand for a made-up drive."""
from __future__ import annotations

import math

import pytest

from sumo_bridge.drive_metrics import N_VEHICLES_RANGE, DriveMetrics, vehicle_range


def test_a_drive_by_hand():
    m = DriveMetrics(scenario="fast_lanes", controller="external", seed=1, n_vehicles=40, last_lane=1)
    m.odometer_start = 1000.0
    # 8 steps of 0.5 s: lanes 1 1 2 2 3 3 3 2 (base lanes 3: lane 3 is a fast lane); one collision step
    for k, lane in enumerate([1, 1, 2, 2, 3, 3, 3, 2]):
        m.step(lane, base_lanes=3, collided=(k == 5), sim_time=0.5 * (k + 1))
    m.odometer_end = 1034.0  # 34 m in 4 s
    m.latencies = [0.004, 0.001, 0.002, 0.010]
    m.gate_rejections = {"unsafe_leader": 2, "no_target_lane": 1}
    s = m.summary()
    assert s["mean_speed_mps"] == 34.0 / 4.0  # odometer: distance along the road / simulated time
    assert s["lane_changes"] == 3 and s["fast_lane_share"] == 3 / 8 and s["ego_collisions"] == 1
    assert s["sim_time_s"] == 4.0 and s["gate_rejections"] == 3
    assert list(s["gate_rejections_by_reason"]) == ["no_target_lane", "unsafe_leader"]
    # nearest rank: p50 of 4 values is the 2nd smallest, p99 the largest
    assert s["latency_p50_ms"] == pytest.approx(2.0) and s["latency_p99_ms"] == pytest.approx(10.0)
    assert s["latency_max_ms"] == pytest.approx(10.0)
    assert "last_lane" not in s and "latencies" not in s


def test_undefined_figures_are_none_not_nan():
    s = DriveMetrics().summary()
    assert s["mean_speed_mps"] is None and s["fast_lane_share"] is None
    assert s["latency_p50_ms"] is None and s["latency_p99_ms"] is None and s["latency_max_ms"] is None
    assert not any(isinstance(v, float) and math.isnan(v) for v in s.values())


def test_a_backwards_odometer_is_an_error():
    m = DriveMetrics(odometer_start=10.0, odometer_end=5.0, sim_time=2.0)
    with pytest.raises(ValueError, match="distance must be finite and >= 0"):
        m.mean_speed()


def test_allowed_vehicle_counts_are_the_free_start_slots():
    # 4 edges x 12 slots x 3 base lanes = 144 slots, one for the ego
    assert N_VEHICLES_RANGE == (1, 143) == vehicle_range("highway") == vehicle_range("fast_lanes")
    from sumo_bridge.scenarios import FAST_LANES, sample_placement

    assert len(sample_placement(FAST_LANES, 0, n=143).traffic) == 143
    with pytest.raises(ValueError):
        sample_placement(FAST_LANES, 0, n=144)
