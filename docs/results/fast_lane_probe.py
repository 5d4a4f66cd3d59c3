"""Does driving on the fast lanes pay in our Fast Lanes scenario? (evidence for the 39 % disagreement)

    .venv/bin/python docs/results/fast_lane_probe.py [--agents "lc2013;policy;policy+mask;keep_left:150;keep_left:50"]
        [--policy DIR] [--n 30,40,50,60,70,80,90] [--scenarios 8] [--workers 2] [--out FILE.md]

The paper's learned agent is on a fast lane 39.0 % of the time; ours 12-21 %. This probe asks
whether that is a learning shortfall or what the scenario pays for: next to the shipped DeepScene-Q
(plain argmax: ``policy``; the decider's default mask: ``policy+mask``) and LC2013, it drives a
scripted **keep-left** agent that always prefers LEFT, then KEEP, then RIGHT (constant Q-values
1 / 0 / -1) through the decider's own ``gate+lane_end`` mask (floors 2 m / 4 s): it changes left
whenever the mask approves, so it enters every fast lane as soon as one opens beside it and a gap
lets it, and leaves it ``EXIT`` m before its end (``keep_left:EXIT``; the mask also keeps it out of
a lane ending within EXIT m). No network, no training: an upper reference for the fast-lane share
that a gate-approved driver can reach, and what that share is worth in speed.

Per agent: mean speed, fast-lane share (decisions on a fast lane), **fast lane open** (decisions at
which a fast lane was passable beside or under the ego: the most a driver could be on one, by the
scene's own lane list), stopped time at lane ends, lane changes, refused requests and collisions.
Validation seeds 700,000 + 100 n + k (docs/evaluation.md), the offline gate in shadow mode as
``evaluate`` runs it, 150 decisions (300 s) per episode. Nothing is chosen from this table.
"""
from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

VALIDATION_SEED_BASE = 700_000
SCENARIO = "fast_lanes"
GROUP, POLICY = "deep_scene_sets", "scene_decider/policies/deepscene_q_fast_lanes"
KEEP_LEFT_Q = (0.0, 1.0, -1.0)  # KEEP, LEFT, RIGHT: left whenever approved, never right unless forced


class OpenFastLaneCounter:
    """Wraps an evaluation agent; counts the decisions at which a fast lane (index >= base lanes) is passable."""

    def __init__(self, agent, base_lanes: int) -> None:
        self.agent, self.base_lanes = agent, base_lanes
        self.decisions = self.open = 0

    @property
    def ego_lane_changes(self) -> str:
        return self.agent.ego_lane_changes

    def reset(self, seed: int | None = None) -> None:
        self.decisions = self.open = 0
        self.agent.reset(seed)

    def _count(self, scene) -> None:
        self.decisions += 1
        self.open += any(lane.index >= self.base_lanes and lane.passable for lane in scene.lanes)

    def act(self, scene, info) -> int:
        self._count(scene)
        return self.agent.act(scene, info)

    def q_values(self, scene):
        self._count(scene)
        return self.agent.q_values(scene)


class FastLanePreference:
    """The policy's Q-values plus ``bonus`` for KEEP on a fast lane and for LEFT into an open fast lane."""

    ego_lane_changes = "agent"

    def __init__(self, agent, base_lanes: int, bonus: float) -> None:
        self.agent, self.base_lanes, self.bonus = agent, base_lanes, bonus

    def reset(self, seed: int | None = None) -> None:
        self.agent.reset(seed)

    def act(self, scene, info) -> int:
        q = self.q_values(scene)
        return max(range(3), key=lambda a: (q[a], -a))

    def q_values(self, scene):
        q = [float(v) for v in self.agent.q_values(scene)]
        ego = scene.ego.lane_index
        left = scene.lane(ego + 1)
        if ego >= self.base_lanes:
            q[0] += self.bonus
        elif left is not None and left.index >= self.base_lanes and left.passable:
            q[1] += self.bonus
        return q


class KeepLeftAgent:
    """Scripted: constant Q-values LEFT > KEEP > RIGHT, to be driven through an action mask."""

    ego_lane_changes = "agent"

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, scene, info) -> int:
        return 1  # LEFT; only meaningful through the mask (q_values)

    def q_values(self, scene):
        return KEEP_LEFT_Q


@dataclass(frozen=True)
class ProbeAgent:
    """One ``--agents`` item: the evaluation spec, the mask settings (None: the default or no mask) and how to drive."""

    spec: object  # scene_decider.evaluation.runner.AgentSpec
    settings: object | None  # MaskSettings
    bonus: float | None = None  # the policy with FastLanePreference(bonus)
    keep_left: bool = False  # the scripted KeepLeftAgent instead of a policy

    def build(self, base_lanes: int):
        """The agent run_episode drives, wrapped in an OpenFastLaneCounter."""
        from scene_decider.evaluation.runner import _agent

        if self.keep_left:
            agent = KeepLeftAgent()
        elif self.bonus is not None:
            agent = FastLanePreference(_agent(self.spec), base_lanes, self.bonus)
        else:
            agent = _agent(self.spec)
        return OpenFastLaneCounter(agent, base_lanes)


def _number(text: str, item: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"agent {item!r}: {what} must be a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"agent {item!r}: {what} must be finite and >= 0, got {text!r}")
    return value


def parse_agent(text: str, policy: str) -> ProbeAgent:
    """One ``--agents`` item; ValueError if malformed."""
    from scene_decider.evaluation.runner import AgentSpec
    from scene_decider.safety.action_mask import MaskSettings

    text = text.strip()
    if text == "lc2013":
        return ProbeAgent(AgentSpec("lc2013", group="lc2013", label="rule-based (SUMO LC2013)"), None)
    if text == "policy":
        return ProbeAgent(AgentSpec.policy(policy, group=GROUP, label="DeepScene-Q, plain argmax"), None)
    if text == "policy+mask":
        return ProbeAgent(AgentSpec.policy(policy, group=GROUP, label="DeepScene-Q, gate+lane_end",
                                           mask="gate+lane_end"), MaskSettings())
    name, sep, value = text.partition(":")
    if name == "fast_pref" and sep:
        bonus_text, _, exit_text = value.partition(",")
        bonus, exit_distance = _number(bonus_text, text, "BONUS"), _number(exit_text or "150", text, "EXIT")
        spec = AgentSpec.policy(policy, group=GROUP, label=f"DeepScene-Q + fast-lane bonus {bonus:g}, exit "
                                f"{exit_distance:g} m", mask="gate+lane_end")
        return ProbeAgent(spec, MaskSettings(lane_end_exit_distance=exit_distance), bonus=bonus)
    if name == "keep_left" and sep:
        exit_distance = _number(value, text, "EXIT")
        spec = AgentSpec.policy("scripted:keep_left", group="keep_left", label=f"keep-left, exit {exit_distance:g} m",
                                mask="gate+lane_end")
        return ProbeAgent(spec, MaskSettings(lane_end_exit_distance=exit_distance), keep_left=True)
    raise ValueError(f"agent {text!r}: expected lc2013, policy, policy+mask, fast_pref:BONUS[,EXIT] or "
                     "keep_left:EXIT")


def run_probe_episode(agent_text: str, policy: str, n: int, k: int, steps: int) -> dict:
    """One episode of one probe agent on validation scenario (n, k); the evaluation row plus ``fast_lane_open``."""
    import torch

    torch.set_num_threads(1)
    from scene_decider.evaluation.protocol import EvaluationScenario
    from scene_decider.evaluation.runner import _base_lanes, run_episode

    probe = parse_agent(agent_text, policy)
    agent = probe.build(_base_lanes(SCENARIO))
    row = run_episode(probe.spec, EvaluationScenario(SCENARIO, n, k, VALIDATION_SEED_BASE + 100 * n + k), steps,
                      agent=agent, mask_settings=probe.settings)
    return {"probe_agent": agent_text, **row, "fast_lane_open": agent.open / max(1, agent.decisions)}


def _task(args) -> dict:
    return run_probe_episode(*args)


def summary(df: pd.DataFrame, reference: str = "policy") -> pd.DataFrame:
    """Per agent: means over episodes, summed requests, and the mean speed difference to ``reference`` on the
    same episodes with its paired t-test p (scipy.stats.ttest_rel), where ``reference`` was driven."""
    g = df.groupby("probe_agent", sort=False).agg(
        episodes=("mean_speed", "size"), mean_speed=("mean_speed", "mean"),
        fast_lane_share=("fast_lane_share", "mean"), fast_lane_open=("fast_lane_open", "mean"),
        stopped_at_lane_end_s=("stopped_at_lane_end_s", "mean"), lane_changes=("lane_changes", "mean"),
        requests=("lane_change_requests", "sum"), refused=("refused_lane_changes", "sum"),
        collisions=("collisions", "sum"))
    g["refused_share"] = g["refused"] / g["requests"].where(g["requests"] > 0)
    g["speed_vs_reference"], g["p_vs_reference"] = float("nan"), float("nan")
    if reference in g.index:
        from scipy.stats import ttest_rel

        speeds = df.pivot_table(index=["n_vehicles", "scenario_index"], columns="probe_agent", values="mean_speed")
        for name in g.index:
            if name != reference:
                pair = speeds[[name, reference]].dropna()
                g.loc[name, "speed_vs_reference"] = float((pair[name] - pair[reference]).mean())
                g.loc[name, "p_vs_reference"] = float(ttest_rel(pair[name], pair[reference]).pvalue)
    return g


def markdown(g: pd.DataFrame) -> str:
    """The summary as a markdown table (speeds in m/s, shares in %)."""
    from scene_decider.evaluation.page import md_table

    def pct(x: float) -> str:
        return "-" if pd.isna(x) else f"{100 * x:.1f} %"

    header = ["agent", "episodes", "mean speed [m/s]", "vs plain argmax [m/s] (paired p)", "on a fast lane", "fast lane open", "stopped at lane ends [s]",
              "lane changes / episode", "refused", "collisions"]
    def versus(r) -> str:
        return "-" if pd.isna(r.speed_vs_reference) else f"{r.speed_vs_reference:+.2f} (p = {r.p_vs_reference:.2g})"

    rows = [[name, int(r.episodes), f"{r.mean_speed:.2f}", versus(r), pct(r.fast_lane_share), pct(r.fast_lane_open),
             f"{r.stopped_at_lane_end_s:.1f}", f"{r.lane_changes:.1f}", pct(r.refused_share), int(r.collisions)]
            for name, r in g.iterrows()]
    return "\n".join(md_table(header, rows))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", default="lc2013;policy;policy+mask;keep_left:150;keep_left:50")
    p.add_argument("--policy", default=POLICY, help="DeepScene-Q policy directory (default: the shipped one)")
    p.add_argument("--n", default="30,40,50,60,70,80,90")
    p.add_argument("--scenarios", type=int, default=8)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="also write the tables as markdown here")
    a = p.parse_args()
    agents = [s.strip() for s in a.agents.split(";") if s.strip()]
    try:
        levels = [int(n) for n in a.n.split(",")]
        for s in agents:
            parse_agent(s, a.policy)
    except ValueError as exc:
        p.error(str(exc))
    if a.scenarios < 1 or a.steps < 1 or a.workers < 1:
        p.error("--scenarios, --steps and --workers must be >= 1")
    tasks = [(s, a.policy, n, k, a.steps) for s in agents for n in levels for k in range(a.scenarios)]
    t0 = time.time()
    rows = []
    with ProcessPoolExecutor(a.workers) as pool:
        for i, row in enumerate(pool.map(_task, tasks), 1):
            rows.append(row)
            if i % 10 == 0 or i == len(tasks):
                print(f"{i}/{len(tasks)} episodes, {time.time() - t0:.0f} s", flush=True)
    df = pd.DataFrame(rows)
    wall = time.time() - t0
    head = (f"{SCENARIO}, DeepScene-Q = {a.policy}, validation seeds {VALIDATION_SEED_BASE} + 100 n + k, "
            f"n = {a.n}, k < {a.scenarios}, {a.steps} decisions per episode; {wall:.0f} s wall, {a.workers} workers")
    overall = summary(df)
    dense = summary(df[df["n_vehicles"] >= max(levels)])
    print(head)
    print(overall.round(3).to_string())
    print(f"n = {max(levels)} only:")
    print(dense.round(3).to_string())
    if a.out is not None:
        a.out.write_text(f"Generated by `.venv/bin/python docs/results/fast_lane_probe.py --agents \"{a.agents}\" "
                         f"--n {a.n} --scenarios {a.scenarios} --steps {a.steps} --workers {a.workers}`: {head}.\n\n"
                         f"All levels:\n\n{markdown(overall)}\n\nn = {max(levels)} only:\n\n{markdown(dense)}\n")


if __name__ == "__main__":
    main()
