"""Per-episode metrics of the evaluation (method.md, Evaluation), computed from per-decision records.

One :class:`DecisionRecord` is written per decision (every 2 s); :func:`episode_metrics` turns an
episode's records into one :class:`EpisodeMetrics` row of the results table:

mean_speed [m/s]            mean of the ego speeds of the decisions, each the odometer mean speed
                            (:func:`odometer_mean_speed`) of its 2 s decision interval; with equal
                            intervals this is the odometer mean speed of the whole episode (distance
                            driven along the road / simulated time); the paper's metric
lane_change_requests        decisions whose action (as proposed by the agent) was LEFT or RIGHT
lane_changes                lane changes the ego actually executed (for the rule-based LC2013
                            controller these are SUMO's own changes)
refused_lane_changes        requests not executed, for any reason (safety gate, SUMO's safety
                            module, no lane there): lane_change_requests - executed requested changes
gate_rejections             requests the offline safety gate (scene_decider.safety.rss) turned into
                            KEEP; part of refused_lane_changes. 0 and ``gate_applied = False`` when the
                            gate was not used
collisions                  decisions during which the ego was in a collision
fast_lane_share [0, 1]      share of decisions the ego spent on a fast lane (Fast Lanes); NaN for a
                            scenario without fast lanes
duration_s [s]              simulated time covered, decisions x 2 s

Decision quality (what a planner downstream of the decider sees):

sumo_refusals               requests the environment received (not turned into KEEP by an
                            enforcing gate) that SUMO's own check refused; with the gate in shadow
                            mode or off this equals refused_lane_changes
stopped_s [s]               time in decision intervals whose odometer mean speed was below
                            STOPPED_SPEED (0.5 m/s)
stopped_at_lane_end_s [s]   the part of stopped_s in which the ego's own lane ended less than
                            LANE_END_ZONE (25 m) ahead of its front bumper at the start or at the end of
                            the interval (e.g. waiting at the end of a fast lane for a gap to the right,
                            the interval in which it finally merges out included); definition
                            STOPPED_AT_LANE_END_DEFINITION, recorded in every evaluation's manifest
                            (tables written before 2026-12-15 21:30 UTC tested the end only; docs/results/restate_stopped_at_lane_end.py recounts them)
mask_overrides              decisions where the action mask (scene_decider.safety.action_mask)
                            replaced the policy's argmax by the best action the gate approves; 0
                            without a mask

Shares and rates over several episodes (the refused share, lane changes per km) are ratios of
sums, computed by the report from these counts; the distance driven is mean_speed x duration_s.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

from scene_decider.evaluation.protocol import DECISION_PERIOD_S

KEEP = 0
#: [m/s] an interval whose odometer mean speed is below this counts as stopped
STOPPED_SPEED = 0.5
#: [m] stopped "at a lane end": the ego's own lane ends less than this ahead of its front bumper
LANE_END_ZONE = 25.0
#: the manifest's name for how stopped_at_lane_end_s is counted (results.METRIC_DEFINITIONS): the lane end is
#: tested on the scene at the interval's start and at its end ("end": the end only, tables before 2026-12-15 21:30 UTC)
STOPPED_AT_LANE_END_DEFINITION = "start_or_end"


def odometer_mean_speed(distance_m: float, duration_s: float) -> float:
    """[m/s] The project's one definition of "mean speed": distance travelled along the road / elapsed time.

    ``distance_m`` [m] is the odometer difference over the period (the Scene's ``ego.s`` at its end
    minus at its start, >= 0), ``duration_s`` [s] the elapsed (simulated) time, > 0. This is the
    time average of the speed over the period, unlike the mean of speeds sampled at instants or the
    speed at the end of the period. Raises ValueError for a negative or non-finite distance or a
    non-positive or non-finite duration.
    """
    if not math.isfinite(distance_m) or distance_m < 0:
        raise ValueError(f"odometer_mean_speed: distance must be finite and >= 0 m, got {distance_m!r}")
    if not math.isfinite(duration_s) or duration_s <= 0:
        raise ValueError(f"odometer_mean_speed: duration must be finite and > 0 s, got {duration_s!r}")
    return distance_m / duration_s


@dataclass(frozen=True)
class DecisionRecord:
    """What happened at one decision (one environment step of 2 s)."""

    speed: float  # [m/s] ego speed over this decision interval (mean if known)
    requested: int  # action the agent proposed: 0 keep, 1 left, 2 right
    executed: bool  # the ego changed lanes during this interval (requested or, for LC2013, by SUMO)
    collision: bool = False  # the ego was in a collision during this interval
    on_fast_lane: bool | None = None  # None where the scenario has no fast lanes
    gate_rejected: bool = False  # the offline safety gate rejected the request (shadow: counted only)
    sent_to_env: bool = True  # the request reached the environment (False: an enforcing gate made it KEEP)
    lane_end_ahead: float | None = None  # [m] own lane's end ahead of the ego's front after the interval (None: unknown)
    mask_override: bool = False  # the action mask replaced the policy's argmax
    lane_end_ahead_start: float | None = None  # [m] the same at the interval's start (None: unknown)

    def __post_init__(self) -> None:
        if not math.isfinite(self.speed) or self.speed < 0:
            raise ValueError(f"DecisionRecord.speed must be finite and >= 0, got {self.speed!r}")
        if self.requested not in (0, 1, 2):
            raise ValueError(f"DecisionRecord.requested must be 0, 1 or 2, got {self.requested!r}")
        if self.gate_rejected and self.requested == KEEP:
            raise ValueError("DecisionRecord: gate_rejected needs a lane-change request")
        if not self.sent_to_env and not self.gate_rejected:
            raise ValueError("DecisionRecord: only a request the gate rejected can be kept from the environment")
        for name in ("lane_end_ahead", "lane_end_ahead_start"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"DecisionRecord.{name} must be None or finite and >= 0, got {value!r}")

    def near_lane_end(self) -> bool:
        """The own lane ended less than LANE_END_ZONE ahead at the interval's start or at its end."""
        return any(d is not None and d < LANE_END_ZONE for d in (self.lane_end_ahead_start, self.lane_end_ahead))


@dataclass(frozen=True)
class EpisodeMetrics:
    """One row of metrics for one episode (see the module docstring for the definitions)."""

    steps: int
    duration_s: float
    mean_speed: float
    lane_change_requests: int
    lane_changes: int
    refused_lane_changes: int
    gate_rejections: int
    gate_applied: bool
    collisions: int
    fast_lane_share: float
    sumo_refusals: int
    stopped_s: float
    stopped_at_lane_end_s: float
    mask_overrides: int

    def as_dict(self) -> dict:
        return asdict(self)


METRIC_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(EpisodeMetrics))


def episode_metrics(records: Sequence[DecisionRecord], gate_applied: bool) -> EpisodeMetrics:
    """Aggregate an episode's decision records; raises ValueError for an empty episode."""
    if not records:
        raise ValueError("episode_metrics needs at least one decision record")
    n = len(records)
    requests = [r for r in records if r.requested != KEEP]
    # a request counts as executed when the ego changed lanes in that interval; LC2013's own changes
    # (requested == KEEP, executed == True) are lane changes but not answered requests
    refused = sum(1 for r in requests if not r.executed)
    fast = [r.on_fast_lane for r in records]
    if all(f is None for f in fast):
        share = math.nan
    elif any(f is None for f in fast):
        raise ValueError("on_fast_lane must be given for every decision of an episode or for none")
    else:
        share = sum(bool(f) for f in fast) / n
    rejections = sum(1 for r in records if r.gate_rejected)
    if rejections and not gate_applied:
        raise ValueError("gate rejections recorded although gate_applied is False")
    stopped = [r for r in records if r.speed < STOPPED_SPEED]
    at_end = [r for r in stopped if r.near_lane_end()]
    return EpisodeMetrics(
        steps=n,
        duration_s=n * DECISION_PERIOD_S,
        mean_speed=sum(r.speed for r in records) / n,
        lane_change_requests=len(requests),
        lane_changes=sum(1 for r in records if r.executed),
        refused_lane_changes=refused,
        gate_rejections=rejections,
        gate_applied=gate_applied,
        collisions=sum(1 for r in records if r.collision),
        fast_lane_share=share,
        sumo_refusals=sum(1 for r in requests if r.sent_to_env and not r.executed),
        stopped_s=len(stopped) * DECISION_PERIOD_S,
        stopped_at_lane_end_s=len(at_end) * DECISION_PERIOD_S,
        mask_overrides=sum(1 for r in records if r.mask_override),
    )
