"""scene_decider_msgs <-> :class:`scene_decider.scene.Scene`, both ways, with validation.

The conversion is lossless for everything a Scene holds: every float is a float64 field, optional
values map to flags (``Vehicle.x/y = None`` <-> ``has_xy = false``, ``Lane.distance_to_end = None``
<-> ``end_known = false``), ``Scene.frame_id`` is the ``header.frame_id`` of all four messages and
``Scene.stamp`` [s] their ``header.stamp`` (nanosecond resolution, the resolution of the message;
a float stamp that is a whole number of nanoseconds, e.g. every simulation time, round-trips
exactly).

:func:`scene_from_messages` checks the messages before building the Scene and raises
:class:`InputError` (a :class:`~scene_decider.scene.SceneValidationError`) naming the topic and the
field: NaN/inf, negative speed/length/width/distances, unknown vehicle class or sign kind, wrong
frame, duplicate ids, too many objects, an ego lane missing from the lane list. Then it runs
:func:`scene_decider.scene.validate_scene`, the check every consumer of a Scene shares (which also
bounds every value, e.g. speeds <= 150 m/s, so no later computation overflows).

Sensor noise: a speed in [-``negative_speed_tolerance``, 0) (default
:data:`DEFAULT_NEGATIVE_SPEED_TOLERANCE`, 0.1 m/s) is clamped to 0 and reported through the
``clamped`` list (the nodes count it on /diagnostics); a speed below the tolerance is an error.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from builtin_interfaces.msg import Time
from scene_decider_msgs.msg import (EgoState, Lane, LaneArray, LaneChangeCommand, TrafficSign,
                                    TrafficSignArray, Vehicle, VehicleArray)

from scene_decider import scene as sc

#: the road frame every message must be in unless a node is configured otherwise
DEFAULT_FRAME = "road"
#: default cap on vehicles + lanes + signs of one scene
DEFAULT_MAX_OBJECTS = 1000
#: [m/s] speeds down to minus this are sensor noise around standstill: clamped to 0 (and counted)
DEFAULT_NEGATIVE_SPEED_TOLERANCE = 0.1

_CLASSES = frozenset(int(c) for c in sc.VehicleClass)
_KINDS = frozenset(int(k) for k in sc.SignKind)


#: input topic (the last part of ``~/input/<topic>``) -> message type, in the order of SceneMessages
INPUT_TYPES = {"vehicles": VehicleArray, "lanes": LaneArray, "signs": TrafficSignArray, "ego": EgoState}


class InputError(sc.SceneValidationError):
    """Incoming messages are malformed; ``str(err)`` names the topic and field."""


class SceneMessages(NamedTuple):
    """The four input messages of one scene."""

    vehicles: VehicleArray
    lanes: LaneArray
    signs: TrafficSignArray
    ego: EgoState


# ----------------------------------------------------------------------------------------- time

def stamp_to_ns(stamp: Time) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds -> seconds, correctly rounded."""
    return ns / 1_000_000_000


def stamp_to_seconds(stamp: Time) -> float:
    """A ``builtin_interfaces/Time`` as float seconds (correctly rounded)."""
    return ns_to_seconds(stamp_to_ns(stamp))


def seconds_to_ns(t: float) -> int:
    """Float seconds -> the nearest integer nanoseconds."""
    sec = math.floor(t)
    return int(sec) * 1_000_000_000 + round((t - sec) * 1e9)  # t - floor(t) is exact


def ns_to_stamp(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def seconds_to_stamp(t: float) -> Time:
    """Float seconds -> ``builtin_interfaces/Time``; ``stamp_to_seconds`` inverts it to 1 ns."""
    if not math.isfinite(t):
        raise ValueError(f"stamp must be finite, got {t!r}")
    return ns_to_stamp(seconds_to_ns(t))


# ------------------------------------------------------------------------------ Scene -> msgs

def _header(msg, stamp: Time, frame_id: str):
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def vehicle_to_msg(v: sc.Vehicle) -> Vehicle:
    has_xy = v.x is not None and v.y is not None
    return Vehicle(id=v.id, vehicle_class=int(v.vehicle_class), s=float(v.s), lane_index=int(v.lane_index),
                   has_xy=has_xy, x=float(v.x) if has_xy else 0.0, y=float(v.y) if has_xy else 0.0,
                   speed=float(v.speed), length=float(v.length), width=float(v.width),
                   lateral_velocity=float(v.lateral_velocity), lane_change_direction=int(v.lane_change_direction))


def lane_to_msg(lane: sc.Lane) -> Lane:
    end_known = lane.distance_to_end is not None
    return Lane(index=int(lane.index), passable=bool(lane.passable),
                distance_to_start=float(lane.distance_to_start), end_known=end_known,
                distance_to_end=float(lane.distance_to_end) if end_known else 0.0,
                speed_limit=float(lane.speed_limit))


def sign_to_msg(sign: sc.TrafficSign) -> TrafficSign:
    return TrafficSign(id=sign.id, kind=int(sign.kind), s=float(sign.s), lane_index=int(sign.lane_index),
                       distance=float(sign.distance), value=float(sign.value))


def ego_to_msg(ego: sc.EgoState) -> EgoState:
    return EgoState(s=float(ego.s), lane_index=int(ego.lane_index), speed=float(ego.speed),
                    desired_speed=float(ego.desired_speed), length=float(ego.length), width=float(ego.width),
                    lane_change_in_progress=bool(ego.lane_change_in_progress),
                    lane_change_direction=int(ego.lane_change_direction))


def scene_to_messages(scene: sc.Scene, stamp: Time | None = None) -> SceneMessages:
    """The four input messages of a scene, all with the scene's stamp (or ``stamp``) and frame."""
    stamp = seconds_to_stamp(scene.stamp) if stamp is None else stamp
    va = _header(VehicleArray(), stamp, scene.frame_id)
    va.vehicles = [vehicle_to_msg(v) for v in scene.vehicles]
    va.perception_range = float(scene.perception_range)
    la = _header(LaneArray(), stamp, scene.frame_id)
    la.lanes = [lane_to_msg(lane) for lane in scene.lanes]
    ta = _header(TrafficSignArray(), stamp, scene.frame_id)
    ta.signs = [sign_to_msg(s) for s in scene.signs]
    ego = _header(ego_to_msg(scene.ego), stamp, scene.frame_id)
    return SceneMessages(va, la, ta, ego)


# ------------------------------------------------------------------------------ msgs -> Scene

def _check_finite(where: str, value: float) -> None:
    if not math.isfinite(value):
        raise InputError(f"{where} must be finite, got {value!r}")


def _check_nonneg(where: str, value: float) -> None:
    _check_finite(where, value)
    if value < 0.0:
        raise InputError(f"{where} must be >= 0, got {value!r}")


def _check_positive(where: str, value: float) -> None:
    _check_finite(where, value)
    if value <= 0.0:
        raise InputError(f"{where} must be > 0, got {value!r}")


def _check_lane_index(where: str, value: int) -> None:
    if value < 0:
        raise InputError(f"{where} must be >= 0 (0 = rightmost lane), got {value}")


def _check_frame(topic: str, msg, frame_id: str | None) -> None:
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise InputError(f"{topic}.header.frame_id is {msg.header.frame_id!r}, expected {frame_id!r}")


def _speed(where: str, value: float, tolerance: float, clamped: list[str] | None) -> float:
    """A speed >= 0; values in [-tolerance, 0) are sensor noise: 0.0, noted in ``clamped``."""
    _check_finite(where, value)
    if value >= 0.0:
        return value
    if value >= -tolerance:
        if clamped is not None:
            clamped.append(f"{where} {value!r} clamped to 0 (tolerance {tolerance} m/s)")
        return 0.0
    raise InputError(f"{where} must be >= 0 (noise down to -{tolerance} m/s is clamped), got {value!r}")


def _direction(where: str, value: int) -> None:
    if value not in (-1, 0, 1):
        raise InputError(f"{where} must be -1, 0 or +1, got {value}")


def vehicle_from_msg(m: Vehicle, where: str = "vehicle", *,
                     negative_speed_tolerance: float = DEFAULT_NEGATIVE_SPEED_TOLERANCE,
                     clamped: list[str] | None = None) -> sc.Vehicle:
    if m.vehicle_class not in _CLASSES:
        raise InputError(f"{where}.vehicle_class {m.vehicle_class} is unknown "
                         f"(CLASS_UNKNOWN=0, CAR=1, TRUCK=2, MOTORCYCLE=3)")
    _check_finite(f"{where}.s", m.s)
    _check_lane_index(f"{where}.lane_index", m.lane_index)
    speed = _speed(f"{where}.speed", m.speed, negative_speed_tolerance, clamped)
    _check_positive(f"{where}.length", m.length)
    _check_positive(f"{where}.width", m.width)
    _check_finite(f"{where}.lateral_velocity", m.lateral_velocity)
    _direction(f"{where}.lane_change_direction", m.lane_change_direction)
    if m.has_xy:
        _check_finite(f"{where}.x", m.x)
        _check_finite(f"{where}.y", m.y)
    return sc.Vehicle(id=m.id, vehicle_class=sc.VehicleClass(m.vehicle_class), s=m.s, lane_index=m.lane_index,
                      speed=speed, length=m.length, width=m.width,
                      x=m.x if m.has_xy else None, y=m.y if m.has_xy else None,
                      lateral_velocity=m.lateral_velocity, lane_change_direction=m.lane_change_direction)


def lane_from_msg(m: Lane, where: str = "lane") -> sc.Lane:
    _check_lane_index(f"{where}.index", m.index)
    _check_nonneg(f"{where}.distance_to_start", m.distance_to_start)
    if m.end_known:
        _check_nonneg(f"{where}.distance_to_end", m.distance_to_end)
    _check_positive(f"{where}.speed_limit", m.speed_limit)
    return sc.Lane(index=m.index, passable=m.passable, distance_to_start=m.distance_to_start,
                   distance_to_end=m.distance_to_end if m.end_known else None, speed_limit=m.speed_limit)


def sign_from_msg(m: TrafficSign, where: str = "sign") -> sc.TrafficSign:
    if m.kind not in _KINDS:
        raise InputError(f"{where}.kind {m.kind} is unknown (KIND_UNKNOWN=0, LANE_STARTS=1, LANE_ENDS=2, "
                         f"SPEED_LIMIT=3)")
    _check_finite(f"{where}.s", m.s)
    _check_lane_index(f"{where}.lane_index", m.lane_index)
    _check_nonneg(f"{where}.distance", m.distance)
    _check_finite(f"{where}.value", m.value)
    return sc.TrafficSign(id=m.id, kind=sc.SignKind(m.kind), s=m.s, lane_index=m.lane_index,
                          distance=m.distance, value=m.value)


def ego_from_msg(m: EgoState, where: str = "ego", *,
                 negative_speed_tolerance: float = DEFAULT_NEGATIVE_SPEED_TOLERANCE,
                 clamped: list[str] | None = None) -> sc.EgoState:
    _check_finite(f"{where}.s", m.s)
    _check_lane_index(f"{where}.lane_index", m.lane_index)
    speed = _speed(f"{where}.speed", m.speed, negative_speed_tolerance, clamped)
    _check_positive(f"{where}.desired_speed", m.desired_speed)
    _check_positive(f"{where}.length", m.length)
    _check_positive(f"{where}.width", m.width)
    _direction(f"{where}.lane_change_direction", m.lane_change_direction)
    return sc.EgoState(s=m.s, lane_index=m.lane_index, speed=speed, desired_speed=m.desired_speed,
                       length=m.length, width=m.width, lane_change_in_progress=m.lane_change_in_progress,
                       lane_change_direction=m.lane_change_direction)


def _unique_ids(topic: str, items: Sequence, key) -> None:
    seen: set = set()
    for i, item in enumerate(items):
        k = key(item)
        if k in seen:
            raise InputError(f"{topic}[{i}]: duplicate {k!r}")
        seen.add(k)


def scene_from_messages(vehicles: VehicleArray, lanes: LaneArray, signs: TrafficSignArray, ego: EgoState, *,
                        frame_id: str | None = DEFAULT_FRAME,
                        max_objects: int = DEFAULT_MAX_OBJECTS,
                        negative_speed_tolerance: float = DEFAULT_NEGATIVE_SPEED_TOLERANCE,
                        clamped: list[str] | None = None) -> sc.Scene:
    """Build and validate the Scene of four input messages.

    ``Scene.stamp`` is the stamp of ``vehicles`` (matching the four stamps is the caller's job, see
    :mod:`scene_decider.nodes.sync`). ``frame_id=None`` accepts any frame as long as all four agree.
    Speeds in [-``negative_speed_tolerance``, 0) become 0, each noted in ``clamped`` when given.
    Raises :class:`InputError` naming the topic and field of the first problem found.
    """
    frame = vehicles.header.frame_id if frame_id is None else frame_id
    for topic, msg in (("vehicles", vehicles), ("lanes", lanes), ("signs", signs), ("ego", ego)):
        _check_frame(topic, msg, frame)
    n_obj = len(vehicles.vehicles) + len(lanes.lanes) + len(signs.signs)
    if n_obj > max_objects:
        raise InputError(f"{len(vehicles.vehicles)} vehicles + {len(lanes.lanes)} lanes + "
                         f"{len(signs.signs)} signs = {n_obj} objects exceed the limit of {max_objects}")
    for topic, msg in (("vehicles", vehicles), ("lanes", lanes), ("signs", signs), ("ego", ego)):
        if not 0 <= msg.header.stamp.nanosec < 1_000_000_000:
            raise InputError(f"{topic}.header.stamp.nanosec {msg.header.stamp.nanosec} is not in [0, 1e9)")
    _check_nonneg("vehicles.perception_range", vehicles.perception_range)
    tol = {"negative_speed_tolerance": negative_speed_tolerance, "clamped": clamped}
    e = ego_from_msg(ego, **tol)
    vs = tuple(vehicle_from_msg(m, f"vehicles[{i}]", **tol) for i, m in enumerate(vehicles.vehicles))
    ls = tuple(lane_from_msg(m, f"lanes[{i}]") for i, m in enumerate(lanes.lanes))
    ss = tuple(sign_from_msg(m, f"signs[{i}]") for i, m in enumerate(signs.signs))
    _unique_ids("vehicles", vs, lambda v: v.id)
    _unique_ids("lanes", ls, lambda ln: ln.index)
    _unique_ids("signs", ss, lambda s: s.id)
    if not any(ln.index == e.lane_index for ln in ls):
        raise InputError(f"ego.lane_index {e.lane_index} is not in lanes (indices "
                         f"{sorted(ln.index for ln in ls)})")
    scene = sc.Scene(stamp=stamp_to_seconds(vehicles.header.stamp), ego=e, vehicles=vs, lanes=ls, signs=ss,
                     frame_id=frame, perception_range=vehicles.perception_range)
    try:
        sc.validate_scene(scene, max_objects=max_objects)
    except InputError:
        raise
    except sc.SceneValidationError as err:
        raise InputError(str(err)) from err
    return scene


# ---------------------------------------------------------------------------- commands

def scene_from_node_inputs(messages: Sequence, param, clamped: list[str] | None = None) -> sc.Scene:
    """:func:`scene_from_messages` of a matched input set with a node's input parameters.

    ``param(name)`` reads the node's parameter ``frame_id`` ("" accepts any common frame),
    ``max_objects`` and ``negative_speed_tolerance``: the decider and the safety gate build their
    scenes through this one call, so both validate the same set the same way.
    """
    return scene_from_messages(*messages, frame_id=param("frame_id") or None, max_objects=int(param("max_objects")),
                               negative_speed_tolerance=float(param("negative_speed_tolerance")), clamped=clamped)


def command_msg(action: int, stamp: Time, source: str, *, q_values: Sequence[float] = (), confidence: float = 0.0,
                approved: bool = False, proposed_action: int | None = None,
                reason: int = LaneChangeCommand.REASON_NONE, reason_text: str = "",
                frame_id: str = DEFAULT_FRAME) -> LaneChangeCommand:
    """A LaneChangeCommand; ``proposed_action`` defaults to ``action``."""
    msg = LaneChangeCommand(action=int(action), source=source, q_values=[float(q) for q in q_values],
                            confidence=float(confidence), approved=bool(approved),
                            proposed_action=int(action if proposed_action is None else proposed_action),
                            reason=int(reason), reason_text=reason_text)
    return _header(msg, stamp, frame_id)
