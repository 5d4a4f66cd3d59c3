"""The agent's observation on the ring road, pure: a Scene from SUMO's subscription results and the scenario.

No SUMO here: :class:`RingSensor` turns what libsumo's context subscription around the ego returns
(``{vehicle_id: {var_id: value}}`` with the variables of :data:`CONTEXT_VARS`) plus the ego's
odometer state into a :class:`scene_decider.scene.Scene`. :class:`sumo_bridge.sim.SumoSimulation`
owns libsumo, reads the results and calls it; tests build the results by hand.

Ring positions [m] are in ``[0, ring_length)``: the offset of the vehicle's edge (``EDGES`` in
order, ``edge_length`` each) plus its lane position. SUMO's lane position is the vehicle's front;
Scene positions are centres, so half the vehicle's length is subtracted. See
:meth:`RingSensor.scene` for what the Scene holds.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

# TraCI variable ids (traci.constants is a pure-Python module shared by libsumo and TraCI)
from traci.constants import (VAR_LANE_INDEX, VAR_LANEPOSITION, VAR_LANEPOSITION_LAT, VAR_ROAD_ID, VAR_SPEED,
                             VAR_SPEED_LAT)

from scene_decider.scene import EgoState, Lane, Scene, SignKind, TrafficSign, Vehicle, VehicleClass
from sumo_bridge.driver_types import MAX_VEHICLE_LENGTH
from sumo_bridge.scenarios import EDGES, EGO_ID, FastLaneSection, ScenarioSpec

#: variables of the context subscription around the ego, in the order SUMO is asked for them
CONTEXT_VARS = (VAR_ROAD_ID, VAR_LANEPOSITION, VAR_LANE_INDEX, VAR_SPEED, VAR_SPEED_LAT, VAR_LANEPOSITION_LAT)

#: one vehicle's context-subscription result: {var_id: value} for the ids of CONTEXT_VARS
SubscriptionResults = Mapping[str, Mapping[int, Any]]


@dataclass(frozen=True)
class VehicleInfo:
    """What SUMO's subscription does not return about a vehicle: known from the placement."""

    vehicle_class: VehicleClass
    length: float  # [m]
    width: float  # [m]


@dataclass(frozen=True)
class EgoReading:
    """The ego's state that is not in the subscription results (SI units)."""

    laps: int  # completed laps at the last odometer update
    last_ring: float  # [m] the ego's centre ring position at that update
    lateral_position: float  # [m] SUMO's lateral offset from the lane's centre (left positive)
    lateral_speed: float  # [m/s] SUMO's lateral speed (left positive, REP-103)
    requested_direction: int  # +1 / -1: the last lane change requested (direction while SUMO's is 0)
    desired_speed: float  # [m/s]


#: [m] the shortest ``sensor_range`` (SimConfig, the Gymnasium envs and the bridge's parameter alike): above half
#: the longest vehicle type (7.25 m) with a margin, so that the stated perception_range is >= 0.75 m, never the
#: 0 that means "unknown"; inclusive, as a ROS parameter range is
SENSOR_RANGE_MIN = 8.0
assert SENSOR_RANGE_MIN > MAX_VEHICLE_LENGTH / 2.0, "SENSOR_RANGE_MIN must exceed half the longest vehicle type"
#: why (one text for perception_range, SimConfig and the bridge's parameter)
SENSOR_RANGE_REASON = (f"half the longest vehicle type, {MAX_VEHICLE_LENGTH / 2.0:g} m, and a margin: vehicles are "
                       "listed by their centre, so a shorter range guarantees (almost) none, and a stated "
                       "perception_range of 0 means 'unknown' to the gate")


def perception_range(sensor_range: float) -> float:
    """[m] the range in which every vehicle any part of which lies is listed.

    Vehicles are listed by their centre within ``sensor_range``, so the guarantee is
    ``sensor_range`` minus half the longest vehicle type. A ``sensor_range`` below
    :data:`SENSOR_RANGE_MIN` is refused (ValueError): at or below that half length it would guarantee
    nothing, the Scene's 0 means "unknown", and the gate would then assume its own horizon for space
    nobody saw.
    """
    if not sensor_range >= SENSOR_RANGE_MIN:
        raise ValueError(f"sensor_range must be >= {SENSOR_RANGE_MIN:g} m ({SENSOR_RANGE_REASON}), "
                         f"got {sensor_range!r}")
    return sensor_range - MAX_VEHICLE_LENGTH / 2.0


def sign_distance(spec: ScenarioSpec, lane_index: int, point: float, kind: SignKind) -> float:
    """[m] how far before ring position ``point`` the sign of ``kind`` for that lane stands (0: no sign)."""
    for sign in spec.signs:
        gap = (sign.position + sign.distance - point) % spec.ring_length
        if sign.kind == kind and sign.lane_index == lane_index and min(gap, spec.ring_length - gap) < 1e-6:
            return sign.distance
    return 0.0


class RingSensor:
    """The agent's sensor on the ring of ``spec``: vehicles within ``sensor_range`` [m] along the ring."""

    def __init__(self, spec: ScenarioSpec, sensor_range: float) -> None:
        self.spec = spec
        self.sensor_range = sensor_range
        self.perception_range = perception_range(sensor_range)
        #: [m] ring position where each edge begins
        self.offsets = {e: k * spec.edge_length for k, e in enumerate(EDGES)}
        # (section, sign distance before its start, before its end) of every fast lane
        self._fast: tuple[tuple[FastLaneSection, float, float], ...] = tuple(
            (f, sign_distance(spec, f.lane_index, f.start, SignKind.LANE_STARTS),
             sign_distance(spec, f.lane_index, f.end, SignKind.LANE_ENDS)) for f in spec.fast_lanes)

    def _offset(self, road: str) -> float:
        try:
            return self.offsets[road]
        except KeyError:
            raise ValueError(f"road {road!r} is not one of the ring's edges {EDGES}") from None

    def centre_ring(self, road: str, lane_position: float, length: float) -> float:
        """[m] ring position of the centre of a vehicle ``length`` long whose front is at ``lane_position``."""
        return (self._offset(road) + lane_position - length / 2.0) % self.spec.ring_length

    def scene(self, results: SubscriptionResults, info: Mapping[str, VehicleInfo], ego: EgoReading,
              stamp: float, centre_xy: Callable[[str, float], tuple[float, float]] | None = None) -> Scene:
        """The Scene at time ``stamp`` [s] from the subscription ``results`` (the ego's included).

        * vehicles: every vehicle whose centre is within ``sensor_range`` along the ring (ahead or
          behind, any lane); ``s`` = ego.s + signed ring distance; ``x``/``y`` from ``centre_xy(id,
          length)`` (map frame, centre) only if it is given; ``lateral_velocity`` SUMO's lateral
          speed (positive to the left) and, while the vehicle is off its lane's centre and moving
          sideways, its ``lane_change_direction``.
        * lanes: :meth:`lanes` at the ego's front.
        * signs: the scenario's signs up to ``sensor_range`` ahead of the ego's centre.
        * ego: odometer ``s`` (``last_ring`` and ``laps``, corrected for a wrap since then), lane,
          speed, desired speed, a lane change in progress while it is off its lane's centre (its
          direction from the lateral speed, else the requested one).
        * perception_range: :func:`perception_range` of ``sensor_range``.

        ValueError if the results lack the ego, or name a vehicle without ``info`` or an unknown road.
        """
        ring_len = self.spec.ring_length
        half = ring_len / 2.0
        d_max = self.sensor_range
        if EGO_ID not in results:
            raise ValueError(f"the subscription results lack the ego {EGO_ID!r}")
        missing = [vid for vid in results if vid not in info]
        if missing:
            raise ValueError(f"no VehicleInfo for the vehicles {sorted(missing)}")
        ego_r = results[EGO_ID]
        ego_info = info[EGO_ID]
        ego_front = self._offset(ego_r[VAR_ROAD_ID]) + ego_r[VAR_LANEPOSITION]
        ego_ring = (ego_front - ego_info.length / 2.0) % ring_len
        ego_s = ego_ring + ego.laps * ring_len
        # the odometer is updated after every few steps; guard against a wrap since then
        if ego_ring < ego.last_ring - half:
            ego_s += ring_len
        elif ego_ring > ego.last_ring + half:
            ego_s -= ring_len
        vehicles = []
        for vid, r in results.items():
            if vid == EGO_ID:
                continue
            vi = info[vid]
            ring = self._offset(r[VAR_ROAD_ID]) + r[VAR_LANEPOSITION] - vi.length / 2.0
            ds = (ring - ego_ring + half) % ring_len - half
            if -d_max <= ds <= d_max:
                x = y = None
                if centre_xy is not None:
                    x, y = centre_xy(vid, vi.length)
                lat_speed = r[VAR_SPEED_LAT]  # SUMO: positive to the left, as REP-103
                direction = 0
                if abs(r[VAR_LANEPOSITION_LAT]) > 1e-6 and lat_speed != 0.0:  # off the centre and moving
                    direction = 1 if lat_speed > 0 else -1
                vehicles.append(Vehicle(vid, vi.vehicle_class, ego_s + ds, r[VAR_LANE_INDEX], r[VAR_SPEED],
                                        vi.length, vi.width, x, y, lat_speed, direction))
        signs = []
        for sign in self.spec.signs:
            ahead = (sign.position - ego_ring) % ring_len
            if ahead <= d_max:
                signs.append(TrafficSign(sign.id, SignKind(sign.kind), ego_s + ahead, sign.lane_index,
                                         sign.distance))
        in_progress = abs(ego.lateral_position) > 1e-6  # off the lane's centre: mid-manoeuvre
        direction = 0
        if in_progress:
            direction = 1 if ego.lateral_speed > 0 else (-1 if ego.lateral_speed < 0 else ego.requested_direction)
        ego_state = EgoState(s=ego_s, lane_index=ego_r[VAR_LANE_INDEX], speed=ego_r[VAR_SPEED],
                             desired_speed=ego.desired_speed, length=ego_info.length, width=ego_info.width,
                             lane_change_in_progress=in_progress, lane_change_direction=direction)
        return Scene(stamp=stamp, ego=ego_state, vehicles=tuple(vehicles), lanes=self.lanes(ego_front % ring_len),
                     signs=tuple(signs), perception_range=self.perception_range)

    def lanes(self, front: float) -> tuple[Lane, ...]:
        """Lanes at the ego's front ring position ``front`` [m].

        The base lanes (always passable, no known start or end) and a fast lane once the ego's front
        has passed the sign announcing its start (``passable`` False and ``distance_to_start`` until
        it begins); its ``distance_to_end`` is known from the end sign on. Distances are measured
        from the ego's front bumper.
        """
        spec = self.spec
        limit = spec.speed_limit
        lanes = [Lane(i, True, 0.0, None, limit) for i in range(spec.base_lanes)]
        ring_len = spec.ring_length
        for section, start_sign, end_sign in self._fast:
            past_start = (front - section.start) % ring_len
            if past_start < section.length:
                to_end = section.length - past_start
                lanes.append(Lane(section.lane_index, True, 0.0, to_end if to_end <= end_sign else None, limit))
            else:
                to_start = (section.start - front) % ring_len
                if to_start <= start_sign:
                    lanes.append(Lane(section.lane_index, False, to_start, None, limit))
        return tuple(lanes)
