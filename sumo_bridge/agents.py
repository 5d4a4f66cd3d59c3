"""Non-learned agents with one interface.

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

from typing import Protocol

import numpy as np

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
