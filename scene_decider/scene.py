"""The one structured scene type shared by the SUMO environment, training, evaluation and the ROS nodes.

Everything is in SI units in the road's curvilinear frame (REP-103 orientation): ``s`` [m] grows in
the driving direction, lane indices grow to the left (0 = rightmost lane). On a ring road the
producer of a Scene unwraps positions so that ``vehicle.s - ego.s`` is the signed along-road
distance (the ring's wrap-around is never visible to consumers).

A Scene mirrors the ROS messages of ``scene_decider_msgs`` field by field, so the decider node can
rebuild exactly the Scene the environment produced offline (see ``scene_decider.nodes.convert``).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from enum import IntEnum


class VehicleClass(IntEnum):
    """Road-user class; values equal ``scene_decider_msgs/Vehicle.CLASS_*``."""

    UNKNOWN = 0
    CAR = 1
    TRUCK = 2
    MOTORCYCLE = 3


class SignKind(IntEnum):
    """Traffic-sign kind; values equal ``scene_decider_msgs/TrafficSign.KIND_*``."""

    UNKNOWN = 0
    LANE_STARTS = 1
    LANE_ENDS = 2
    SPEED_LIMIT = 3


class Action(IntEnum):
    """Tactical action; values equal ``scene_decider_msgs/LaneChangeCommand`` KEEP/LEFT/RIGHT."""

    KEEP = 0
    LEFT = 1
    RIGHT = 2


@dataclass(frozen=True)
class Vehicle:
    """One road user other than the ego."""

    id: str
    vehicle_class: VehicleClass
    s: float  # [m] centre, along the road, same frame as EgoState.s
    lane_index: int  # 0 = rightmost
    speed: float  # [m/s] >= 0
    length: float  # [m] > 0
    width: float = 1.8  # [m] > 0
    x: float | None = None  # [m] centre in the map frame, optional
    y: float | None = None  # [m]
    lateral_velocity: float = 0.0  # [m/s] REP-103: positive towards the left (0 when unknown)
    lane_change_direction: int = 0  # +1 changing to the left, -1 to the right, 0 none (or unknown)


@dataclass(frozen=True)
class Lane:
    """One lane at the ego's position; distances along the road from the ego."""

    index: int  # 0 = rightmost
    passable: bool  # a vehicle may drive on it here now
    distance_to_start: float = 0.0  # [m] >= 0; 0 once the lane has begun
    distance_to_end: float | None = None  # [m] >= 0, None when no end is known
    speed_limit: float = 13.89  # [m/s] > 0


@dataclass(frozen=True)
class TrafficSign:
    """A sign ahead of the ego announcing a lane start/end or a speed limit."""

    id: str
    kind: SignKind
    s: float  # [m] position of the sign along the road
    lane_index: int  # lane the sign concerns
    distance: float = 0.0  # [m] from the sign to where it applies
    value: float = 0.0  # kind-dependent, e.g. speed limit [m/s]


@dataclass(frozen=True)
class EgoState:
    """State of the ego vehicle."""

    s: float  # [m] centre along the road
    lane_index: int  # 0 = rightmost
    speed: float  # [m/s] >= 0
    desired_speed: float  # [m/s] > 0
    length: float = 4.5  # [m]
    width: float = 1.8  # [m]
    lane_change_in_progress: bool = False
    lane_change_direction: int = 0  # +1 left, -1 right, 0 none


@dataclass(frozen=True)
class Scene:
    """Everything the policy and the safety gate see at one decision instant."""

    stamp: float  # [s] time of the observation (simulation or ROS time)
    ego: EgoState
    vehicles: tuple[Vehicle, ...] = ()
    lanes: tuple[Lane, ...] = ()
    signs: tuple[TrafficSign, ...] = ()
    frame_id: str = "road"
    #: [m] along the road, ahead and behind the ego's centre: every vehicle any part of which lies
    #: within this range is in ``vehicles``; 0 = unknown (the safety gate then uses its parameter)
    perception_range: float = 0.0

    def lane(self, index: int) -> Lane | None:
        """The lane with this index, or None if the scene has no such lane."""
        for lane in self.lanes:
            if lane.index == index:
                return lane
        return None


class SceneValidationError(ValueError):
    """A Scene (or the messages it was built from) is malformed; the message says which field."""


@dataclass(frozen=True)
class SceneLimits:
    """Plausibility bounds of :func:`validate_scene`; a value beyond them makes the scene invalid.

    They keep every later computation finite (squares of speeds, differences of positions) and are
    far outside what any road vehicle reaches, so no real scene is refused by them.
    """

    max_speed: float = 150.0  # [m/s] vehicle and ego speeds, speed limits, desired speed
    max_abs_position: float = 1e9  # [m] |s| of vehicles, ego and signs (an odometer of 10^6 km)
    max_length: float = 100.0  # [m] vehicle and ego length and width
    max_distance: float = 1e9  # [m] lane distances to start/end, sign distances, perception range
    max_lateral_speed: float = 20.0  # [m/s] |lateral_velocity|
    max_lane_index: int = 1000
    max_abs_stamp: float = 1e12  # [s] |stamp| (Unix time or simulation time; 1e12 s is ~31,700 years)


DEFAULT_LIMITS = SceneLimits()


def _finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise SceneValidationError(f"{name} must be a finite number, got {value!r}")


def _in_range(name: str, value: float, low: float, high: float, *, low_open: bool = False) -> None:
    """Finite and low <= value <= high (low < value with ``low_open``); written so that NaN fails."""
    _finite(name, value)
    ok = (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise SceneValidationError(f"{name} must be in {bracket}{low:g}, {high:g}], got {value!r}")


def _lane_index(name: str, value: int, limits: SceneLimits) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value <= limits.max_lane_index:
        raise SceneValidationError(f"{name} must be an integer in [0, {limits.max_lane_index}], got {value!r}")


def _direction(name: str, value: int) -> None:
    if isinstance(value, bool) or value not in (-1, 0, 1):
        raise SceneValidationError(f"{name} must be -1, 0 or +1, got {value!r}")


def validate_scene(scene: Scene, max_objects: int = 1000, limits: SceneLimits = DEFAULT_LIMITS) -> None:
    """Raise SceneValidationError naming the first field that is NaN/inf, out of range, duplicated or unknown.

    Checks: every number (the stamp included) finite and within ``limits``; speeds >= 0; lengths, widths, desired speed
    and speed limits > 0; lane indices in [0, max_lane_index], unique in ``lanes`` and the ego's
    among them; vehicle ids unique; known vehicle classes and sign kinds; lane-change directions
    in {-1, 0, +1}; at most ``max_objects`` vehicles + lanes + signs. The decider (through
    :mod:`scene_decider.nodes.convert`) and the safety gate (:func:`scene_decider.safety.rss.gate_decision`)
    call this before using a scene; a failure makes them fall back to KEEP and say why.
    """
    lim = limits
    _in_range("stamp", scene.stamp, -lim.max_abs_stamp, lim.max_abs_stamp)
    _in_range("perception_range", scene.perception_range, 0.0, lim.max_distance)
    n_obj = len(scene.vehicles) + len(scene.lanes) + len(scene.signs)
    if n_obj > max_objects:
        raise SceneValidationError(f"{n_obj} objects exceed the limit of {max_objects}")
    ego = scene.ego
    _in_range("ego.s", ego.s, -lim.max_abs_position, lim.max_abs_position)
    _lane_index("ego.lane_index", ego.lane_index, lim)
    _in_range("ego.speed", ego.speed, 0.0, lim.max_speed)
    _in_range("ego.desired_speed", ego.desired_speed, 0.0, lim.max_speed, low_open=True)
    _in_range("ego.length", ego.length, 0.0, lim.max_length, low_open=True)
    _in_range("ego.width", ego.width, 0.0, lim.max_length, low_open=True)
    _direction("ego.lane_change_direction", ego.lane_change_direction)
    ids: set[str] = set()
    for i, v in enumerate(scene.vehicles):
        where = f"vehicles[{i}]"
        if v.vehicle_class not in _VEHICLE_CLASSES:
            raise SceneValidationError(f"{where}: unknown class {v.vehicle_class!r}")
        _in_range(f"{where}.s", v.s, -lim.max_abs_position, lim.max_abs_position)
        _lane_index(f"{where}.lane_index", v.lane_index, lim)
        _in_range(f"{where}.speed", v.speed, 0.0, lim.max_speed)
        _in_range(f"{where}.length", v.length, 0.0, lim.max_length, low_open=True)
        _in_range(f"{where}.width", v.width, 0.0, lim.max_length, low_open=True)
        _in_range(f"{where}.lateral_velocity", v.lateral_velocity, -lim.max_lateral_speed, lim.max_lateral_speed)
        _direction(f"{where}.lane_change_direction", v.lane_change_direction)
        for name in ("x", "y"):
            value = getattr(v, name)
            if value is not None:
                _finite(f"{where}.{name}", value)
        if v.id in ids:
            raise SceneValidationError(f"{where}: duplicate id {v.id!r}")
        ids.add(v.id)
    indices: set[int] = set()
    for i, lane in enumerate(scene.lanes):
        where = f"lanes[{i}]"
        _lane_index(f"{where}.index", lane.index, lim)
        if lane.index in indices:
            raise SceneValidationError(f"{where}: duplicate lane index {lane.index}")
        indices.add(lane.index)
        if not isinstance(lane.passable, bool):
            raise SceneValidationError(f"{where}.passable must be a bool, got {lane.passable!r}")
        _in_range(f"{where}.distance_to_start", lane.distance_to_start, 0.0, lim.max_distance)
        if lane.distance_to_end is not None:
            _in_range(f"{where}.distance_to_end", lane.distance_to_end, 0.0, lim.max_distance)
        _in_range(f"{where}.speed_limit", lane.speed_limit, 0.0, lim.max_speed, low_open=True)
    if ego.lane_index not in indices:
        raise SceneValidationError(f"ego.lane_index {ego.lane_index} is not in lanes (indices {sorted(indices)})")
    for i, sign in enumerate(scene.signs):
        where = f"signs[{i}]"
        if sign.kind not in _SIGN_KINDS:
            raise SceneValidationError(f"{where}: unknown kind {sign.kind!r}")
        _in_range(f"{where}.s", sign.s, -lim.max_abs_position, lim.max_abs_position)
        _lane_index(f"{where}.lane_index", sign.lane_index, lim)
        _in_range(f"{where}.distance", sign.distance, 0.0, lim.max_distance)
        _finite(f"{where}.value", sign.value)


_VEHICLE_CLASSES = frozenset(VehicleClass.__members__.values())
_SIGN_KINDS = frozenset(SignKind.__members__.values())
