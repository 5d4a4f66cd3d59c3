"""Non-learned agents with one interface, and a rollout helper for evaluation.

Every agent has ``name``, ``ego_lane_changes`` ('agent': the environment applies the returned
actions; 'sumo': SUMO's LC2013 drives the ego and the action is ignored), ``reset(seed)`` and
``act(scene, info) -> int`` (0 keep, 1 left, 2 right) where ``info`` is the environment's info
dict (``can_change_left`` / ``can_change_right`` are SUMO's verdicts for this decision).

* :class:`RuleBasedAgent` -- the paper's rule-based controller: LC2013 drives the ego.
* :class:`KeepLaneAgent` -- never changes lanes.
* :class:`RandomAgent` -- uniform over {keep, left, right}, blind to what is possible.
* :class:`RandomLaneChangeAgent` -- the data-collection agent of method.md ("random lane changes
  left or right whenever possible"): uniform over KEEP and every change SUMO says is possible now.
  Reading "whenever possible" as "always change when possible" would leave KEEP almost absent from
  the dataset; uniform over the feasible actions keeps all three actions well represented (1/3
  each on a middle lane with both gaps free) while every requested change is one SUMO executes.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from scene_decider.evaluation.metrics import odometer_mean_speed
from scene_decider.scene import Action, Scene


class Agent(Protocol):
    name: str
    ego_lane_changes: str

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, scene: Scene, info: dict) -> int: ...


class KeepLaneAgent:
    """Always keeps its lane."""

    name = "keep_lane"
    ego_lane_changes = "agent"

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, scene: Scene, info: dict) -> int:
        return int(Action.KEEP)


class RuleBasedAgent:
    """SUMO's LC2013 lane-change model drives the ego (the paper's rule-based controller)."""

    name = "rule_based"
    ego_lane_changes = "sumo"

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, scene: Scene, info: dict) -> int:
        return int(Action.KEEP)  # ignored: SUMO decides


class _SeededAgent:
    """An agent that decides with its own numpy Generator, re-seeded by reset(seed)."""

    ego_lane_changes = "agent"

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)


class RandomAgent(_SeededAgent):
    """Uniformly random actions (requests may be refused)."""

    name = "random"

    def act(self, scene: Scene, info: dict) -> int:
        return int(self.rng.integers(3))


class RandomLaneChangeAgent(_SeededAgent):
    """The data-collection agent: uniform over KEEP and the lane changes SUMO says are possible."""

    name = "random_lane_change"

    def act(self, scene: Scene, info: dict) -> int:
        choices = [int(Action.KEEP)]
        if info.get("can_change_left"):
            choices.append(int(Action.LEFT))
        if info.get("can_change_right"):
            choices.append(int(Action.RIGHT))
        return choices[int(self.rng.integers(len(choices)))] if len(choices) > 1 else choices[0]


AGENTS: dict[str, type] = {cls.name: cls for cls in (RuleBasedAgent, KeepLaneAgent, RandomAgent,
                                                      RandomLaneChangeAgent)}


def make_agent(name: str, seed: int | None = None) -> Agent:
    """An agent by name ('rule_based', 'keep_lane', 'random', 'random_lane_change')."""
    try:
        cls = AGENTS[name]
    except KeyError:
        raise ValueError(f"unknown agent {name!r}; choose one of {sorted(AGENTS)}") from None
    return cls(seed) if name in ("random", "random_lane_change") else cls()


@dataclass
class EpisodeStats:
    """What one episode of an agent produced."""

    seed: int | None
    n_vehicles: int
    speeds: np.ndarray  # [T] m/s, the speed at the end of every decision period
    rewards: np.ndarray  # [T]
    actions: np.ndarray  # [T] requested
    executed: np.ndarray  # [T] bool
    lanes: np.ndarray  # [T] ego lane index after each decision
    terminated: bool
    distance_m: float = 0.0  # [m] driven along the road (odometer at the end minus at the start)
    duration_s: float = 0.0  # [s] simulated time of the T decisions
    extra: dict = field(default_factory=dict)

    @property
    def mean_speed(self) -> float:
        """[m/s] :func:`~scene_decider.evaluation.metrics.odometer_mean_speed` of the episode (the
        paper's metric, as in ``scene-decider evaluate``); NaN for an episode without decisions."""
        return odometer_mean_speed(self.distance_m, self.duration_s) if self.duration_s > 0 else float("nan")

    @property
    def lane_changes(self) -> int:
        return int(np.count_nonzero(self.executed))


def rollout(env: Any, agent: Agent, seed: int | None = None, options: dict | None = None) -> EpisodeStats:
    """Run one episode of ``agent`` in a SceneDecider environment (Scene observations)."""
    options = dict(options or {})
    options.setdefault("ego_lane_changes", agent.ego_lane_changes)
    agent.reset(seed)
    scene, info = env.reset(seed=seed, options=options)
    start_s = scene.ego.s
    speeds, rewards, actions, executed, lanes = [], [], [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        action = agent.act(scene, info)
        scene, reward, terminated, truncated, info = env.step(action)
        speeds.append(info["speed"])
        rewards.append(reward)
        actions.append(info["requested"])
        executed.append(info["executed"])
        lanes.append(scene.ego.lane_index)
    return EpisodeStats(seed, info["n_vehicles"], np.array(speeds), np.array(rewards), np.array(actions, np.int64),
                        np.array(executed, bool), np.array(lanes, np.int64), terminated,
                        distance_m=max(0.0, scene.ego.s - start_s),
                        duration_s=len(speeds) * env.config.sim.decision_interval)
