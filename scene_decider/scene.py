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
from dataclasses import dataclass, field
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

    def lane(self, index: int) -> Lane | None:
        """The lane with this index, or None if the scene has no such lane."""
        for lane in self.lanes:
            if lane.index == index:
                return lane
        return None


class SceneValidationError(ValueError):
    """A Scene (or the messages it was built from) is malformed; the message says which field."""


def _finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneValidationError(f"{name} must be a finite number, got {value!r}")


def validate_scene(scene: Scene, max_objects: int = 1000) -> None:
    """Raise SceneValidationError if any field is NaN/inf, negative where it must not be, or too many.

    The decider and the safety gate call this before using a scene; a failure makes them fall back
    to KEEP and report the message on /diagnostics.
    """
    ego = scene.ego
    _finite("stamp", scene.stamp)
    for name in ("s", "speed", "desired_speed", "length", "width"):
        _finite(f"ego.{name}", getattr(ego, name))
    if ego.speed < 0 or ego.desired_speed <= 0 or ego.length <= 0:
        raise SceneValidationError("ego speed must be >= 0, desired_speed and length > 0")
    n_obj = len(scene.vehicles) + len(scene.lanes) + len(scene.signs)
    if n_obj > max_objects:
        raise SceneValidationError(f"{n_obj} objects exceed the limit of {max_objects}")
    for i, v in enumerate(scene.vehicles):
        for name in ("s", "speed", "length", "width"):
            _finite(f"vehicles[{i}].{name}", getattr(v, name))
        if v.speed < 0 or v.length <= 0:
            raise SceneValidationError(f"vehicles[{i}]: speed must be >= 0 and length > 0")
        if v.vehicle_class not in VehicleClass.__members__.values():
            raise SceneValidationError(f"vehicles[{i}]: unknown class {v.vehicle_class!r}")
    for i, lane in enumerate(scene.lanes):
        _finite(f"lanes[{i}].distance_to_start", lane.distance_to_start)
        _finite(f"lanes[{i}].speed_limit", lane.speed_limit)
        if lane.distance_to_end is not None:
            _finite(f"lanes[{i}].distance_to_end", lane.distance_to_end)
    for i, sign in enumerate(scene.signs):
        _finite(f"signs[{i}].s", sign.s)
        _finite(f"signs[{i}].distance", sign.distance)
