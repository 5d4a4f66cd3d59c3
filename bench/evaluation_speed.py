"""Wall time of evaluation episodes per agent and traffic level (to size a reduced protocol).

    .venv/bin/python bench/evaluation_speed.py --scenario fast_lanes --agent lc2013 --agent PATH --n 30,90 --steps 150

Prints seconds per episode and decisions/s for each agent and n, single process (the runner uses
2 worker processes, so the protocol's wall time is about episodes x s/episode / 2 on two free cores).
"""
from __future__ import annotations

import argparse
import time

from scene_decider.evaluation.cli import with_masks
from scene_decider.evaluation.protocol import EvaluationScenario, scenario_seed
from scene_decider.evaluation.runner import AgentSpec, resolve_agent, run_episode


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="fast_lanes", choices=("highway", "fast_lanes"))
    p.add_argument("--agent", action="append", required=True)
    p.add_argument("--n", default="30,60,90")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--gate", default="shadow")
    p.add_argument("--mask", default="gate", choices=("gate", "gate+lane_end", "none", "both", "all"),
                   help="action mask of the policy agents, as in evaluate (default: %(default)s)")
    args = p.parse_args()
    for spec0 in with_masks([AgentSpec.parse(text) for text in args.agent], args.mask):
        spec, _ = resolve_agent(spec0)
        for n in (int(x) for x in args.n.split(",")):
            t0 = time.perf_counter()
            for k in range(args.episodes):
                run_episode(spec, EvaluationScenario(args.scenario, n, k, scenario_seed(n, k)), args.steps, args.gate)
            dt = (time.perf_counter() - t0) / args.episodes
            print(f"{spec.label:60s} n={n:3d}: {dt:6.2f} s/episode, {args.steps / dt:7.0f} decisions/s")


if __name__ == "__main__":
    main()
