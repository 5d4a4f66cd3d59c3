"""Choose the lane-end exit distance of the ``gate+lane_end`` action mask on VALIDATION seeds.

    .venv/bin/python docs/results/lane_end_validation.py [--distances 0,50,100,150,200] [--n 60,90]
        [--scenarios 6] [--workers 2]

The shipped DeepScene-Q on Fast Lanes with the gate mask, for each exit distance (0 = the plain gate
mask); per setting the mean speed, the stopped time at lane ends and the refused share. The seeds
are 700,000 + 100 n + k: disjoint from the evaluation protocol's (900,000 + 100 n + k) and from the
training data's (from 1,000,000), so the choice is not tuned on the evaluation scenarios.
"""
from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import pandas as pd

VALIDATION_SEED_BASE = 700_000
POLICY = "scene_decider/policies/deepscene_q_fast_lanes"


def _episode(args):
    distance, n, k, steps = args
    import torch

    torch.set_num_threads(1)
    from scene_decider.evaluation.protocol import EvaluationScenario
    from scene_decider.evaluation.runner import AgentSpec, run_episode

    spec = AgentSpec.policy(POLICY, group="deep_scene_sets", mask="gate+lane_end")
    row = run_episode(spec, EvaluationScenario("fast_lanes", n, k, VALIDATION_SEED_BASE + 100 * n + k), steps,
                      lane_end_exit_distance=distance)
    return {"distance": distance, **row}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--distances", default="0,50,100,150,200")
    p.add_argument("--n", default="60,90")
    p.add_argument("--scenarios", type=int, default=6)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    tasks = [(float(d), int(n), k, a.steps) for d in a.distances.split(",") for n in a.n.split(",")
             for k in range(a.scenarios)]
    t0 = time.time()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = []
        for i, row in enumerate(pool.map(_episode, tasks), 1):
            rows.append(row)
            if i % 10 == 0 or i == len(tasks):
                print(f"{i}/{len(tasks)} episodes, {time.time() - t0:.0f} s", flush=True)
    df = pd.DataFrame(rows)
    g = df.groupby("distance").agg(episodes=("mean_speed", "size"), mean_speed=("mean_speed", "mean"),
                                   stopped_at_lane_end_s=("stopped_at_lane_end_s", "mean"),
                                   stopped_s=("stopped_s", "mean"), requests=("lane_change_requests", "sum"),
                                   refused=("refused_lane_changes", "sum"),
                                   fast_lane_share=("fast_lane_share", "mean"))
    g["refused_share"] = g["refused"] / g["requests"]
    print(f"validation seeds {VALIDATION_SEED_BASE} + 100 n + k, n = {a.n}, k < {a.scenarios}, "
          f"{a.steps} decisions; {time.time() - t0:.0f} s wall")
    print(g.round(3).to_string())


if __name__ == "__main__":
    main()
