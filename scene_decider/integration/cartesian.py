"""Cartesian tracked objects + lane centrelines -> :class:`scene_decider.scene.Scene`, map-matched with shapely.

A working start for a stack whose perception reports objects as x, y, vx, vy in a Cartesian map
frame (ENU ``map``/``odom``, REP-103/105) and whose map gives lanes as centrelines: it builds the
Scene the decider and the gate read (``scene_decider.nodes.convert.scene_to_messages`` turns it
into the four input messages). docs/integration.md defines every field; this module fills them.

Frames and conventions:

* **map frame**: x, y [m], any fixed Cartesian frame; centrelines, objects and the ego are in it.
* **road frame** (``Scene.frame_id``, default ``road``): ``s`` [m] is the arc length along the
  *reference line* (by default the longest lane centreline), projected with
  ``shapely.LineString.project``; it grows in the driving direction. Lateral offsets are signed
  distances from the reference line, positive to the left (REP-103).
* **lane index**: 0 is the rightmost lane, indices grow to the left, whatever the map's own
  numbering (many datasets and OpenDRIVE count from the left or the centre line:
  :func:`left_counted_to_ours`). The
  order comes from geometry: lanes sorted by the signed lateral offset of their centreline midpoint.
* an object belongs to the lane whose centreline is nearest, if it is within half that lane's
  width (plus ``lane_margin``) and within the lane's extent along s; objects off every lane are
  dropped and counted (``MatchResult.dropped``).
* speeds: ``speed`` is the velocity along the matched lane's tangent (negative values, i.e. a
  track moving backwards, are clamped to 0 and counted in ``MatchResult.clamped_speeds``),
  ``lateral_velocity`` the component towards the left.

Assumes an open road (no ring: s is not wrapped) whose lanes do not cross one another.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from shapely.geometry import LineString, Point

from scene_decider.scene import (
    EgoState,
    Lane,
    Scene,
    SignKind,
    TrafficSign,
    Vehicle,
    VehicleClass,
)

_EPS = 0.5  # [m] half the baseline of the tangent's finite difference


def left_counted_to_ours(index_from_left: int, n_lanes: int) -> int:
    """A lane index counted from the left (0 = leftmost, as in many datasets and simulators) -> ours (0 = rightmost)."""
    if not 0 <= index_from_left < n_lanes:
        raise ValueError(f"lane {index_from_left} is not one of {n_lanes} lanes")
    return n_lanes - 1 - index_from_left


@dataclass(frozen=True)
class MapLane:
    """One lane of the map: its centreline in the driving direction and its attributes."""

    id: str
    centreline: Sequence[tuple[float, float]]  # [m] map-frame points, in the driving direction (>= 2)
    width: float = 3.5  # [m] > 0
    speed_limit: float = 13.89  # [m/s] > 0
    passable: bool = True  # open to traffic (False: closed, e.g. a hard shoulder)
    ends: bool = False  # the last point is a real end of the lane (it merges), not the map's extent


@dataclass(frozen=True)
class MapSign:
    """A traffic sign of the map: position in the map frame, the lane it concerns (map lane id)."""

    id: str
    kind: SignKind
    x: float  # [m]
    y: float  # [m]
    lane_id: str
    distance: float = 0.0  # [m] from the sign to where it applies
    value: float = 0.0  # speed limit [m/s] for SPEED_LIMIT


@dataclass(frozen=True)
class TrackedObject:
    """One tracked road user in the map frame (a perception stack's output)."""

    id: str
    x: float  # [m] centre
    y: float  # [m]
    vx: float  # [m/s]
    vy: float  # [m/s]
    length: float  # [m] > 0
    width: float = 1.8  # [m] > 0
    vehicle_class: VehicleClass = VehicleClass.CAR


@dataclass(frozen=True)
class EgoPose:
    """The ego from localization (pose) and odometry (speed)."""

    x: float  # [m] centre in the map frame
    y: float  # [m]
    speed: float  # [m/s] >= 0 (odometry)
    desired_speed: float  # [m/s] > 0: the set speed of the longitudinal controller
    length: float = 4.5  # [m]
    width: float = 1.8  # [m]
    lane_change_in_progress: bool = False  # from the lane-change executor
    lane_change_direction: int = 0  # +1 left, -1 right, 0 none


@dataclass
class MatchResult:
    """A built Scene and what the map matching had to leave out or change."""

    scene: Scene
    dropped: list[str] = field(default_factory=list)  # ids of objects on no lane (or beyond the range)
    clamped_speeds: list[str] = field(default_factory=list)  # ids whose along-lane speed was < 0


@dataclass(frozen=True)
class _LaneGeometry:
    lane: MapLane
    line: LineString
    index: int
    s_start: float  # [m] reference s of the first centreline point
    s_end: float  # [m] reference s of the last point


class CartesianAdapter:
    """Map-matches Cartesian objects onto lane centrelines and builds the Scene of one instant.

    ``lanes``: the map's lanes (any order, any ids). ``reference``: the s axis (default: the
    longest centreline). ``perception_range`` [m]: how far along s, ahead and behind the ego's
    centre, the tracker sees every vehicle (set it to what the sensors really cover: the gate
    treats the space beyond it as unknown); vehicles any part of which lies within it are listed
    and the Scene states it;
    ``lane_horizon`` [m]: lanes beginning further ahead are left out.
    """

    def __init__(self, lanes: Sequence[MapLane], reference: Sequence[tuple[float, float]] | None = None, *,
                 frame_id: str = "road", perception_range: float = 80.0, lane_horizon: float = 1000.0,
                 lane_margin: float = 0.25) -> None:
        if not lanes:
            raise ValueError("the map needs at least one lane")
        lines = {}
        for lane in lanes:
            if len(lane.centreline) < 2 or not lane.width > 0 or not lane.speed_limit > 0:
                raise ValueError(f"lane {lane.id!r}: needs >= 2 centreline points, width > 0 and speed_limit > 0")
            lines[lane.id] = LineString(lane.centreline)
        if len(lines) != len(lanes):
            raise ValueError("lane ids must be unique")
        self.reference = LineString(reference) if reference is not None else max(lines.values(), key=lambda g: g.length)
        try:
            range_ok = not isinstance(perception_range, bool) and math.isfinite(perception_range) and perception_range > 0
        except TypeError:
            range_ok = False
        if not range_ok:
            raise ValueError(f"perception_range must be a finite number of metres > 0, got {perception_range!r}: "
                             "the Scene's 0 means 'unknown' (the gate would assume its own horizon)")
        self.frame_id, self.perception_range = frame_id, float(perception_range)
        self.lane_horizon, self.lane_margin = float(lane_horizon), float(lane_margin)
        offsets = {lane.id: self.lateral_offset(lines[lane.id].interpolate(0.5, normalized=True)) for lane in lanes}
        order = sorted(lanes, key=lambda ln: offsets[ln.id])  # most negative (rightmost) first
        self.lanes = {ln.id: _LaneGeometry(ln, lines[ln.id], i, self.s_of(Point(ln.centreline[0])),
                                           self.s_of(Point(ln.centreline[-1]))) for i, ln in enumerate(order)}

    # ------------------------------------------------------------------ geometry
    def s_of(self, p: Point) -> float:
        """[m] arc length of the point's projection on the reference line."""
        return float(self.reference.project(p))

    @staticmethod
    def _tangent(line: LineString, s: float) -> tuple[float, float]:
        a = line.interpolate(max(s - _EPS, 0.0))
        b = line.interpolate(min(s + _EPS, line.length))
        dx, dy = b.x - a.x, b.y - a.y
        n = math.hypot(dx, dy)
        return (dx / n, dy / n) if n > 0 else (1.0, 0.0)

    def lateral_offset(self, p: Point, line: LineString | None = None) -> float:
        """[m] signed distance of ``p`` from ``line`` (default the reference), positive to the left."""
        line = self.reference if line is None else line
        s = line.project(p)
        q = line.interpolate(s)
        tx, ty = self._tangent(line, s)
        cross = tx * (p.y - q.y) - ty * (p.x - q.x)
        return math.copysign(p.distance(q), cross) if cross != 0 else 0.0

    def lane_index(self, lane_id: str) -> int:
        """Our index (0 = rightmost) of a map lane."""
        return self.lanes[lane_id].index

    def match(self, x: float, y: float) -> _LaneGeometry | None:
        """The lane a point lies on: nearest centreline within half its width (+ margin), within its s extent."""
        p = Point(x, y)
        s = self.s_of(p)
        best, best_d = None, math.inf
        for g in self.lanes.values():
            if not g.s_start <= s <= g.s_end:
                continue
            d = g.line.distance(p)
            if d <= g.lane.width / 2 + self.lane_margin and d < best_d:
                best, best_d = g, d
        return best

    # ------------------------------------------------------------------ the scene
    def scene(self, stamp: float, ego: EgoPose, objects: Sequence[TrackedObject],
              signs: Sequence[MapSign] = ()) -> MatchResult:
        """The Scene at ``stamp`` [s]; raises ValueError if the ego is on no lane."""
        g_ego = self.match(ego.x, ego.y)
        if g_ego is None:
            raise ValueError(f"the ego at ({ego.x:.2f}, {ego.y:.2f}) is on no lane of the map")
        ego_s = self.s_of(Point(ego.x, ego.y))
        ego_state = EgoState(s=ego_s, lane_index=g_ego.index, speed=float(ego.speed),
                             desired_speed=float(ego.desired_speed), length=ego.length, width=ego.width,
                             lane_change_in_progress=ego.lane_change_in_progress,
                             lane_change_direction=ego.lane_change_direction)
        result = MatchResult(scene=None)  # type: ignore[arg-type]
        vehicles = [v for v in (self._vehicle(o, ego_s, result) for o in objects) if v is not None]
        lanes = [ln for ln in (self._lane(g, ego_s) for g in self.lanes.values()) if ln is not None]
        extra = {"perception_range": self.perception_range} if "perception_range" in _fields(Scene) else {}
        result.scene = Scene(stamp=float(stamp), ego=ego_state, vehicles=tuple(vehicles), lanes=tuple(lanes),
                             signs=tuple(self._sign(sg) for sg in signs), frame_id=self.frame_id, **extra)
        return result

    def _vehicle(self, o: TrackedObject, ego_s: float, result: MatchResult) -> Vehicle | None:
        g = self.match(o.x, o.y)
        s = self.s_of(Point(o.x, o.y))
        if g is None or abs(s - ego_s) - o.length / 2 > self.perception_range:  # listed if any part is in range
            result.dropped.append(o.id)
            return None
        tx, ty = self._tangent(g.line, g.line.project(Point(o.x, o.y)))
        along, lateral = o.vx * tx + o.vy * ty, -o.vx * ty + o.vy * tx
        if along < 0:
            result.clamped_speeds.append(o.id)
        extra = {"lateral_velocity": lateral} if "lateral_velocity" in _fields(Vehicle) else {}
        return Vehicle(id=o.id, vehicle_class=VehicleClass(o.vehicle_class), s=s, lane_index=g.index,
                       speed=max(along, 0.0), length=o.length, width=o.width, x=o.x, y=o.y, **extra)

    def _lane(self, g: _LaneGeometry, ego_s: float) -> Lane | None:
        if g.s_end < ego_s or g.s_start - ego_s > self.lane_horizon:
            return None  # ended behind the ego, or begins beyond the horizon
        begun = g.s_start <= ego_s
        return Lane(index=g.index, passable=g.lane.passable and begun,
                    distance_to_start=max(0.0, g.s_start - ego_s),
                    distance_to_end=(g.s_end - ego_s) if g.lane.ends else None, speed_limit=g.lane.speed_limit)

    def _sign(self, sg: MapSign) -> TrafficSign:
        return TrafficSign(id=sg.id, kind=SignKind(sg.kind), s=self.s_of(Point(sg.x, sg.y)),
                           lane_index=self.lane_index(sg.lane_id), distance=sg.distance, value=sg.value)


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}
