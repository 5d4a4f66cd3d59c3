"""Agent groups: the curves of the paper's figures, and the network variants that produce them.

A *group* names one curve (e.g. ``deep_scene_sets``); every training run of that variant, whatever
its seed, belongs to it, and the report takes the std over a group's training runs. ``VARIANTS`` maps
each learned group to the architecture of :mod:`scene_decider.models` and the config fields that
define the variant (the experiment forces them on top of each random-search sample);
:func:`group_of` reads the group back from a saved policy's model config.
"""
from __future__ import annotations

import dataclasses
from typing import Any

#: learned group -> (models.ARCHS name, fields forced on the ModelConfig, graph fields forced)
VARIANTS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "graph_q_all_close": ("gcn", {}, {"edges": "all_close"}),
    "graph_q_agent_only": ("gcn", {}, {"edges": "close_agent"}),
    "deepsets": ("deepsets", {"closest_lanes": False}, {}),
    "deepsets_closest_lanes": ("deepsets", {"closest_lanes": True}, {}),
    "vbin": ("vbin", {}, {}),
    "social_cnn": ("social_cnn", {}, {}),
    "deep_scene_sets": ("scene_sets", {"shared_last": True, "multi_rho": False}, {}),
    "deep_scene_sets_separate": ("scene_sets", {"shared_last": False, "multi_rho": False}, {}),
    "deep_scene_sets_multi_rho": ("scene_sets", {"multi_rho": True}, {}),
    "deep_scene_graphs": ("scene_graphs", {}, {}),
}
#: rule-based agents: group == agent kind
RULE_GROUPS = ("lc2013", "keep", "random")


def group_of(model_config) -> str:
    """The group of a ModelConfig (inverse of VARIANTS)."""
    arch = model_config.arch
    if arch == "gcn":
        return "graph_q_agent_only" if model_config.graph.edges == "close_agent" else "graph_q_all_close"
    if arch == "deepsets":
        return "deepsets_closest_lanes" if model_config.closest_lanes else "deepsets"
    if arch == "scene_sets":
        if model_config.multi_rho:
            return "deep_scene_sets_multi_rho"
        return "deep_scene_sets" if model_config.shared_last else "deep_scene_sets_separate"
    if arch == "scene_graphs":
        return "deep_scene_graphs"
    return arch


def apply_variant(group: str, model_config):
    """``model_config`` with the fields that define ``group`` forced (ValueError for an unknown group)."""
    if group not in VARIANTS:
        raise ValueError(f"unknown network variant {group!r}; choose from {sorted(VARIANTS)}")
    arch, fields, graph_fields = VARIANTS[group]
    if model_config.arch != arch:
        raise ValueError(f"variant {group!r} needs arch {arch!r}, got {model_config.arch!r}")
    graph = dataclasses.replace(model_config.graph, **graph_fields)
    return dataclasses.replace(model_config, graph=graph, **fields)
