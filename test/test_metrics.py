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
