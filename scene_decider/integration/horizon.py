"""How far a perception stack must see for the safety gate's RSS checks (docs/integration.md, Sensor range).

    .venv/bin/python -m scene_decider.integration.horizon          # the table of docs/integration.md

A lane change is approved only if RSS holds against every vehicle on the target lane, and (the
gate's horizon check) against one just beyond the perception range: a stopped vehicle ahead and a
follower at the lane's speed limit behind. So the object lists must cover, from the ego's centre,

    ahead   ego.length / 2 + d_RSS(rear = ego at v, front = stopped vehicle)
    behind  ego.length / 2 + d_RSS(rear = follower at v_follower, front = ego at v)

with :func:`scene_decider.safety.rss.safe_longitudinal_distance`. A shorter range makes the gate
reject lane changes (REASON_BEYOND_HORIZON) rather than approve unsafe ones; the policies' features
use only d_max = 80 m (features.FeatureConfig), whatever the range.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

from scene_decider.safety.rss import (
    LongitudinalDynamics,
    RssParams,
    safe_longitudinal_distance,
)

#: the dynamics of config/safety_gate.param.yaml (the SUMO scenarios: accel 2.6, decel 4.5 m/s^2, 0.5 s)
SUMO_DYNAMICS = LongitudinalDynamics(accel_max=2.6, brake_min=4.5, brake_max=4.5, response_time=0.5)


@dataclass(frozen=True)
class RequiredRange:
    """[m] along the road from the ego's centre."""

    ahead: float
    behind: float


def required_range(ego_speed: float, follower_speed: float, params: RssParams, ego_length: float = 4.5,
                   input_age: float = 0.0) -> RequiredRange:
    """The perception range the gate needs at these speeds [m/s] (``input_age`` [s] adds to response times)."""
    ahead = safe_longitudinal_distance(ego_speed, 0.0, params.ego, params.other, params.min_distance, input_age)
    behind = safe_longitudinal_distance(follower_speed, ego_speed, params.other, params.ego, params.min_distance,
                                        input_age)
    return RequiredRange(ego_length / 2 + ahead, ego_length / 2 + behind)


def table(speeds=(10.0, 20.0, 30.0, 36.0), unseen_speed_factor: float = 1.2) -> str:
    """Markdown: required range, ad-rss-lib defaults and the SUMO parameter file.

    The ego drives at the lane's speed limit ``v``; the follower at ``unseen_speed_factor`` x ``v``
    (the gate's ``unseen_speed_factor`` for a vehicle it cannot see, config/safety_gate.param.yaml).
    """
    sets = {"ad-rss-lib reference (node defaults)": RssParams.ad_rss_reference(),
            "SUMO dynamics (config/safety_gate.param.yaml)": RssParams(ego=SUMO_DYNAMICS, other=SUMO_DYNAMICS)}
    lines = ["| RSS parameters | ego speed [m/s] | follower speed [m/s] | ahead [m] | behind [m] |",
             "|---|---|---|---|---|"]
    for name, params in sets.items():
        for v in speeds:
            r = required_range(v, unseen_speed_factor * v, params)
            lines.append(f"| {name} | {v:g} | {unseen_speed_factor * v:g} | {r.ahead:.1f} | {r.behind:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    sys.stdout.write(table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
