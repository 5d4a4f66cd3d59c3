"""What the paper found (method.md, Evaluation): its figures' comparisons, directional claims and budget.

:data:`COMPARISONS` lists each figure of the paper with the groups it compares and the claims the
report tests; :func:`verdict` turns the t-test of a claim into "agrees" / "disagrees" / "not
significant (direction)" or says why no test was possible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scene_decider.evaluation.stats import SIGNIFICANCE, TOO_FEW, TestResult

REFERENCE_GROUPS = ("lc2013", "keep")
PAPER_STEPS = 1_250_000  # method.md, Learning
PAPER_RUNS = 10  # method.md, Evaluation
PAPER_FAST_LANE_SHARE = 0.39  # method.md: the learned agent drives on the fast lane 39.0 % of the time


@dataclass(frozen=True)
class Claim:
    """A finding of the paper: ``better`` has a higher mean speed than ``worse``, or with ``similar`` the two
    perform alike (then ``better``/``worse`` are only the order of the two)."""

    better: str
    worse: str
    similar: bool = False


@dataclass(frozen=True)
class Comparison:
    """One figure of the paper: which groups it compares in which scenario, and what the paper found."""

    key: str
    title: str
    scenario: str
    groups: tuple[str, ...]
    finding: str
    claims: tuple[Claim, ...] = ()
    references: tuple[str, ...] = REFERENCE_GROUPS


COMPARISONS: tuple[Comparison, ...] = (
    Comparison("highway_architectures", "Highway: Graph-Q vs Deep Sets vs VBIN vs Social-CNN", "highway",
               ("graph_q_all_close", "deepsets", "vbin", "social_cnn"),
               "Graph-Q (all close vehicle connections) beats VBIN and Social-CNN, and beats Deep Sets except "
               "in very light traffic (t-test at 90 vehicles: p = 0.0011 DeepSet-Q vs Graph-Q, p = 0.0848 "
               "Graph-Q vs VBIN).",
               (Claim("graph_q_all_close", "deepsets"), Claim("graph_q_all_close", "vbin"),
                Claim("graph_q_all_close", "social_cnn"))),
    Comparison("highway_edges", "Highway: Graph-Q agent-only vs all close vehicle edges", "highway",
               ("graph_q_all_close", "graph_q_agent_only"),
               "Edges between all close vehicles slightly beat agent-only edges.",
               (Claim("graph_q_all_close", "graph_q_agent_only"),)),
    Comparison("fast_lanes_architectures", "Fast Lanes: Deep Scene-Sets vs Deep Scene-Graphs vs rule-based",
               "fast_lanes", ("deep_scene_sets", "deep_scene_graphs", "lc2013"),
               "Deep Scene-Sets slightly beat Deep Scene-Graphs; both beat the rule-based controller, which "
               "rarely uses the fast lanes (the learned agent is on a fast lane 39.0 % of the time).",
               (Claim("deep_scene_sets", "deep_scene_graphs"), Claim("deep_scene_sets", "lc2013"),
                Claim("deep_scene_graphs", "lc2013"))),
    Comparison("fast_lanes_inputs", "Fast Lanes: Deep Scene-Sets vs Deep Sets (all lanes) vs Deep Sets (closest lanes)",
               "fast_lanes", ("deep_scene_sets", "deepsets_all_lanes", "deepsets_closest_lanes"),
               "Deep Sets with a fixed feature representation of the exact same lane features (missing lanes "
               "filled with dummy values) perform similarly to Deep Scene-Sets; Deep Sets restricted to the "
               "own, left and right lane cannot see the fast lane and collapse.",
               (Claim("deep_scene_sets", "deepsets_all_lanes", similar=True),
                Claim("deep_scene_sets", "deepsets_closest_lanes"),
                Claim("deepsets_all_lanes", "deepsets_closest_lanes"))),
    Comparison("fast_lanes_ablation", "Fast Lanes: shared vs separate last layer vs multiple rho", "fast_lanes",
               ("deep_scene_sets", "deep_scene_sets_separate", "deep_scene_sets_multi_rho"),
               "Sharing the last encoder layer between object types helps slightly and beats separate "
               "rho networks.",
               (Claim("deep_scene_sets", "deep_scene_sets_separate"),
                Claim("deep_scene_sets", "deep_scene_sets_multi_rho"))),
)


#: [m/s] a claim that two variants perform alike "agrees" when the 90 % confidence interval of the
#: difference of mean speeds lies within +- this (two one-sided tests at 0.05); our choice, the paper
#: gives no margin: ~4 % of the learned agents' mean speed at 90 vehicles, a fifth of their lead over LC2013
EQUIVALENCE_MARGIN = 0.25


def verdict(res: TestResult | None, similar: bool = False) -> str:
    """For better-vs-worse: 'agrees' / 'disagrees' (p < 0.05) or 'not significant' with the direction.
    For a claim that the two are ``similar`` (an equivalence claim): 'disagrees' at p < 0.05, 'agrees' when
    the 90 % CI of the difference lies within +-EQUIVALENCE_MARGIN, otherwise 'not shown either way'."""
    if res is None:
        return "not evaluated (a group is missing)"
    if math.isnan(res.p):
        return f"no test possible ({res.reason or TOO_FEW})"
    if similar:
        if res.p < SIGNIFICANCE:
            return f"disagrees (the {'first' if res.mean_a > res.mean_b else 'second'} is faster)"
        lo, hi = res.ci(0.90)
        m = EQUIVALENCE_MARGIN
        if -m < lo and hi < m:
            return f"agrees (equivalent within ±{m} m/s: 90 % CI of the difference [{lo:.2f}, {hi:.2f}])"
        ci = f"[{lo:.2f}, {hi:.2f}]" if not math.isnan(lo) else "undefined"
        return f"not shown either way (no significant difference; the 90 % CI {ci} m/s exceeds ±{m})"
    direction = "same direction" if res.mean_a > res.mean_b else "opposite direction"
    if res.p < SIGNIFICANCE:
        return "agrees" if res.mean_a > res.mean_b else "disagrees"
    return f"not significant ({direction})"
