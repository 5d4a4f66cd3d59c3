"""The safety gate's checks of a lane-change proposal, including the RSS safe longitudinal distance.

Pure functions over :class:`scene_decider.scene.Scene` (no rclpy); the ``safety_gate`` node is a thin
adapter around :func:`gate_decision`.

RSS (Shalev-Shwartz, Shammah, Shashua, "On a Formal Model of Safe and Scalable Self-driving Cars",
2017; Intel's ad-rss-lib implements it). Two vehicles in the same lane, same direction: the rear one
(speed ``v_r``) reacts within its response time ``rho``, accelerating by at most ``accel_max`` (and
not beyond ``max_speed_on_acceleration``), then brakes with at least ``brake_min``; the front one
(speed ``v_f``) brakes with at most ``brake_max``. The gap between the bumpers must be at least::

    d_min = max(0, v_r rho + accel_max rho^2 / 2 + (v_r + rho accel_max)^2 / (2 brake_min)
                   - v_f^2 / (2 brake_max))

(the speed reached after ``rho`` is capped at ``max_speed_on_acceleration``), and at least
``min_distance``. A lane change to the target lane is allowed only if the ego keeps ``d_min`` to
the leader there (ego rear, leader front: ego dynamics for the rear, the other's braking for the
front) and the follower there keeps ``d_min`` to the ego (follower rear with the other vehicles'
dynamics, ego front).

ad-rss-lib reference values (``ad::rss::world::RssDynamics`` as used by its examples and by the
CARLA RSS sensor): ``accel_max`` 3.5 m/s^2, ``brake_max`` 8 m/s^2, ``brake_min`` 4 m/s^2,
``brake_min_correct`` 3 m/s^2 (not used: lateral/opposite-direction cases only),
``max_speed_on_acceleration`` 100 m/s, ``response_time`` 1 s for the ego and 2 s for other
vehicles. :meth:`RssParams.ad_rss_reference` returns them. They are tuned for real cars at motorway
speeds; ``config/safety_gate.param.yaml`` uses the dynamics of the SUMO scenarios instead (method.md:
accel 2.6, decel 4.5 m/s^2, time headway 0.5 s), and :class:`RssParams` defaults to the ad-rss-lib
values, so a gate started without a parameter file is the conservative one.

What the gate adds to textbook RSS (docs/safety.md states every guarantee and its limits):

* input age: the scene is ``now - scene.stamp`` old when the gate decides; that age is added to
  every response time, i.e. each vehicle is assumed to have kept accelerating (ego included) for
  that long before anyone reacts;
* perception horizon: space beyond the range the object lists cover is not free. A stopped
  vehicle just beyond the horizon ahead, and a vehicle at ``unseen_speed_factor`` x the target
  lane's speed limit just beyond it behind, must both be at an RSS-safe distance
  (``BEYOND_HORIZON`` otherwise). The horizon is ``perception_horizon``, lowered by the scene's
  own ``perception_range`` when it states one;
* vehicles moving into the target lane (``lane_change_direction`` or a lateral speed above
  ``lateral_speed_threshold`` towards it) count as occupying it;
* a dead-end target lane must continue at least the ego's RSS stopping distance (response time
  plus braking with ``brake_min``) plus ``min_distance_to_lane_end``;
* every input is validated first (:func:`scene_decider.scene.validate_scene`, the proposal's
  fields, both stamps two-sided): anything non-finite, out of range, malformed or stamped more
  than ``max_future_stamp`` ahead of the gate's clock is rejected, never approved and never an
  exception; the arithmetic is overflow-safe for any finite double and every comparison is
  written so that NaN rejects.

Order of the checks in :func:`gate_decision` (the first that fails is the reason): gate clock and
input ages finite, gate parameters valid (INVALID_INPUT) -> proposal well-formed (INVALID_INPUT)
and not from the future (STALE_PROPOSAL) -> KEEP (approved; a decider fallback is reported as
DECIDER_FALLBACK; a KEEP failing an earlier check is answered with that reason, its action stays
KEEP) -> input present, valid (INVALID_INPUT), not from the future and not older than ``max_input_age``
(STALE_INPUT) -> proposal not older than ``max_proposal_age`` -> no lane change in progress, and
none approved in the last ``min_time_between_changes`` -> target lane exists -> target lane
passable (begun, and continuing far enough) -> RSS against every vehicle occupying the target lane,
nearest first (UNSAFE_LEADER / UNSAFE_FOLLOWER) -> RSS against unseen vehicles at the horizon.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

from scene_decider.scene import Action, Lane, Scene, SceneValidationError, Vehicle, validate_scene


class Reason(IntEnum):
    """Why the gate decided as it did; values equal ``scene_decider_msgs/LaneChangeCommand.REASON_*``."""

    NONE = 0
    NO_TARGET_LANE = 1
    LANE_NOT_PASSABLE = 2
    UNSAFE_LEADER = 3
    UNSAFE_FOLLOWER = 4
    CHANGE_IN_PROGRESS = 5
    STALE_INPUT = 6
    STALE_PROPOSAL = 7
    WATCHDOG = 8
    INVALID_INPUT = 9
    DECIDER_FALLBACK = 10
    BEYOND_HORIZON = 11


@dataclass(frozen=True)
class LongitudinalDynamics:
    """RSS longitudinal dynamics of one vehicle (ad-rss-lib ``RssDynamics.alpha_lon`` + response time)."""

    accel_max: float = 3.5  # [m/s^2] most the vehicle accelerates during its response time (ad-rss: 3.5)
    brake_min: float = 4.0  # [m/s^2] least braking it applies after its response time (ad-rss: 4)
    brake_max: float = 8.0  # [m/s^2] hardest it can brake, assumed for a vehicle in front (ad-rss: 8)
    response_time: float = 1.0  # [s] (ad-rss: 1 s for the ego, 2 s for other vehicles)
    max_speed_on_acceleration: float = 100.0  # [m/s] cap on the speed reached while responding (ad-rss: 100)

    def validate(self, name: str = "dynamics") -> None:
        for attr in ("accel_max", "response_time"):
            _check_param(f"{name}.{attr}", getattr(self, attr), positive=False)
        for attr in ("brake_min", "brake_max", "max_speed_on_acceleration"):
            _check_param(f"{name}.{attr}", getattr(self, attr), positive=True)
        if not self.brake_max >= self.brake_min:  # ad-rss-lib: brakeMax >= brakeMin (a leader brakes hardest)
            raise ValueError(f"{name}.brake_max ({self.brake_max!r}) must be >= {name}.brake_min ({self.brake_min!r})")


def _check_param(name: str, value, *, positive: bool) -> None:
    ok = _is_real(value) and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}, got {value!r}")


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class RssParams:
    """Parameters of the gate's checks (the ``safety_gate`` node's ROS parameters mirror them)."""

    ego: LongitudinalDynamics = field(default_factory=LongitudinalDynamics)
    other: LongitudinalDynamics = field(default_factory=lambda: LongitudinalDynamics(response_time=2.0))
    min_distance: float = 0.0  # [m] lower bound of the required bumper gap (ad-rss min_longitudinal_safety_distance)
    max_input_age: float = 0.5  # [s] object lists older than this (vs. now) -> STALE_INPUT; 0 disables
    max_proposal_age: float = 0.5  # [s] proposals older than this -> STALE_PROPOSAL; 0 disables
    min_time_between_changes: float = 2.0  # [s] after an approved change, no new one (the change's duration)
    #: [m] the target lane must continue at least the ego's RSS stopping distance plus this margin
    min_distance_to_lane_end: float = 0.0
    #: [m] along the road, ahead and behind the ego's centre, the range the object lists cover (every vehicle
    #: any part of which is within it is listed); a scene's own perception_range > 0 lowers it
    perception_horizon: float = 80.0
    #: [-] an unseen vehicle just beyond the horizon behind is assumed to drive this x the target lane's limit
    unseen_speed_factor: float = 1.2
    #: [m/s] a vehicle whose lateral speed towards the target lane exceeds this counts as changing into it
    lateral_speed_threshold: float = 0.2
    #: [s] stamps (object lists, proposals) up to this far ahead of the gate's clock are accepted (clock skew)
    max_future_stamp: float = 0.05

    @classmethod
    def ad_rss_reference(cls, **overrides) -> "RssParams":
        """The ad-rss-lib reference dynamics (also the defaults), with optional field overrides."""
        return cls(**{"ego": LongitudinalDynamics(), "other": LongitudinalDynamics(response_time=2.0),
                      **overrides})

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        for who in ("ego", "other"):
            dyn = getattr(self, who)
            if not isinstance(dyn, LongitudinalDynamics):
                raise ValueError(f"{who} must be LongitudinalDynamics, got {dyn!r}")
            dyn.validate(who)
        for attr in ("min_distance", "max_input_age", "max_proposal_age", "min_time_between_changes",
                     "min_distance_to_lane_end", "lateral_speed_threshold", "max_future_stamp"):
            _check_param(attr, getattr(self, attr), positive=False)
        for attr in ("perception_horizon", "unseen_speed_factor"):
            _check_param(attr, getattr(self, attr), positive=True)


@dataclass(frozen=True)
class Proposal:
    """A lane-change proposal as the gate sees it.

    ``q_values`` / ``confidence`` are None when the caller has none (offline evaluation); from a
    message, an empty ``q_values`` means "not available" and is accepted, any other length than 3
    is malformed. ``fallback``: the decider fell back to KEEP (``REASON_DECIDER_FALLBACK``), with
    ``text`` its reason; a fallback with another action than KEEP is malformed.
    """

    action: int  # Action value (KEEP/LEFT/RIGHT); anything else is malformed
    stamp: float  # [s] stamp of the scene the proposal was made for
    q_values: tuple[float, ...] | None = None
    confidence: float | None = None  # [0, 1]
    fallback: bool = False
    text: str = ""


class GateResult(NamedTuple):
    approved: bool  # the proposed action passed every check (KEEP always does)
    reason: Reason
    text: str


def safe_longitudinal_distance(v_rear: float, v_front: float, rear: LongitudinalDynamics,
                               front: LongitudinalDynamics, min_distance: float = 0.0,
                               extra_response_time: float = 0.0) -> float:
    """RSS minimal safe bumper-to-bumper gap [m] between a rear and a front vehicle in one lane.

    ``v_rear``, ``v_front`` [m/s] >= 0. The rear vehicle uses its response time (plus
    ``extra_response_time`` [s], e.g. the age of the observation), ``accel_max``,
    ``max_speed_on_acceleration`` and ``brake_min``; the front vehicle its ``brake_max``.
    Never raises and never returns NaN: any non-finite, negative or overflowing input or
    intermediate gives ``math.inf`` (no gap is large enough).
    """
    values = (v_rear, v_front, min_distance, extra_response_time, rear.response_time, rear.accel_max,
              rear.brake_min, rear.max_speed_on_acceleration, front.brake_max)
    if not all(_is_real(x) and math.isfinite(x) and x >= 0 for x in values):
        return math.inf
    if not (rear.brake_min > 0 and front.brake_max > 0):
        return math.inf
    rho, a = rear.response_time + extra_response_time, rear.accel_max
    v_cap = max(v_rear, rear.max_speed_on_acceleration)
    v_end = v_rear + rho * a
    if a > 0 and v_end > v_cap:  # reaches the cap during the response time
        t_acc = (v_cap - v_rear) / a
        d_response = v_rear * t_acc + 0.5 * a * t_acc * t_acc + v_cap * (rho - t_acc)
        v_after = v_cap
    else:
        d_response = v_rear * rho + 0.5 * a * rho * rho
        v_after = v_end
    d_rear = d_response + v_after * v_after / (2.0 * rear.brake_min)  # products overflow to inf, never raise
    d_front = v_front * v_front / (2.0 * front.brake_max)
    need = d_rear - d_front  # inf - inf = nan: caught below
    if not math.isfinite(need):
        return math.inf
    return max(need, 0.0, min_distance)


def stopping_distance(speed: float, dyn: LongitudinalDynamics, extra_response_time: float = 0.0) -> float:
    """[m] distance a vehicle at ``speed`` covers until standstill: RSS response, then ``brake_min``."""
    return safe_longitudinal_distance(speed, 0.0, dyn, dyn, 0.0, extra_response_time)


def occupied_lanes(v: Vehicle, lateral_speed_threshold: float) -> set[int]:
    """Lanes a vehicle occupies for the gate: its own, plus the one it is changing into (by either signal)."""
    lanes = {v.lane_index}
    if v.lane_change_direction in (-1, 1):
        lanes.add(v.lane_index + v.lane_change_direction)
    if v.lateral_velocity > lateral_speed_threshold:
        lanes.add(v.lane_index + 1)
    elif v.lateral_velocity < -lateral_speed_threshold:
        lanes.add(v.lane_index - 1)
    return lanes


def _gap(rear_s: float, rear_length: float, front_s: float, front_length: float) -> float:
    """Bumper-to-bumper gap [m] between two vehicle centres (negative when they overlap)."""
    return (front_s - front_length / 2.0) - (rear_s + rear_length / 2.0)


def _clears(gap: float, need: float, *magnitudes: float) -> bool:
    """gap >= need with a margin for float rounding (1 um + a few ulps of the operands); NaN -> False."""
    margin = 1e-6 + 1e-15 * (sum(abs(m) for m in magnitudes) + abs(need))
    return gap >= need + margin


def check_proposal(proposal: Proposal, now: float, params: RssParams) -> GateResult | None:
    """INVALID_INPUT / STALE_PROPOSAL for a malformed or future-stamped proposal, else None."""
    action = proposal.action
    if isinstance(action, bool) or not isinstance(action, numbers.Integral) or action not in (0, 1, 2):
        return GateResult(False, Reason.INVALID_INPUT, f"proposal action {action!r} is not KEEP/LEFT/RIGHT")
    if not (_is_real(proposal.stamp) and math.isfinite(proposal.stamp)):
        return GateResult(False, Reason.INVALID_INPUT, f"proposal stamp {proposal.stamp!r} is not finite")
    q = proposal.q_values
    if q is not None:
        if len(q) not in (0, 3):
            return GateResult(False, Reason.INVALID_INPUT, f"proposal has {len(q)} Q-values (need 3, or none)")
        if not all(_is_real(x) and math.isfinite(x) for x in q):
            return GateResult(False, Reason.INVALID_INPUT, f"proposal Q-values {list(q)!r} are not all finite")
    c = proposal.confidence
    if c is not None and not (_is_real(c) and 0.0 <= c <= 1.0):
        return GateResult(False, Reason.INVALID_INPUT, f"proposal confidence {c!r} is not in [0, 1]")
    if proposal.fallback and action != Action.KEEP:
        return GateResult(False, Reason.INVALID_INPUT,
                          f"a decider fallback must be KEEP, got {Action(action).name}")
    if not (proposal.stamp - now <= params.max_future_stamp):
        return GateResult(False, Reason.STALE_PROPOSAL, f"proposal stamped {proposal.stamp - now:.3f} s in the "
                                                        f"future (max {params.max_future_stamp} s)")
    return None


def check_input_age(scene: Scene, now: float, params: RssParams, ego_age: float = 0.0) -> GateResult | None:
    """STALE_INPUT for object lists stamped in the future (beyond ``max_future_stamp``) or too old, else None.

    ``ego_age`` [s] >= 0: how much earlier than ``scene.stamp`` the ego state was stamped (it counts in the age).
    """
    age = now - scene.stamp + ego_age
    if not (age >= -params.max_future_stamp):
        return GateResult(False, Reason.STALE_INPUT, f"object lists stamped {-age:.3f} s in the future "
                                                     f"(max {params.max_future_stamp} s)")
    if params.max_input_age > 0 and not (age <= params.max_input_age):
        return GateResult(False, Reason.STALE_INPUT,
                          f"object lists are {age:.3f} s old (max {params.max_input_age} s)")
    return None


_last_valid: list[Scene | None] = [None]  # the last scene that passed validate_scene (by identity)


def gate_decision(scene: Scene | None, proposal: Proposal, now: float, params: RssParams = RssParams(), *,
                  last_change_stamp: float | None = None, ego_age: float = 0.0,
                  map_age: float = 0.0) -> GateResult:
    """Check one proposal against the newest scene; returns (approved, reason, text). Never raises.

    ``now`` [s] is the gate's clock, in the time base of the stamps. ``last_change_stamp`` [s] is the
    time the gate last approved a lane change (None if never). ``ego_age`` / ``map_age`` [s]: how
    much earlier than ``scene.stamp`` (the vehicles' stamp) the ego state / the lane list were
    stamped (the synchronizer's ``MatchedSet.ages_ns``; values < 0, stamped later, count as 0): the
    ego's age counts in the scene's age everywhere, the older of the two in the lane-end check
    (with ``sync_policy: latest_map`` the lane list can be up to ``map_max_age`` old). The action
    to execute is the proposal's action when approved, else KEEP. Any input the checks cannot
    judge (malformed scene, proposal, parameters, clock or ages) is rejected with ``INVALID_INPUT``.
    """
    try:
        return _decide(scene, proposal, now, params, last_change_stamp, ego_age, map_age)
    except Exception as exc:  # noqa: BLE001 - fail closed: an unexpected input is never an approval
        return GateResult(False, Reason.INVALID_INPUT, f"input the gate cannot judge: {type(exc).__name__}: {exc}")


def _decide(scene: Scene | None, proposal: Proposal, now: float, params: RssParams,
            last_change_stamp: float | None, ego_age: float, map_age: float) -> GateResult:
    if not (_is_real(now) and math.isfinite(now)):
        return GateResult(False, Reason.INVALID_INPUT, f"gate clock {now!r} is not finite")
    if not all(_is_real(a) and math.isfinite(a) for a in (ego_age, map_age)):
        return GateResult(False, Reason.INVALID_INPUT, f"input ages (ego {ego_age!r}, map {map_age!r}) are not finite")
    ego_age, map_age = max(0.0, float(ego_age)), max(0.0, float(map_age))
    try:
        params.validate()
    except ValueError as exc:
        return GateResult(False, Reason.INVALID_INPUT, f"gate parameters invalid: {exc}")
    bad = check_proposal(proposal, now, params)
    if bad is not None:
        return bad
    action = Action(proposal.action)
    if action == Action.KEEP:
        if proposal.fallback:
            return GateResult(True, Reason.DECIDER_FALLBACK, proposal.text or "decider fallback")
        return GateResult(True, Reason.NONE, "keep lane")
    if scene is None:
        return GateResult(False, Reason.STALE_INPUT, "no object lists received yet")
    if scene is not _last_valid[0]:  # Scenes are frozen: one that passed once passes again (the node asks per proposal)
        try:
            validate_scene(scene, max_objects=len(scene.vehicles) + len(scene.lanes) + len(scene.signs))
        except SceneValidationError as exc:
            return GateResult(False, Reason.INVALID_INPUT, f"invalid object lists: {exc}")
        if all(isinstance(getattr(scene, f), tuple) for f in ("vehicles", "lanes", "signs")):
            _last_valid[0] = scene  # only immutable contents: a list inside a frozen Scene can still change
    stale = check_input_age(scene, now, params, ego_age)
    if stale is not None:
        return stale
    if params.max_proposal_age > 0 and not (now - proposal.stamp <= params.max_proposal_age):
        return GateResult(False, Reason.STALE_PROPOSAL,
                          f"proposal is {now - proposal.stamp:.3f} s old (max {params.max_proposal_age} s)")
    ego = scene.ego
    if ego.lane_change_in_progress or ego.lane_change_direction != 0:  # either signal: a change is under way
        return GateResult(False, Reason.CHANGE_IN_PROGRESS, "the ego is changing lanes" + (
            "" if ego.lane_change_in_progress else f" (lane_change_direction {ego.lane_change_direction:+d})"))
    if last_change_stamp is not None:
        since = now - last_change_stamp if _is_real(last_change_stamp) else math.nan
        if not (since >= params.min_time_between_changes):
            return GateResult(False, Reason.CHANGE_IN_PROGRESS,
                              f"last lane change approved {since:.3f} s ago "
                              f"(min {params.min_time_between_changes} s between changes)")
    target = ego.lane_index + (1 if action == Action.LEFT else -1)
    lane = scene.lane(target)
    if lane is None:
        return GateResult(False, Reason.NO_TARGET_LANE, f"no lane {target} {action.name.lower()} of lane "
                                                        f"{ego.lane_index}")
    age = max(0.0, now - scene.stamp) + ego_age  # the scene is this old: everyone kept going for that long
    bad = _check_lane(lane, ego.speed, max(0.0, now - scene.stamp) + max(ego_age, map_age), params)
    if bad is not None:
        return bad
    bad = _check_vehicles(scene, target, age, params)
    if bad is not None:
        return bad
    bad = _check_horizon(scene, lane, age, params)
    if bad is not None:
        return bad
    return GateResult(True, Reason.NONE, f"lane {target} is free (RSS, horizon {_horizon(scene, params):.1f} m)")


def _check_lane(lane: Lane, ego_speed: float, age: float, params: RssParams) -> GateResult | None:
    if not lane.passable or not (lane.distance_to_start <= 0.0):
        return GateResult(False, Reason.LANE_NOT_PASSABLE,
                          f"lane {lane.index} is not passable here" + (
                              f" (starts in {lane.distance_to_start:.1f} m)" if lane.distance_to_start > 0 else ""))
    if lane.distance_to_end is not None:
        need = stopping_distance(ego_speed, params.ego, age) + params.min_distance_to_lane_end
        if not _clears(lane.distance_to_end, need):
            return GateResult(False, Reason.LANE_NOT_PASSABLE,
                              f"lane {lane.index} ends in {lane.distance_to_end:.1f} m, less than the ego's "
                              f"stopping distance + margin {need:.1f} m")
    return None


def _check_vehicles(scene: Scene, target: int, age: float, params: RssParams) -> GateResult | None:
    """RSS against every vehicle occupying the target lane, nearest first (pairwise: a slow second leader counts)."""
    ego = scene.ego
    on_target = sorted((v for v in scene.vehicles if target in occupied_lanes(v, params.lateral_speed_threshold)),
                       key=lambda v: abs(v.s - ego.s))
    for v in on_target:
        moving = "" if v.lane_index == target else f" (changing from lane {v.lane_index})"
        if v.s >= ego.s:
            gap = _gap(ego.s, ego.length, v.s, v.length)
            need = safe_longitudinal_distance(ego.speed, v.speed, params.ego, params.other, params.min_distance, age)
            if not _clears(gap, need, ego.s, v.s):
                return GateResult(False, Reason.UNSAFE_LEADER,
                                  f"gap {gap:.2f} m to leader {v.id}{moving} on lane {target} < RSS {need:.2f} m")
        else:
            gap = _gap(v.s, v.length, ego.s, ego.length)
            need = safe_longitudinal_distance(v.speed, ego.speed, params.other, params.ego, params.min_distance, age)
            if not _clears(gap, need, ego.s, v.s):
                return GateResult(False, Reason.UNSAFE_FOLLOWER,
                                  f"gap {gap:.2f} m to follower {v.id}{moving} on lane {target} < RSS {need:.2f} m")
    return None


def _horizon(scene: Scene, params: RssParams) -> float:
    """[m] the range the gate may treat as observed: the parameter, lowered by the scene's own range."""
    if scene.perception_range > 0:
        return min(params.perception_horizon, scene.perception_range)
    return params.perception_horizon


def _check_horizon(scene: Scene, lane: Lane, age: float, params: RssParams) -> GateResult | None:
    """Unseen space is not free: RSS to a stopped vehicle just beyond the horizon ahead and a fast one behind."""
    ego = scene.ego
    horizon = _horizon(scene, params)
    room = horizon - ego.length / 2.0  # ego bumper to the first unobserved point
    need_ahead = safe_longitudinal_distance(ego.speed, 0.0, params.ego, params.other, params.min_distance, age)
    if not _clears(room, need_ahead, ego.s):
        return GateResult(False, Reason.BEYOND_HORIZON,
                          f"RSS distance {need_ahead:.2f} m to a stopped vehicle ahead reaches beyond the "
                          f"perception horizon ({room:.2f} m from the ego's front)")
    v_unseen = params.unseen_speed_factor * lane.speed_limit
    need_behind = safe_longitudinal_distance(v_unseen, ego.speed, params.other, params.ego, params.min_distance, age)
    if not _clears(room, need_behind, ego.s):
        return GateResult(False, Reason.BEYOND_HORIZON,
                          f"RSS distance {need_behind:.2f} m to an unseen follower at {v_unseen:.1f} m/s reaches "
                          f"beyond the perception horizon ({room:.2f} m behind the ego's rear)")
    return None
