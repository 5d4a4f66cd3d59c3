"""Agent groups: the curves of the paper's figures, and the network variants that produce them.

A *group* names one curve (e.g. ``deep_scene_sets``); every training run of that variant, whatever
its seed, belongs to it, and the report takes the std over a group's training runs. ``VARIANTS`` maps
each learned group to the architecture of :mod:`scene_decider.models` and the config fields that
define the variant (the experiment forces them on top of each random-search sample);
:func:`group_of` reads the group back from a saved policy's model config.

:data:`DISPLAY_NAMES` is the one table of how each group is called: its label in figures, tables
and results rows, the paper's name of the policy (what ``closed_loop`` and the model cards print)
and a one-line description of the network.
"""
from __future__ import annotations

import dataclasses
from typing import Any

#: learned group -> (models.ARCHS name, fields forced on the ModelConfig, graph fields forced)
VARIANTS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "graph_q_all_close": ("gcn", {}, {"edges": "all_close"}),
    "graph_q_agent_only": ("gcn", {}, {"edges": "close_agent"}),
    "deepsets": ("deepsets", {"closest_lanes": False, "all_lanes": False}, {}),
    "deepsets_all_lanes": ("deepsets", {"closest_lanes": False, "all_lanes": True}, {}),
    "deepsets_closest_lanes": ("deepsets", {"closest_lanes": True, "all_lanes": False}, {}),
    "vbin": ("vbin", {}, {}),
    "social_cnn": ("social_cnn", {}, {}),
    "deep_scene_sets": ("scene_sets", {"shared_last": True, "multi_rho": False}, {}),
    "deep_scene_sets_separate": ("scene_sets", {"shared_last": False, "multi_rho": False}, {}),
    "deep_scene_sets_multi_rho": ("scene_sets", {"multi_rho": True}, {}),
    "deep_scene_graphs": ("scene_graphs", {}, {}),
}
#: rule-based agents: group == agent kind
RULE_GROUPS = ("lc2013", "keep", "random")


@dataclasses.dataclass(frozen=True)
class DisplayName:
    """How one group is called."""

    label: str  # figures, tables, the ``agent`` column, e.g. "Deep Scene-Sets (shared last layer)"
    policy: str  # the paper's name of the policy, e.g. "DeepScene-Q"
    description: str = ""  # the network in a few words


#: group -> its names (learned groups in the order of the paper's figures, then the references)
DISPLAY_NAMES: dict[str, DisplayName] = {
    "graph_q_all_close": DisplayName("Graph-Q (all close vehicle edges)", "Graph-Q", "GCN, all-close-vehicle edges"),
    "graph_q_agent_only": DisplayName("Graph-Q (agent-only edges)", "Graph-Q", "GCN, agent-only edges"),
    "deepsets": DisplayName("Deep Sets", "DeepSet-Q", "Deep Sets over the vehicles (no lane input)"),
    "deepsets_all_lanes": DisplayName("Deep Sets (all lanes, fixed)", "DeepSet-Q",
                                      "Deep Sets over the vehicles + every lane's features in fixed slots "
                                      "(relative lane -3..3)"),
    "deepsets_closest_lanes": DisplayName("Deep Sets (closest lanes)", "DeepSet-Q",
                                          "Deep Sets over the vehicles + the own, left and right lane's features"),
    "vbin": DisplayName("VBIN", "VBIN",
                        "fixed input of the 6 surrounding vehicles (leader, follower on own and side lanes)"),
    "social_cnn": DisplayName("Social-CNN", "Social-CNN", "CNN over an 80 x 5 grid of the lanes ahead and behind"),
    "deep_scene_sets": DisplayName("Deep Scene-Sets (shared last layer)", "DeepScene-Q",
                                   "Deep Scene-Sets, shared last encoder layer, vehicles + lanes"),
    "deep_scene_sets_separate": DisplayName("Deep Scene-Sets (separate last layer)", "DeepScene-Q",
                                            "Deep Scene-Sets, separate last encoder layers, vehicles + lanes"),
    "deep_scene_sets_multi_rho": DisplayName("Deep Scene-Sets (multiple rho)", "DeepScene-Q",
                                             "Deep Scene-Sets, one rho network per object type"),
    "deep_scene_graphs": DisplayName("Deep Scene-Graphs", "Deep Scene-Graphs",
                                     "one GCN over all objects (vehicles and lanes) as nodes"),
    "lc2013": DisplayName("rule-based (SUMO LC2013)", "LC2013", "SUMO's LC2013 lane-change model"),
    "keep": DisplayName("keep lane", "keep lane", "never changes lanes"),
    "random": DisplayName("random", "random", "uniformly random actions"),
}
#: group -> label (figures, tables, results rows); derived from DISPLAY_NAMES
GROUP_LABELS: dict[str, str] = {g: d.label for g, d in DISPLAY_NAMES.items()}
#: scenario -> title
SCENARIO_TITLES: dict[str, str] = {"highway": "Highway", "fast_lanes": "Fast Lanes"}
#: action mask (``evaluate --mask``) -> suffix of the agent's label; the report draws each its own
#: curve, keyed ``group + "+" + mask`` (the table keeps the plain group and an ``action_mask`` column)
MASK_SUFFIXES: dict[str, str] = {"none": "", "gate": " + gate mask", "gate+lane_end": " + gate mask + lane-end exit"}


def curve_key(group: str, mask: str) -> str:
    """The report's curve of a group evaluated with an action mask: the group itself for "none"."""
    return group if mask in ("none", "") else f"{group}+{mask}"


def display_label(group: str, df=None) -> str:
    """The label of a group (or curve key); for one not in DISPLAY_NAMES, its ``agent`` name in ``df``."""
    if group in GROUP_LABELS:
        return GROUP_LABELS[group]
    if df is not None:
        names = df.loc[df["group"] == group, "agent"].unique()
        if len(names):
            return str(names[0])
    base, _, mask = group.partition("+")
    return GROUP_LABELS[base] + MASK_SUFFIXES.get(mask, f" + {mask}") if base in GROUP_LABELS and mask else group


def policy_name(model_config) -> str:
    """The paper's name of the policy behind a ModelConfig, e.g. "DeepScene-Q" (the arch name if unknown)."""
    group = group_of(model_config)
    return DISPLAY_NAMES[group].policy if group in DISPLAY_NAMES else str(model_config.arch)


def group_of(model_config) -> str:
    """The group of a ModelConfig (inverse of VARIANTS)."""
    arch = model_config.arch
    if arch == "gcn":
        return "graph_q_agent_only" if model_config.graph.edges == "close_agent" else "graph_q_all_close"
    if arch == "deepsets":
        if model_config.all_lanes:
            return "deepsets_all_lanes"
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
