"""Which ``LaneChangeCommand`` the SUMO bridge executes as it says: the checks of a well-formed command.

ROS message types only (no rclpy); used by ``sumo_bridge.node``.
"""
from __future__ import annotations

import math

from scene_decider_msgs.msg import LaneChangeCommand

_ACTIONS = (LaneChangeCommand.KEEP, LaneChangeCommand.LEFT, LaneChangeCommand.RIGHT)
_ACTION_NAMES = {LaneChangeCommand.KEEP: "KEEP", LaneChangeCommand.LEFT: "LEFT", LaneChangeCommand.RIGHT: "RIGHT"}


def command_problem(msg: LaneChangeCommand) -> str | None:
    """Why ``msg`` (stamped for the newest scene) must not be executed as it says; None: well-formed.

    A malformed command answers its scene as KEEP. Q-values and confidence are only informational,
    so they matter only for an approved change (a gate approves no proposal with non-finite values).
    """
    if msg.action not in _ACTIONS:
        return f"action {msg.action} is not KEEP (0), LEFT (1) or RIGHT (2)"
    if msg.proposed_action not in _ACTIONS:
        return f"proposed_action {msg.proposed_action} is not KEEP (0), LEFT (1) or RIGHT (2)"
    if not msg.approved and msg.action != LaneChangeCommand.KEEP:
        return f"action {_ACTION_NAMES[msg.action]} without approval"
    if msg.approved and msg.action != msg.proposed_action:
        return (f"approved action {_ACTION_NAMES[msg.action]} differs from the proposed "
                f"{_ACTION_NAMES[msg.proposed_action]}")
    if msg.approved and msg.action != LaneChangeCommand.KEEP:
        if not all(math.isfinite(q) for q in msg.q_values):
            return "approved change with a non-finite Q-value"
        if not (math.isfinite(msg.confidence) and 0.0 <= msg.confidence <= 1.0):
            return f"approved change with confidence {msg.confidence} outside [0, 1]"
    return None
