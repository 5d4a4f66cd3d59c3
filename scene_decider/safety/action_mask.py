"""The gate-check action mask: propose the best action the safety gate will approve.

A learned policy's argmax often asks for a lane change the gate then rejects (no lane there, the
lane is not passable, an RSS gap is too small). With Q-values of ~90 and a lane-change penalty of
0.05, the difference between KEEP and such a change is within the approximation error, so the
argmax between them is close to noise. The mask uses only what the decider knows on the vehicle --
the current Scene and the gate's own check, :func:`scene_decider.safety.rss.gate_decision` with the
gate's parameters -- and no simulator oracle: every action the gate would reject now is masked, and
the proposal is the action with the highest Q-value among the rest. KEEP is always approved, so
there is always an action left.

Pure function, no rclpy: ``scene-decider evaluate --mask gate`` and the decider node call the same
:func:`best_approved_action`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from scene_decider.safety.rss import Proposal, Reason, RssParams, gate_decision
from scene_decider.scene import Action, Scene

#: the ``--mask`` choices: "gate" masks what the gate rejects, "none" is the paper's plain argmax
MASK_MODES = ("gate", "none")


@dataclass(frozen=True)
class MaskedChoice:
    """The masked decision for one scene."""

    action: Action  # best action (highest Q) the gate approves; KEEP when every change is masked
    argmax: Action  # the unmasked argmax of the Q-values (what the paper's policy proposes)
    masked: tuple[Action, ...]  # actions the gate would reject now, in Action order
    reasons: tuple[Reason, ...]  # the gate's reason for each masked action (same order)

    @property
    def overridden(self) -> bool:
        """The mask changed the proposal (the argmax was masked)."""
        return self.action != self.argmax


def best_approved_action(q_values: Sequence[float], scene: Scene, now: float, params: RssParams, *,
                         last_change_stamp: float | None = None) -> MaskedChoice:
    """The action with the highest Q-value that ``gate_decision`` approves for ``scene`` at ``now``.

    ``q_values``: one value per action in :class:`Action` order (KEEP, LEFT, RIGHT); ties go to the
    lower index, as numpy's argmax. ``now`` [s], ``params`` and ``last_change_stamp`` [s] (the time
    the gate last approved a lane change, None if never) are passed to the gate unchanged; each
    change is checked as a ``Proposal(action, scene.stamp)``. Raises ValueError unless ``q_values``
    holds three finite numbers.
    """
    q = [float(v) for v in q_values]
    if len(q) != len(Action) or not all(math.isfinite(v) for v in q):
        raise ValueError(f"best_approved_action: need {len(Action)} finite Q-values (KEEP, LEFT, RIGHT), got {q!r}")
    masked, reasons = [], []
    for action in Action:
        if action == Action.KEEP:
            continue  # always approved (gate_decision's first rule)
        res = gate_decision(scene, Proposal(action, scene.stamp), now, params, last_change_stamp=last_change_stamp)
        if not res.approved:
            masked.append(action)
            reasons.append(res.reason)
    order = sorted(Action, key=lambda a: (-q[a], int(a)))  # highest Q first, ties to the lower index
    best = next(a for a in order if a not in masked)
    return MaskedChoice(best, order[0], tuple(masked), tuple(reasons))
