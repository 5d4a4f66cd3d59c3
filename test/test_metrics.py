"""The one definition of mean speed (scene_decider.evaluation.metrics.odometer_mean_speed)."""
import math

import pytest

from scene_decider.evaluation.metrics import odometer_mean_speed


def test_odometer_mean_speed_is_distance_over_time():
    assert odometer_mean_speed(300.0, 30.0) == 10.0
    assert odometer_mean_speed(0.0, 2.0) == 0.0
    # the time average over two halves, not the mean of the two halves' end speeds
    assert odometer_mean_speed(10.0 + 30.0, 2.0 + 2.0) == 10.0


@pytest.mark.parametrize("distance, duration", [(-1.0, 2.0), (math.nan, 2.0), (math.inf, 2.0),
                                                (1.0, 0.0), (1.0, -2.0), (1.0, math.nan)])
def test_odometer_mean_speed_rejects_bad_input(distance, duration):
    with pytest.raises(ValueError, match="odometer_mean_speed"):
        odometer_mean_speed(distance, duration)


def test_decision_quality_metrics_of_hand_built_records():
    from scene_decider.evaluation.metrics import DecisionRecord, episode_metrics

    recs = [DecisionRecord(0.2, 2, False, gate_rejected=True, sent_to_env=False, lane_end_ahead=5.0),  # at the end
            DecisionRecord(0.4, 2, False, lane_end_ahead=3.0),  # stopped at the end; SUMO refuses
            DecisionRecord(0.2, 0, False, lane_end_ahead=30.0),  # stopped, but 30 m before the end
            DecisionRecord(0.0, 0, False),  # stopped, no lane end known
            DecisionRecord(3.0, 1, True, lane_end_ahead=1.0, mask_override=True),  # moving
            DecisionRecord(0.5, 0, False, lane_end_ahead=0.0)]  # 0.5 m/s is not below the threshold
    m = episode_metrics(recs, gate_applied=True)
    assert (m.stopped_s, m.stopped_at_lane_end_s) == (8.0, 4.0)
    assert (m.refused_lane_changes, m.gate_rejections, m.sumo_refusals, m.mask_overrides) == (2, 1, 1, 1)
    with pytest.raises(ValueError, match="only a request the gate rejected"):
        DecisionRecord(1.0, 1, False, sent_to_env=False)
    with pytest.raises(ValueError, match="lane_end_ahead"):
        DecisionRecord(1.0, 0, False, lane_end_ahead=-1.0)




def test_stopped_at_a_lane_end_counts_the_interval_of_the_merge_out():
    """An interval that starts within 25 m of the own lane's end and ends on another lane (the ego merged
    out) is stopped at a lane end: the lane end is tested at the interval's start and at its end (an
    outside oracle found that the end-only test missed these intervals)."""
    from scene_decider.evaluation.metrics import DecisionRecord, episode_metrics

    recs = [DecisionRecord(0.1, 2, False, lane_end_ahead=2.0, lane_end_ahead_start=3.0),  # waiting at the end
            DecisionRecord(0.3, 2, True, lane_end_ahead=None, lane_end_ahead_start=2.0),  # merges out, still slow
            DecisionRecord(0.2, 0, False, lane_end_ahead=None, lane_end_ahead_start=30.0),  # stopped, not at an end
            DecisionRecord(0.2, 0, False, lane_end_ahead=24.0, lane_end_ahead_start=None)]  # stops, reaching one
    m = episode_metrics(recs, gate_applied=False)
    assert m.stopped_s == 8.0 and m.stopped_at_lane_end_s == 6.0
    with pytest.raises(ValueError, match="lane_end_ahead_start"):
        DecisionRecord(1.0, 0, False, lane_end_ahead_start=-1.0)
