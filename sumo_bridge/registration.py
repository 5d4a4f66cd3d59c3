"""Gymnasium ids of the two scenarios (registered when ``sumo_bridge`` is imported).

``gymnasium.make("SceneDecider/Highway-v0", n_vehicles=45, episode_length=100)``: keyword
arguments are the fields of :class:`sumo_bridge.env.EnvConfig`. No TimeLimit wrapper is added: the
environment truncates after its own ``episode_length`` (a ``reset`` option as well).
"""
from __future__ import annotations

import gymnasium

ENV_IDS = {"SceneDecider/Highway-v0": "highway", "SceneDecider/FastLanes-v0": "fast_lanes"}
ENTRY_POINT = "sumo_bridge.env:SceneDeciderEnv"


def register_envs() -> None:
    """Register the ids (idempotent)."""
    for env_id, scenario in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"scenario": scenario})
