"""Safety checks of lane-change proposals (pure Python, no rclpy): see :mod:`scene_decider.safety.rss`
(the gate's checks) and :mod:`scene_decider.safety.supervisor` (what the gate publishes, and when)."""
from scene_decider.safety.rss import (GateResult, LongitudinalDynamics, Proposal, Reason, RssParams,
                                      gate_decision, safe_longitudinal_distance)

__all__ = ["GateResult", "LongitudinalDynamics", "Proposal", "Reason", "RssParams", "gate_decision",
           "safe_longitudinal_distance"]
