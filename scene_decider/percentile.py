"""The nearest-rank percentile used for every latency figure the nodes and tools report (no rclpy)."""
from __future__ import annotations

import math
from typing import Sequence


def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]) of a sequence; NaN when empty."""
    if not values:
        return math.nan
    data = sorted(values)
    return data[min(len(data) - 1, max(0, math.ceil(q / 100.0 * len(data)) - 1))]
