"""Choose the action mask's settings (MaskSettings) on VALIDATION seeds.

    .venv/bin/python docs/results/mask_validation.py [--scenario fast_lanes|highway] [--policy DIR]
        [--settings "none;gate:0,0;gate:2,4;gate+lane_end:2,4,100"] [--n 60,90] [--scenarios 6] [--workers 2]

Each setting is ``none`` (the plain argmax), or ``MODE:MIN_DISTANCE,MIN_TIME[,EXIT]``: the mask mode
(gate or gate+lane_end) with MaskSettings(min_distance [m], min_time_between_changes [s],
lane_end_exit_distance [m], default 100); ``gate:0,0`` is the gate's own check unchanged. The
shipped policy of the scenario (DeepScene-Q on Fast Lanes, Graph-Q on Highway) drives every
setting on the same episodes, with the offline gate in shadow mode as ``evaluate`` runs it; per
setting: mean speed, refused share (by SUMO or the gate), stopped time at lane ends and in all,
fast-lane share, lane changes per episode. The seeds are 700,000 + 100 n + k: disjoint from the
evaluation protocol's (900,000 + 100 n + k) and from the training data's (from 1,000,000), so the
choice is not tuned on the evaluation scenarios.
"""
from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import pandas as pd

VALIDATION_SEED_BASE = 700_000
POLICIES = {"fast_lanes": ("deep_scene_sets", "scene_decider/policies/deepscene_q_fast_lanes"),
            "highway": ("graph_q_all_close", "scene_decider/policies/graph_q_highway")}


def parse_setting(text: str):
    """(mask mode, MaskSettings or None) of one ``--settings`` item; ValueError on a malformed one."""
    from scene_decider.safety.action_mask import MaskSettings

    text = text.strip()
    if text == "none":
        return "none", None
    mode, sep, values = text.partition(":")
    if mode not in ("gate", "gate+lane_end") or not sep:
        raise ValueError(f"setting {text!r}: expected none or MODE:MIN_DISTANCE,MIN_TIME[,EXIT] with MODE gate "
                         "or gate+lane_end")
    try:
        numbers = [float(v) for v in values.split(",")]
    except ValueError:
        raise ValueError(f"setting {text!r}: the values must be numbers") from None
    if len(numbers) not in (2, 3):
        raise ValueError(f"setting {text!r}: two or three values (MIN_DISTANCE,MIN_TIME[,EXIT])")
    return mode, MaskSettings(*numbers)


def _episode(args):
    setting, scenario, n, k, steps, group, policy = args
    import torch

    torch.set_num_threads(1)
    from scene_decider.evaluation.protocol import EvaluationScenario
    from scene_decider.evaluation.runner import AgentSpec, run_episode

    mode, settings = parse_setting(setting)
    spec = AgentSpec.policy(policy, group=group, mask=mode)
    row = run_episode(spec, EvaluationScenario(scenario, n, k, VALIDATION_SEED_BASE + 100 * n + k), steps,
                      mask_settings=settings)
    return {"setting": setting, **row}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="fast_lanes", choices=sorted(POLICIES))
    p.add_argument("--policy", default=None, help="policy directory (default: the scenario's shipped one)")
    p.add_argument("--settings", default="none;gate:0,0;gate:2,4;gate+lane_end:2,4,100")
    p.add_argument("--n", default="60,90")
    p.add_argument("--scenarios", type=int, default=6)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    group, policy = POLICIES[a.scenario]
    policy = a.policy or policy
    settings = [s.strip() for s in a.settings.split(";") if s.strip()]
    for s in settings:
        try:
            parse_setting(s)
        except ValueError as exc:
            p.error(str(exc))
    tasks = [(s, a.scenario, int(n), k, a.steps, group, policy) for s in settings for n in a.n.split(",")
             for k in range(a.scenarios)]
    t0 = time.time()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = []
        for i, row in enumerate(pool.map(_episode, tasks), 1):
            rows.append(row)
            if i % 10 == 0 or i == len(tasks):
                print(f"{i}/{len(tasks)} episodes, {time.time() - t0:.0f} s", flush=True)
    df = pd.DataFrame(rows)
    g = df.groupby("setting", sort=False).agg(
        episodes=("mean_speed", "size"), mean_speed=("mean_speed", "mean"),
        stopped_at_lane_end_s=("stopped_at_lane_end_s", "mean"), stopped_s=("stopped_s", "mean"),
        requests=("lane_change_requests", "sum"), refused=("refused_lane_changes", "sum"),
        fast_lane_share=("fast_lane_share", "mean"), lane_changes=("lane_changes", "mean"))
    g["refused_share"] = g["refused"] / g["requests"]
    print(f"{a.scenario}, {policy}, validation seeds {VALIDATION_SEED_BASE} + 100 n + k, n = {a.n}, "
          f"k < {a.scenarios}, {a.steps} decisions; {time.time() - t0:.0f} s wall")
    print(g.round(3).to_string())


if __name__ == "__main__":
    main()
