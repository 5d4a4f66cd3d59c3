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

Order of the checks in :func:`gate_decision` (the first that fails is the reason):
KEEP (always approved) -> input present and not older than ``max_input_age`` -> proposal not
older than ``max_proposal_age`` -> no lane change in progress, and none approved in the last
``min_time_between_changes`` -> target lane exists -> target lane passable (begun, and at least
``min_distance_to_lane_end`` before its end) -> RSS leader -> RSS follower.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

from scene_decider.scene import Action, Scene, Vehicle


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
            value = getattr(self, attr)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name}.{attr} must be finite and >= 0, got {value!r}")
        for attr in ("brake_min", "brake_max", "max_speed_on_acceleration"):
            value = getattr(self, attr)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}.{attr} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class RssParams:
    """Parameters of the gate's checks (the ``safety_gate`` node's ROS parameters mirror them)."""

    ego: LongitudinalDynamics = field(default_factory=LongitudinalDynamics)
    other: LongitudinalDynamics = field(default_factory=lambda: LongitudinalDynamics(response_time=2.0))
    min_distance: float = 0.0  # [m] lower bound of the required bumper gap (ad-rss min_longitudinal_safety_distance)
    max_input_age: float = 0.5  # [s] object lists older than this (vs. now) -> STALE_INPUT; 0 disables
    max_proposal_age: float = 0.5  # [s] proposals older than this -> STALE_PROPOSAL; 0 disables
    min_time_between_changes: float = 2.0  # [s] after an approved change, no new one (the change's duration)
    min_distance_to_lane_end: float = 0.0  # [m] target lane must continue at least this far ahead

    @classmethod
    def ad_rss_reference(cls, **overrides) -> "RssParams":
        """The ad-rss-lib reference dynamics (also the defaults), with optional field overrides."""
        return cls(**{"ego": LongitudinalDynamics(), "other": LongitudinalDynamics(response_time=2.0),
                      **overrides})

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        self.ego.validate("ego")
        self.other.validate("other")
        for attr in ("min_distance", "max_input_age", "max_proposal_age", "min_time_between_changes",
                     "min_distance_to_lane_end"):
            value = getattr(self, attr)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{attr} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class Proposal:
    """A lane-change proposal as the gate sees it."""

    action: Action
    stamp: float  # [s] stamp of the scene the proposal was made for


class GateResult(NamedTuple):
    approved: bool  # the proposed action passed every check (KEEP always does)
    reason: Reason
    text: str


def safe_longitudinal_distance(v_rear: float, v_front: float, rear: LongitudinalDynamics,
                               front: LongitudinalDynamics, min_distance: float = 0.0) -> float:
    """RSS minimal safe bumper-to-bumper gap [m] between a rear and a front vehicle in one lane.

    ``v_rear``, ``v_front`` [m/s] >= 0. The rear vehicle uses its response time, ``accel_max``,
    ``max_speed_on_acceleration`` and ``brake_min``; the front vehicle its ``brake_max``.
    """
    rho, a = rear.response_time, rear.accel_max
    v_cap = max(v_rear, rear.max_speed_on_acceleration)
    if a > 0 and v_rear + rho * a > v_cap:  # reaches the cap during the response time
        t_acc = (v_cap - v_rear) / a
        d_response = v_rear * t_acc + 0.5 * a * t_acc ** 2 + v_cap * (rho - t_acc)
        v_after = v_cap
    else:
        d_response = v_rear * rho + 0.5 * a * rho ** 2
        v_after = v_rear + rho * a
    d_rear = d_response + v_after ** 2 / (2.0 * rear.brake_min)
    d_front = v_front ** 2 / (2.0 * front.brake_max)
    return max(d_rear - d_front, 0.0, min_distance)


def neighbours(scene: Scene, lane_index: int) -> tuple[Vehicle | None, Vehicle | None]:
    """The (leader, follower) of the ego on ``lane_index``: nearest vehicle with s >= ego.s / s < ego.s."""
    ego_s = scene.ego.s
    leader = follower = None
    for v in scene.vehicles:
        if v.lane_index != lane_index:
            continue
        if v.s >= ego_s:
            if leader is None or v.s < leader.s:
                leader = v
        elif follower is None or v.s > follower.s:
            follower = v
    return leader, follower


def _gap(rear_s: float, rear_length: float, front_s: float, front_length: float) -> float:
    """Bumper-to-bumper gap [m] between two vehicle centres (negative when they overlap)."""
    return (front_s - front_length / 2.0) - (rear_s + rear_length / 2.0)


def gate_decision(scene: Scene | None, proposal: Proposal, now: float, params: RssParams = RssParams(), *,
                  last_change_stamp: float | None = None) -> GateResult:
    """Check one proposal against the newest scene; returns (approved, reason, text).

    ``now`` [s] is the gate's clock, in the time base of the stamps. ``last_change_stamp`` [s] is the
    time the gate last approved a lane change (None if never). The action to execute is the
    proposal's action when approved, else KEEP.
    """
    action = Action(proposal.action)
    if action == Action.KEEP:
        return GateResult(True, Reason.NONE, "keep lane")
    if scene is None:
        return GateResult(False, Reason.STALE_INPUT, "no object lists received yet")
    if params.max_input_age > 0 and now - scene.stamp > params.max_input_age:
        return GateResult(False, Reason.STALE_INPUT,
                          f"object lists are {now - scene.stamp:.3f} s old (max {params.max_input_age} s)")
    if params.max_proposal_age > 0 and now - proposal.stamp > params.max_proposal_age:
        return GateResult(False, Reason.STALE_PROPOSAL,
                          f"proposal is {now - proposal.stamp:.3f} s old (max {params.max_proposal_age} s)")
    ego = scene.ego
    if ego.lane_change_in_progress:
        return GateResult(False, Reason.CHANGE_IN_PROGRESS, "the ego is changing lanes")
    if last_change_stamp is not None and now - last_change_stamp < params.min_time_between_changes:
        return GateResult(False, Reason.CHANGE_IN_PROGRESS,
                          f"last lane change approved {now - last_change_stamp:.3f} s ago "
                          f"(min {params.min_time_between_changes} s between changes)")
    target = ego.lane_index + (1 if action == Action.LEFT else -1)
    lane = scene.lane(target)
    if lane is None:
        return GateResult(False, Reason.NO_TARGET_LANE, f"no lane {target} {action.name.lower()} of lane "
                                                        f"{ego.lane_index}")
    if not lane.passable or lane.distance_to_start > 0.0:
        return GateResult(False, Reason.LANE_NOT_PASSABLE,
                          f"lane {target} is not passable here" + (
                              f" (starts in {lane.distance_to_start:.1f} m)" if lane.distance_to_start > 0 else ""))
    if lane.distance_to_end is not None and lane.distance_to_end < params.min_distance_to_lane_end:
        return GateResult(False, Reason.LANE_NOT_PASSABLE,
                          f"lane {target} ends in {lane.distance_to_end:.1f} m "
                          f"(min {params.min_distance_to_lane_end} m)")
    # RSS holds pairwise: check every vehicle on the target lane, nearest first, and report the nearest
    # violation (usually the immediate leader / follower, but a much slower second leader counts too).
    on_target = sorted((v for v in scene.vehicles if v.lane_index == target), key=lambda v: abs(v.s - ego.s))
    for v in on_target:
        if v.s >= ego.s:
            gap = _gap(ego.s, ego.length, v.s, v.length)
            need = safe_longitudinal_distance(ego.speed, v.speed, params.ego, params.other, params.min_distance)
            if gap < need:
                return GateResult(False, Reason.UNSAFE_LEADER,
                                  f"gap {gap:.2f} m to leader {v.id} on lane {target} < RSS {need:.2f} m")
        else:
            gap = _gap(v.s, v.length, ego.s, ego.length)
            need = safe_longitudinal_distance(v.speed, ego.speed, params.other, params.ego, params.min_distance)
            if gap < need:
                return GateResult(False, Reason.UNSAFE_FOLLOWER,
                                  f"gap {gap:.2f} m to follower {v.id} on lane {target} < RSS {need:.2f} m")
    return GateResult(True, Reason.NONE, f"lane {target} is free (RSS)")
