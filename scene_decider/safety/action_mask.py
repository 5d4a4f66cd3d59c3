"""The gate-check action mask: propose the best action the safety gate will approve.

A learned policy's argmax often asks for a lane change the gate then rejects (no lane there, the
lane is not passable, an RSS gap is too small). With Q-values of ~90 and a lane-change penalty of
0.05, the difference between KEEP and such a change is within the approximation error, so the
argmax between them is close to noise. The mask uses only what the decider knows on the vehicle --
the current Scene and the gate's own check, :func:`scene_decider.safety.rss.gate_decision` with the
gate's parameters -- and no simulator oracle: every action the gate would reject now is masked, and
the proposal is the action with the highest Q-value among the rest. KEEP is always approved, so
there is always an action left.

The mask checks with the gate's parameters tightened by :class:`MaskSettings` (each a floor over the
gate's own value, so the mask is never looser than the gate): a bumper gap of at least the traffic's
standstill gap (2 m) and 4 s between changes. Both were chosen on validation seeds
(``docs/results/refusal_causes.py``, ``docs/results/mask_validation.py``): with the gate's exact
values, most requests the vehicle then refuses come at the decision right after a change (the 2 s
change has just ended) or into gaps shorter than the 2 m every SUMO vehicle keeps.
``MaskSettings.gate_exact()`` is the gate's check unchanged.

In the ``gate+lane_end`` mode (the default, :data:`DEFAULT_MASK`; ``leave_ending_lane_within`` > 0)
the mask also leaves a lane that ends soon: when the ego's own lane ends less than that distance
ahead (the lane features' ``distance_to_end``, known from the end sign on) and the gate approves a
change to an adjacent lane that continues further, that change is proposed whatever the Q-values
say; and a change into a lane that ends within that distance (plus the ego's RSS stopping distance)
is masked, so the mask never enters a lane it would leave at once. Without it a policy may drive to
the very end of a fast lane and stop there until a gap opens (SUMO's LC2013 makes the same
"strategic" change on its own). On a road without lane ends it proposes what ``gate`` proposes.

Pure function, no rclpy: ``scene-decider evaluate --mask ...`` and the decider node call the same
:meth:`MaskSettings.check_params` and :func:`best_approved_action`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

from scene_decider.safety.rss import Proposal, Reason, RssParams, gate_decision
from scene_decider.scene import Action, Scene

#: the ``--mask`` choices: "gate" masks what the gate rejects (checked with MaskSettings' floors),
#: "gate+lane_end" also leaves an ending lane (LANE_END_EXIT_DISTANCE), "none" is the paper's plain argmax
MASK_MODES = ("gate", "gate+lane_end", "none")
#: the mask the decider node and ``scene-decider evaluate`` use unless told otherwise
DEFAULT_MASK = "gate+lane_end"
#: [m] ``gate+lane_end``: leave the own lane when it ends less than this ahead, and do not enter a lane
#: ending within it (chosen on validation seeds disjoint from the evaluation protocol's:
#: docs/results/mask_validation.py; docs/evaluation.md "Decision quality and the action mask")
LANE_END_EXIT_DISTANCE = 150.0


@dataclass(frozen=True)
class MaskSettings:
    """How much stricter than the gate the mask's check is; each value is a floor over the gate's own.

    ``min_distance`` [m]: required bumper gap to the target lane's leader and follower (RssParams.min_distance);
    ``min_time_between_changes`` [s]: after a change the mask let through (RssParams.min_time_between_changes);
    ``lane_end_exit_distance`` [m]: ``gate+lane_end`` only: leave the own lane when it ends less than this
    ahead, and do not enter a lane that ends within it (plus the ego's RSS stopping distance: the gate's
    ``min_distance_to_lane_end`` check with this floor).
    """

    min_distance: float = 2.0
    min_time_between_changes: float = 4.0
    lane_end_exit_distance: float = LANE_END_EXIT_DISTANCE

    def __post_init__(self) -> None:
        for name in ("min_distance", "min_time_between_changes", "lane_end_exit_distance"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"MaskSettings.{name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def gate_exact(cls, lane_end_exit_distance: float = LANE_END_EXIT_DISTANCE) -> MaskSettings:
        """No floors over min_distance and min_time_between_changes: "gate" checks with the gate's parameters
        unchanged (the mask before the floors); "gate+lane_end" keeps its lane-end rule."""
        return cls(0.0, 0.0, lane_end_exit_distance)

    def check_params(self, gate: RssParams, mode: str) -> tuple[RssParams, float]:
        """(parameters the mask checks with, lane-end exit distance [m]) for ``mode`` ("gate" or "gate+lane_end").

        ValueError for "none" or an unknown mode: without a mask nothing is checked.
        """
        if mode not in MASK_MODES or mode == "none":
            raise ValueError(f"MaskSettings.check_params: mode must be 'gate' or 'gate+lane_end', got {mode!r}")
        changes = {"min_distance": max(gate.min_distance, self.min_distance),
                   "min_time_between_changes": max(gate.min_time_between_changes, self.min_time_between_changes)}
        exit_distance = 0.0
        if mode == "gate+lane_end":
            exit_distance = self.lane_end_exit_distance
            changes["min_distance_to_lane_end"] = max(gate.min_distance_to_lane_end, exit_distance)
        return replace(gate, **changes), exit_distance


@dataclass(frozen=True)
class MaskedChoice:
    """The masked decision for one scene."""

    action: Action  # best action (highest Q) the gate approves; KEEP when every change is masked
    argmax: Action  # the unmasked argmax of the Q-values (what the paper's policy proposes)
    masked: tuple[Action, ...]  # actions the gate would reject now, in Action order
    reasons: tuple[Reason, ...]  # the gate's reason for each masked action (same order)
    lane_end_exit: bool = False  # the action leaves an ending lane against the Q-values

    @property
    def overridden(self) -> bool:
        """The mask changed the proposal (the argmax was masked)."""
        return self.action != self.argmax


def _continuing_neighbours(scene: Scene) -> list[Action]:
    """Changes to an adjacent lane that continues further than the ego's own (which has a known end)."""
    own = scene.lane(scene.ego.lane_index)
    if own is None or own.distance_to_end is None:
        return []
    out = []
    for action, step in ((Action.RIGHT, -1), (Action.LEFT, 1)):
        lane = scene.lane(scene.ego.lane_index + step)
        if lane is not None and (lane.distance_to_end is None or lane.distance_to_end > own.distance_to_end):
            out.append(action)
    return out


def best_approved_action(q_values: Sequence[float], scene: Scene, now: float, params: RssParams, *,
                         last_change_stamp: float | None = None,
                         leave_ending_lane_within: float = 0.0, ego_age: float = 0.0,
                         map_age: float = 0.0) -> MaskedChoice:
    """The action with the highest Q-value that ``gate_decision`` approves for ``scene`` at ``now``.

    ``q_values``: one value per action in :class:`Action` order (KEEP, LEFT, RIGHT); ties go to the
    lower index, as numpy's argmax. ``now`` [s], ``params`` and ``last_change_stamp`` [s] (the time
    the gate last approved a lane change, None if never) are passed to the gate unchanged, and so are
    ``ego_age`` / ``map_age`` [s] (how much earlier than ``scene.stamp`` the ego state and the lane
    list were stamped, see ``gate_decision``); each change is checked as a ``Proposal(action, scene.stamp)``. Raises ValueError unless ``q_values``
    holds three finite numbers or ``leave_ending_lane_within`` [m] is negative or not finite.

    ``leave_ending_lane_within`` > 0: when the ego's own lane ends less than this ahead, the approved
    change to a continuing adjacent lane (the higher-Q one if both are) is chosen over the Q-values.
    """
    q = [float(v) for v in q_values]
    if len(q) != len(Action) or not all(math.isfinite(v) for v in q):
        raise ValueError(f"best_approved_action: need {len(Action)} finite Q-values (KEEP, LEFT, RIGHT), got {q!r}")
    if not math.isfinite(leave_ending_lane_within) or leave_ending_lane_within < 0:
        raise ValueError(f"best_approved_action: leave_ending_lane_within must be finite and >= 0 m, "
                         f"got {leave_ending_lane_within!r}")
    masked, reasons = [], []
    for action in Action:
        if action == Action.KEEP:
            continue  # always approved (gate_decision's first rule)
        res = gate_decision(scene, Proposal(action, scene.stamp), now, params, last_change_stamp=last_change_stamp,
                            ego_age=ego_age, map_age=map_age)
        if not res.approved:
            masked.append(action)
            reasons.append(res.reason)
    order = sorted(Action, key=lambda a: (-q[a], int(a)))  # highest Q first, ties to the lower index
    best = next(a for a in order if a not in masked)
    own = scene.lane(scene.ego.lane_index)
    if (leave_ending_lane_within > 0 and own is not None and own.distance_to_end is not None
            and own.distance_to_end < leave_ending_lane_within):
        exits = [a for a in order if a in _continuing_neighbours(scene) and a not in masked]
        if exits and exits[0] != best:
            return MaskedChoice(exits[0], order[0], tuple(masked), tuple(reasons), lane_end_exit=True)
    return MaskedChoice(best, order[0], tuple(masked), tuple(reasons))
