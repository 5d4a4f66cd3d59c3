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

Training range and clipping (:class:`FeatureRanges`, :func:`clip_features`): a network only knows
the values it was trained on; a map's lane ending 9 km ahead (d_end = 9) is as foreign to a policy
trained on SUMO's 1 km horizon as any other invalid input. A policy records the [lo, hi] range of
every feature it was trained on and clips the continuous features (``CLIPPED_FEATURES``: dr, dv,
length, d_start, d_end, v_rel) into it before the forward pass; values inside the range pass
unchanged (bit for bit). Lane offsets (dl) and the 0/1 flags are not clipped: an index two lanes
beyond the trained road is not "the outermost trained lane", and clipping it would change which
vehicles are neighbours in the graph models. :func:`sumo_training_ranges` derives the range of the
SUMO datasets from the feature config and the scenario definition (method.md), for policies saved
before ranges were recorded.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields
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
    # [m/s] dv normalization. method.md (dv = (v_i - v_agent) / v_allowed) gives no value and never equates
    # v_allowed with v_desired; our choice is the agent's desired speed (10 m/s), not the lanes' speed limit
    # (sumo_bridge.scenarios.SPEED_LIMIT, 13.89 m/s). No reason is recorded and no other value was trained (every
    # dataset and policy in the repository records 10.0); with it the SUMO data's dv lies in [-1.0, 1.2]
    # (sumo_training_ranges: fastest other vehicle 12 m/s, ego at most 10 m/s).
    v_allowed: float = 10.0
    length_scale: float = 10.0  # [m]
    unknown_distance_km: float = 1.0  # [km] d_end of a lane with no known end (beyond any sign's 0.2 km)

    def __post_init__(self) -> None:
        """Every field is a scale or distance: a finite real number > 0 (not a bool, not a string)."""
        for f in fields(self):
            value = getattr(self, f.name)
            if not is_finite_number(value) or value <= 0:
                raise ValueError(f"FeatureConfig.{f.name} must be a finite number > 0, got {value!r}")


def _is_real(value) -> bool:
    """A real number that is not a bool (True would read as 1)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_finite_number(value) -> bool:
    """A real number (not a bool) that is finite as a float (an int beyond float range is not)."""
    try:
        return _is_real(value) and math.isfinite(float(value))
    except OverflowError:
        return False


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


# ------------------------------------------------------------------------------ training range

#: features clipped into the training range, per group; the others (lane offsets, 0/1 flags) pass
CLIPPED_FEATURES = {"vehicle": ("dr", "dv", "length"), "lane": ("d_start", "d_end"), "static": ("v_rel",)}
_GROUP_NAMES = {"vehicle": VEHICLE_FEATURES, "lane": LANE_FEATURES, "static": STATIC_FEATURES}

#: the SUMO scenarios' bounds (method.md, Scenarios): [m/s] fastest other vehicle (passenger 1,
#: U(8, 12)) and the ego's maxSpeed; [m] shortest (motorcycle, U(2, 3)) and longest (truck,
#: U(9.5, 14.5)) vehicle; [km] signs announce lane starts/ends 200 m ahead; most lanes on an edge
SUMO_MAX_OTHER_SPEED = 12.0
SUMO_MAX_EGO_SPEED = 10.0
SUMO_MIN_LENGTH, SUMO_MAX_LENGTH = 2.0, 14.5
SUMO_ANNOUNCE_KM = 0.2
SUMO_MAX_LANES = {"highway": 3, "fast_lanes": 4}


class FeatureRangeError(ValueError):
    """A feature-range record is malformed; the message says which field."""


@dataclass(frozen=True)
class FeatureRanges:
    """[lo, hi] of every feature a policy was trained on, one pair per name of the feature tuples."""

    vehicle: tuple[tuple[float, float], ...]  # per VEHICLE_FEATURES
    lane: tuple[tuple[float, float], ...]  # per LANE_FEATURES
    static: tuple[tuple[float, float], ...]  # per STATIC_FEATURES
    source: str = ""  # where the ranges come from (a dataset, or how they were derived)
    _bounds: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        bounds = {}
        for group, names in _GROUP_NAMES.items():
            pairs = getattr(self, group)
            if len(pairs) != len(names):
                raise FeatureRangeError(f"{group} ranges: {len(pairs)} pairs for the {len(names)} features {names}")
            for name, pair in zip(names, pairs):
                if len(pair) != 2 or not all(is_finite_number(x) for x in pair) \
                        or pair[0] > pair[1]:
                    raise FeatureRangeError(f"{group} range of {name} must be [lo, hi] with finite lo <= hi, "
                                            f"got {pair!r}")
            cols = [names.index(n) for n in CLIPPED_FEATURES[group]]
            lo = np.full(len(names), -np.inf, np.float32)
            hi = np.full(len(names), np.inf, np.float32)
            lo[cols] = [pairs[c][0] for c in cols]
            hi[cols] = [pairs[c][1] for c in cols]
            bounds[group] = (lo, hi)
            bounds["all " + group] = (np.array([p[0] for p in pairs], np.float32),
                                      np.array([p[1] for p in pairs], np.float32))
        object.__setattr__(self, "_bounds", bounds)

    def to_dict(self) -> dict:
        out = {g: {n: [float(lo), float(hi)] for n, (lo, hi) in zip(names, getattr(self, g))}
               for g, names in _GROUP_NAMES.items()}
        out["source"] = self.source
        return out

    @classmethod
    def from_dict(cls, doc) -> "FeatureRanges":
        """Inverse of :meth:`to_dict`; FeatureRangeError naming the missing or bad field.

        Strict: a key other than the groups and ``source``, a feature name a group does not have, a
        range that is not a list of two numbers (bools and strings are not numbers) and a ``source``
        that is not a string are refused. A missing ``source`` reads as "".
        """
        if not isinstance(doc, dict):
            raise FeatureRangeError(f"feature ranges must be a JSON object, got {type(doc).__name__}")
        unknown = sorted(set(doc) - set(_GROUP_NAMES) - {"source"}, key=str)
        if unknown:
            raise FeatureRangeError(f"feature ranges: unknown key(s) {unknown}")
        groups = {}
        for group, names in _GROUP_NAMES.items():
            g = doc.get(group)
            if not isinstance(g, dict):
                raise FeatureRangeError(f"feature ranges: no {group!r} object")
            missing = [n for n in names if n not in g]
            if missing:
                raise FeatureRangeError(f"feature ranges: {group} lacks {missing}")
            unknown = sorted(set(g) - set(names), key=str)
            if unknown:
                raise FeatureRangeError(f"feature ranges: {group} has unknown feature(s) {unknown} "
                                        f"(its features: {list(names)})")
            for n in names:
                pair = g[n]
                if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not all(is_finite_number(x) for x in pair):
                    raise FeatureRangeError(f"feature ranges: {group} range of {n} must be [lo, hi], two "
                                            f"finite numbers, got {pair!r}")
            groups[group] = tuple((float(g[n][0]), float(g[n][1])) for n in names)
        source = doc.get("source", "")
        if not isinstance(source, str):
            raise FeatureRangeError(f"feature ranges: source must be a string, got {source!r}")
        return cls(**groups, source=source)

    @classmethod
    def of_arrays(cls, vehicles: np.ndarray, lanes: np.ndarray, static: np.ndarray, source: str) -> "FeatureRanges":
        """The observed [min, max] per column of feature rows (a dataset's veh, lane, static arrays)."""
        def pairs(a: np.ndarray, names) -> tuple:
            if len(a) == 0:  # no rows of this group: nothing seen, only the value 0 is "known"
                return tuple((0.0, 0.0) for _ in names)
            return tuple((float(lo), float(hi)) for lo, hi in zip(a.min(0), a.max(0)))
        return cls(pairs(vehicles, VEHICLE_FEATURES), pairs(lanes, LANE_FEATURES), pairs(static, STATIC_FEATURES),
                   source)

    def clip(self, features: SceneFeatures) -> SceneFeatures:
        """``features`` with the CLIPPED_FEATURES clipped into range (in-range values unchanged).

        Vehicle rows stay sorted lexicographically (re-sorted only if a clipped value changed).
        """
        v = features.vehicles
        lo, hi = self._bounds["vehicle"]
        vc = np.minimum(np.maximum(v, lo), hi)  # float32 bounds keep float32; cheaper than np.clip
        if len(vc) > 1 and (vc != v).any():
            vc = vc[np.lexsort(vc.T[::-1])]
        lo, hi = self._bounds["lane"]
        lc = np.minimum(np.maximum(features.lanes, lo), hi)
        lo, hi = self._bounds["static"]
        sc = np.minimum(np.maximum(features.static, lo), hi)
        return SceneFeatures(vc, lc, sc)

    def out_of_range(self, features: SceneFeatures) -> int:
        """How many clipped-feature values of ``features`` lie outside the range (for diagnostics)."""
        return sum(self.outside(features).values())

    def outside(self, features: SceneFeatures, clipped_only: bool = True) -> dict[str, int]:
        """``{"<group> <feature>": count}`` of the values :meth:`clip` changes (only features with any);
        with ``clipped_only=False`` of every value outside its feature's range, including the features
        clip passes unchanged (lane offsets beyond the training data's lanes, flags never seen)."""
        out = {}
        for group, arr in (("vehicle", features.vehicles), ("lane", features.lanes), ("static", features.static)):
            lo, hi = self._bounds[group if clipped_only else "all " + group]
            rows = np.asarray(arr).reshape(-1, len(lo))  # static is one row
            counts = np.count_nonzero((rows < lo) | (rows > hi), axis=0)
            out.update({f"{group} {name}": int(c) for name, c in zip(_GROUP_NAMES[group], counts) if c})
        return out


def clip_features(features: SceneFeatures, ranges: FeatureRanges) -> SceneFeatures:
    """``ranges.clip(features)``: the features a policy with these training ranges reads."""
    return ranges.clip(features)


def sumo_training_ranges(scenario: str, config: FeatureConfig = FeatureConfig()) -> FeatureRanges:
    """The range of the features of SUMO data (``scene-decider collect``) for ``scenario``.

    Derived, not measured: dr in [-1, 1] (the d_max filter); dv in [-v_ego_max, v_other_max] /
    v_allowed; dl in [-(L - 1), L - 1] with L the scenario's most lanes; length in [2, 14.5] m /
    length_scale; d_start in [0, 0.2] km (signs announce a lane start 200 m ahead); d_end in
    [0, unknown_distance_km]; flags in [0, 1]; v_rel in [0, v_ego_max / v_desired] = [0, 1].
    data/fast_lanes (186,000 transitions, 2026-12-14) lies inside: dv [-0.905, 1.198],
    length [0.2, 1.45], d_start [0, 0.19999], d_end [0, 1], v_rel [0, 1].
    """
    if scenario not in SUMO_MAX_LANES:
        raise FeatureRangeError(f"no known feature ranges for scenario {scenario!r} "
                                f"(known: {sorted(SUMO_MAX_LANES)})")
    dl = float(SUMO_MAX_LANES[scenario] - 1)
    v = config.v_allowed
    vehicle = ((-1.0, 1.0), (-SUMO_MAX_EGO_SPEED / v, SUMO_MAX_OTHER_SPEED / v), (-dl, dl),
               (SUMO_MIN_LENGTH / config.length_scale, SUMO_MAX_LENGTH / config.length_scale))
    lane = ((0.0, max(SUMO_ANNOUNCE_KM, 0.0)), (0.0, config.unknown_distance_km), (0.0, 1.0), (-dl, dl))
    static = ((0.0, 1.0), (0.0, 1.0), (0.0, 1.0))
    return FeatureRanges(vehicle, lane, static,
                         source=f"derived from the SUMO {scenario} scenario and the feature config "
                                f"(features.sumo_training_ranges)")
