"""The one feature module: Scene -> the paper's input arrays (method.md, Observations).

Training (dataset collection), evaluation and the ROS decider all call :func:`scene_features`, so
what the policy sees online is bit-for-bit what it saw offline.

Vehicle features, one row per vehicle within ``d_max`` along the road (``VEHICLE_FEATURES``):
    dr      relative distance (s_i - s_ego) / d_max                         [-1, 1]
    dv      relative velocity (v_i - v_ego) / v_allowed
    dl      relative lane index l_i - l_ego (positive = to the left)
    length  vehicle length / 10 m
Highway models use the first three (DeepSet-Q features), Fast Lanes models all four.

Lane features, one row per lane of the scene (``LANE_FEATURES``):
    d_start  distance from the ego to the lane's start [km] (0 once begun)
    d_end    distance from the ego to the lane's end [km]; ``unknown_distance_km`` if none known
    valid    1 if the lane is passable at the ego's position now, else 0
    dl       relative lane index
The producer of a Scene fills the lanes from the map and the traffic signs (a lane announced by a
sign appears when the ego passes the sign), so the features follow the paper's sign-driven update.

Static features (``STATIC_FEATURES``): v_ego / v_desired, left lane available (exists and
passable), right lane available.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from scene_decider.scene import Scene

VEHICLE_FEATURES = ("dr", "dv", "dl", "length")
LANE_FEATURES = ("d_start", "d_end", "valid", "dl")
STATIC_FEATURES = ("v_rel", "left_available", "right_available")


@dataclass(frozen=True)
class FeatureConfig:
    """Normalization constants of the features."""

    d_max: float = 80.0  # [m] sensor range along the road
    v_allowed: float = 10.0  # [m/s] velocity normalization (the agent's desired speed in method.md)
    length_scale: float = 10.0  # [m]
    unknown_distance_km: float = 1.0  # [km] d_end of a lane with no known end (beyond any sign's 0.2 km)


class SceneFeatures(NamedTuple):
    """Input arrays of one scene; float32."""

    vehicles: np.ndarray  # [K, 4] rows of VEHICLE_FEATURES, sorted lexicographically (dr first)
    lanes: np.ndarray  # [L, 4] rows of LANE_FEATURES, sorted by lane index
    static: np.ndarray  # [3] STATIC_FEATURES


def lane_available(scene: Scene, offset: int) -> bool:
    """True if the lane ``offset`` lanes to the left of the ego (negative: right) exists and is passable."""
    lane = scene.lane(scene.ego.lane_index + offset)
    return lane is not None and lane.passable and lane.distance_to_start <= 0.0


def scene_features(scene: Scene, config: FeatureConfig = FeatureConfig()) -> SceneFeatures:
    """Compute the vehicle, lane and static feature arrays of a scene."""
    ego = scene.ego
    rows = []
    for v in scene.vehicles:
        ds = v.s - ego.s
        if abs(ds) > config.d_max:
            continue
        rows.append((ds / config.d_max, (v.speed - ego.speed) / config.v_allowed,
                     float(v.lane_index - ego.lane_index), v.length / config.length_scale))
    vehicles = np.array(sorted(rows), dtype=np.float32).reshape(-1, len(VEHICLE_FEATURES))

    lane_rows = []
    for lane in sorted(scene.lanes, key=lambda ln: ln.index):
        d_end = (config.unknown_distance_km if lane.distance_to_end is None
                 else lane.distance_to_end / 1000.0)
        lane_rows.append((lane.distance_to_start / 1000.0, d_end,
                          1.0 if (lane.passable and lane.distance_to_start <= 0.0) else 0.0,
                          float(lane.index - ego.lane_index)))
    lanes = np.array(lane_rows, dtype=np.float32).reshape(-1, len(LANE_FEATURES))

    static = np.array((ego.speed / ego.desired_speed,
                       float(lane_available(scene, +1)), float(lane_available(scene, -1))),
                      dtype=np.float32)
    return SceneFeatures(vehicles, lanes, static)
