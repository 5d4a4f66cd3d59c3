"""Why SUMO refuses lane changes the gate-check action mask proposes (a diagnosis, not a metric).

    .venv/bin/python docs/results/refusal_causes.py [--scenario fast_lanes] [--policy DIR] [--n 60,90] [--scenarios 3]
        [--gate-params FILE]

Drives the policy with ``best_approved_action`` (the gate's parameter file) on VALIDATION seeds
700,000 + 100 n + k (disjoint from the evaluation protocol's) and counts each proposed change as
executed or refused, whether the previous decision executed a change, and whether SUMO's own check
(``info["can_change_left/right"]``, the simulator's verdict, used here only to explain refusals)
allowed it when the proposal was made.
"""
from __future__ import annotations

import argparse
import collections


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="fast_lanes", choices=("fast_lanes", "highway"))
    p.add_argument("--policy", default="scene_decider/policies/deepscene_q_fast_lanes")
    p.add_argument("--n", default="60,90")
    p.add_argument("--scenarios", type=int, default=3)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--gate-params", default=None,
                   help="the gate's parameter file the mask checks with (default: config/safety_gate.param.yaml)")
    a = p.parse_args()
    import gymnasium
    import torch

    import sumo_bridge  # noqa: F401  registers the environments
    from scene_decider.evaluation.protocol import ENV_IDS
    from scene_decider.evaluation.runner import gate_params
    from scene_decider.policy import load
    from scene_decider.safety.action_mask import best_approved_action

    torch.set_num_threads(1)
    pol, params = load(a.policy), gate_params(a.gate_params)
    env = gymnasium.make(ENV_IDS[a.scenario]).unwrapped
    counts = collections.Counter()
    for n in (int(x) for x in a.n.split(",")):
        for k in range(a.scenarios):
            scene, info = env.reset(seed=700_000 + 100 * n + k,
                                    options={"n_vehicles": n, "episode_length": a.steps, "ego_lane_changes": "agent"})
            last, prev_executed = None, False
            for _ in range(a.steps):
                action = int(best_approved_action(pol(scene)[1], scene, scene.stamp, params,
                                                  last_change_stamp=last).action)
                sumo_ok = info["can_change_left"] if action == 1 else info["can_change_right"]
                if action:
                    last = scene.stamp
                scene, _, terminated, truncated, info = env.step(action)
                if action:
                    counts[("executed" if info["executed"] else "refused",
                            "right after a change" if prev_executed else "-",
                            "SUMO allowed it" if sumo_ok else "SUMO said no")] += 1
                prev_executed = bool(info["executed"])
                if terminated or truncated:
                    break
    env.close()
    print(f"{a.scenario}, {a.policy}, validation seeds 700000 + 100 n + k, n = {a.n}, k < {a.scenarios}")
    for key, value in sorted(counts.items()):
        print(f"{value:5d}  {' / '.join(key)}")


if __name__ == "__main__":
    main()
