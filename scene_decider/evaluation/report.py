"""`scene-decider report`: results tables -> docs/results.md and PNG figures (matplotlib, SciPy).

Every number in the generated page comes from the tables given on the command line and their
manifests; nothing is typed in by hand. For each comparison of the paper (:data:`COMPARISONS`) the
report draws mean speed vs number of vehicles, one curve per agent group, with a band of one
standard deviation: over training runs where a group has several (the paper's 10 runs), else over
the scenarios of its single run (the band says which). At the largest traffic level in the tables
(90 vehicles in the full protocol) it runs Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``)
for each of the paper's claims, on the per-run means where both groups have >= 2 training runs, else
on the per-episode mean speeds, and states whether our numbers agree with the paper. The fast-lane
share (Fast Lanes) gets its own figure and table.
"""
from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from scene_decider.evaluation.protocol import (DEFAULT_EPISODE_STEPS, PAPER_SCENARIOS_PER_COUNT,
                                               PAPER_VEHICLE_COUNTS)
from scene_decider.evaluation.results import ResultsError, read_manifest, read_table

#: group key -> label in figures and tables
GROUP_LABELS: dict[str, str] = {
    "graph_q_all_close": "Graph-Q (all close vehicle edges)",
    "graph_q_agent_only": "Graph-Q (agent-only edges)",
    "deepsets": "Deep Sets",
    "deepsets_closest_lanes": "Deep Sets (closest lanes)",
    "vbin": "VBIN",
    "social_cnn": "Social-CNN",
    "deep_scene_sets": "Deep Scene-Sets (shared last layer)",
    "deep_scene_sets_separate": "Deep Scene-Sets (separate last layer)",
    "deep_scene_sets_multi_rho": "Deep Scene-Sets (multiple rho)",
    "deep_scene_graphs": "Deep Scene-Graphs",
    "lc2013": "rule-based (SUMO LC2013)",
    "keep": "keep lane",
    "random": "random",
}
REFERENCE_GROUPS = ("lc2013", "keep")
SIGNIFICANCE = 0.05


@dataclass(frozen=True)
class Claim:
    """A directional finding of the paper: ``better`` has a higher mean speed than ``worse``."""

    better: str
    worse: str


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
    Comparison("fast_lanes_inputs", "Fast Lanes: Deep Scene-Sets vs Deep Sets vs Deep Sets (closest lanes)",
               "fast_lanes", ("deep_scene_sets", "deepsets", "deepsets_closest_lanes"),
               "Deep Scene-Sets beat Deep Sets; Deep Sets restricted to the closest lanes collapses.",
               (Claim("deep_scene_sets", "deepsets"), Claim("deep_scene_sets", "deepsets_closest_lanes"),
                Claim("deepsets", "deepsets_closest_lanes"))),
    Comparison("fast_lanes_ablation", "Fast Lanes: shared vs separate last layer vs multiple rho", "fast_lanes",
               ("deep_scene_sets", "deep_scene_sets_separate", "deep_scene_sets_multi_rho"),
               "Sharing the last encoder layer between object types helps slightly and beats separate "
               "rho networks.",
               (Claim("deep_scene_sets", "deep_scene_sets_separate"),
                Claim("deep_scene_sets", "deep_scene_sets_multi_rho"))),
)
PAPER_STEPS = 1_250_000  # method.md, Learning
PAPER_RUNS = 10  # method.md, Evaluation
PAPER_FAST_LANE_SHARE = 0.39  # method.md: the learned agent drives on the fast lane 39.0 % of the time


def label(group: str, df: pd.DataFrame | None = None) -> str:
    if group in GROUP_LABELS:
        return GROUP_LABELS[group]
    if df is not None:
        names = df.loc[df["group"] == group, "agent"].unique()
        if len(names):
            return str(names[0])
    return group


@dataclass(frozen=True)
class WelchResult:
    """Welch's t-test of mean speed between two groups at one traffic level."""

    n_vehicles: int
    mean_a: float
    mean_b: float
    size_a: int
    size_b: int
    t: float
    p: float
    unit: str  # "training runs" or "episodes"


def _run_means(df: pd.DataFrame) -> pd.DataFrame:
    """Mean speed per (group, training run, scenario, n): the mean over the scenarios of one run."""
    return (df.groupby(["scenario", "group", "training_run", "n_vehicles"], as_index=False)
              .agg(mean_speed=("mean_speed", "mean"), episodes=("mean_speed", "size")))


def curve_stats(df: pd.DataFrame, scenario: str, group: str) -> pd.DataFrame:
    """Per n: mean speed over training runs (or episodes), its std, and which of the two the std is over."""
    sub = df[(df["scenario"] == scenario) & (df["group"] == group)]
    if sub.empty:
        return pd.DataFrame(columns=["n_vehicles", "mean", "std", "runs", "episodes", "std_over"])
    runs = _run_means(sub)
    out = []
    for n, part in runs.groupby("n_vehicles"):
        eps = sub[sub["n_vehicles"] == n]["mean_speed"].to_numpy()
        if len(part) >= 2:
            mean, std, over = part["mean_speed"].mean(), part["mean_speed"].std(ddof=1), "training runs"
        else:
            mean, std, over = eps.mean(), (eps.std(ddof=1) if len(eps) > 1 else 0.0), "scenarios"
        out.append({"n_vehicles": int(n), "mean": float(mean), "std": float(std), "runs": int(len(part)),
                    "episodes": int(len(eps)), "std_over": over})
    return pd.DataFrame(out)


def welch_test(df: pd.DataFrame, scenario: str, group_a: str, group_b: str, n_vehicles: int) -> WelchResult | None:
    """Welch's t-test of group_a vs group_b at n_vehicles, or None if either has no data there."""
    from scipy import stats

    sub = df[(df["scenario"] == scenario) & (df["n_vehicles"] == n_vehicles)]
    a, b = sub[sub["group"] == group_a], sub[sub["group"] == group_b]
    if a.empty or b.empty:
        return None
    ra, rb = _run_means(a), _run_means(b)
    if len(ra) >= 2 and len(rb) >= 2:
        xa, xb, unit = ra["mean_speed"].to_numpy(), rb["mean_speed"].to_numpy(), "training runs"
    else:
        xa, xb, unit = a["mean_speed"].to_numpy(), b["mean_speed"].to_numpy(), "episodes"
    if len(xa) < 2 or len(xb) < 2:
        t, p = math.nan, math.nan
    elif np.ptp(xa) == 0 and np.ptp(xb) == 0:  # no variance at all: the test is undefined
        t, p = (math.nan, math.nan) if xa[0] == xb[0] else (math.copysign(math.inf, xa[0] - xb[0]), 0.0)
    else:
        res = stats.ttest_ind(xa, xb, equal_var=False)
        t, p = float(res.statistic), float(res.pvalue)
    return WelchResult(int(n_vehicles), float(xa.mean()), float(xb.mean()), len(xa), len(xb), t, p, unit)


def verdict(res: WelchResult | None) -> str:
    """'agrees' / 'disagrees' (p < 0.05) or 'not significant' with the direction, for better-vs-worse."""
    if res is None:
        return "not evaluated (a group is missing)"
    if math.isnan(res.p):
        return "no test possible (too few samples)"
    direction = "same direction" if res.mean_a > res.mean_b else "opposite direction"
    if res.p < SIGNIFICANCE:
        return "agrees" if res.mean_a > res.mean_b else "disagrees"
    return f"not significant ({direction})"


def _plot_curves(ax, df: pd.DataFrame, scenario: str, groups: Sequence[str], references: Sequence[str]) -> list[str]:
    drawn = []
    for group in list(groups) + [r for r in references if r not in groups]:
        st = curve_stats(df, scenario, group)
        if st.empty:
            continue
        ref = group in references and group not in groups
        over = set(st["std_over"])
        trained = (df.loc[(df["scenario"] == scenario) & (df["group"] == group), "training_run"] != "-").any()
        band = ("std over training runs" if over == {"training runs"}
                else "std over scenarios, 1 training run" if trained else "std over scenarios")
        line, = ax.plot(st["n_vehicles"], st["mean"], marker="o", ms=3, ls="--" if ref else "-",
                        label=f"{label(group, df)} ({band})")
        ax.fill_between(st["n_vehicles"], st["mean"] - st["std"], st["mean"] + st["std"],
                        color=line.get_color(), alpha=0.12 if ref else 0.22, lw=0)
        drawn.append(group)
    ax.set_xlabel("number of vehicles")
    ax.set_ylabel("mean speed of the agent [m/s]")
    ax.grid(alpha=0.3)
    return drawn


def plot_comparison(df: pd.DataFrame, comp: Comparison, path: Path, subtitle: str = "") -> list[str]:
    """Mean speed vs n for the comparison's groups (+ references); returns the groups drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    drawn = _plot_curves(ax, df, comp.scenario, comp.groups, comp.references)
    ax.set_title(comp.title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    if drawn:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return drawn


def fast_lane_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per group on Fast Lanes: mean and std of the per-episode fast-lane share, per n and overall."""
    sub = df[(df["scenario"] == "fast_lanes") & df["fast_lane_share"].notna()]
    return (sub.groupby(["group", "n_vehicles"], as_index=False)
               .agg(share=("fast_lane_share", "mean"), std=("fast_lane_share", "std"),
                    episodes=("fast_lane_share", "size")))


def plot_fast_lane_share(df: pd.DataFrame, path: Path, subtitle: str = "") -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = fast_lane_stats(df)
    if st.empty:
        return False
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for group, part in st.groupby("group"):
        ax.plot(part["n_vehicles"], 100 * part["share"], marker="o", ms=3, label=label(group, df))
    ax.axhline(100 * PAPER_FAST_LANE_SHARE, color="grey", ls=":", lw=1, label="paper: learned agent, 39.0 %")
    ax.set_xlabel("number of vehicles")
    ax.set_ylabel("time on a fast lane [%]")
    ax.set_title("Fast Lanes: share of time on a fast lane" + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


# ---------------------------------------------------------------------------------------------- page


def _fmt(x: float, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}f}"


def _fmt_duration(seconds) -> str:
    if not isinstance(seconds, (int, float)) or math.isnan(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def _fmt_p(p: float) -> str:
    if math.isnan(p):
        return "-"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _protocol_line(manifest: dict) -> str:
    p = manifest.get("protocol", {})
    if not p:
        return "protocol unknown (no manifest)"
    full = "full protocol" if p.get("is_full") else "**REDUCED protocol**"
    return (f"{full}: scenario {p.get('scenario')}, n = {', '.join(str(n) for n in p.get('vehicle_counts', []))}, "
            f"{p.get('scenarios_per_count')} scenarios per n, {p.get('episode_steps')} decisions "
            f"({p.get('episode_duration_s', 0):.0f} s) per episode, seeds {p.get('seed_formula', '?')}")


def full_protocol_command(scenario: str, agents: Sequence[str], out: str) -> str:
    return ("scene-decider evaluate --scenario " + scenario + " "
            + " ".join(f"--agent {shlex.quote(a)}" for a in agents) + f" --out {out}")


@dataclass
class ReportInputs:
    """Loaded tables and their manifests."""

    table: pd.DataFrame
    sources: list[tuple[str, dict, pd.DataFrame]] = field(default_factory=list)


def load_inputs(paths: Sequence[str | Path]) -> ReportInputs:
    """Read every table (directory with results.csv + manifest.json, or a .csv/.parquet file)."""
    if not paths:
        raise ResultsError("report needs at least one results table")
    frames, sources = [], []
    for p in paths:
        df = read_table(p)
        sources.append((str(p), read_manifest(p), df))
        frames.append(df)
    table = pd.concat(frames, ignore_index=True)
    dup = table.duplicated(["agent", "training_run", "scenario", "n_vehicles", "scenario_index"])
    if dup.any():
        raise ResultsError(f"the tables {list(map(str, paths))} overlap: {int(dup.sum())} rows appear twice")
    return ReportInputs(table, sources)


def _budget_section(inputs: ReportInputs) -> list[str]:
    lines = ["## Budget behind the numbers", ""]
    rows = []
    for src, manifest, df in inputs.sources:
        machine = manifest.get("machine", {})
        mdesc = f"{machine.get('cpu', '?')}, {machine.get('cores', '?')} cores" if machine else "unknown"
        wall = manifest.get("wall_s")
        rows.append([f"`{src}`", _protocol_line(manifest), str(len(df)),
                     _fmt_duration(wall), mdesc,
                     f"`{manifest.get('command', '?')}`"])
    lines += ["Evaluation runs:", ""]
    lines += _md_table(["table", "protocol", "episodes", "wall time", "machine", "command"], rows)
    lines += ["", "Agents and their training budgets (from the saved policies' metadata):", ""]
    arows = []
    seen = set()
    for src, manifest, df in inputs.sources:
        for agent in manifest.get("agents", []):
            key = (agent.get("agent"), agent.get("training_run"), manifest.get("protocol", {}).get("scenario"))
            if key in seen:
                continue
            seen.add(key)
            tr = agent.get("training") or {}
            steps = tr.get("steps", agent.get("training_steps"))
            arows.append([
                str(key[2]), agent.get("agent", "?"), f"`{agent.get('group', '?')}`", agent.get("training_run", "-"),
                "-" if agent.get("agent_kind") != "policy" else (f"{steps:,}" if isinstance(steps, int) and steps >= 0 else "?"),
                "-" if agent.get("agent_kind") != "policy" else str(tr.get("seed", agent.get("training_seed", "?"))),
                "-" if agent.get("agent_kind") != "policy" else str(tr.get("dataset", "?")) + (
                    f" ({tr['dataset_transitions']:,} transitions)" if tr.get("dataset_transitions") else ""),
                "-" if agent.get("agent_kind") != "policy" else _fmt_duration(tr.get("wall_s")),
                "-" if agent.get("agent_kind") != "policy" else str(tr.get("machine", "?")),
                "-" if agent.get("agent_kind") != "policy" else ", ".join(
                    f"{k} {tr[k]:g}" if isinstance(tr[k], float) else f"{k} {tr[k]}"
                    for k in ("lr", "batch_size", "tau", "gamma", "lane_change_penalty") if tr.get(k) is not None) or "?",
            ])
    lines += [f"The paper trains each network for {PAPER_STEPS:,} optimization steps on 500,000 transitions and "
              f"reports mean and std over {PAPER_RUNS} training runs per architecture; compare with the steps and "
              "runs below.", ""]
    if arows:
        lines += _md_table(["scenario", "agent", "group", "training run", "training steps", "seed", "dataset",
                            "training wall time", "training machine", "hyperparameters"], arows)
    else:
        lines.append("(no manifest lists its agents)")
    lines.append("")
    return lines


def build_report(inputs: ReportInputs, out_md: Path, figures_dir: Path, command: str) -> str:
    """Write figures and the Markdown page; returns the page text."""
    df = inputs.table
    figures_dir.mkdir(parents=True, exist_ok=True)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    rel = lambda p: Path(p).resolve().relative_to(out_md.parent.resolve()).as_posix() \
        if Path(p).resolve().is_relative_to(out_md.parent.resolve()) else str(p)
    reduced = [m for _, m, _ in inputs.sources if not m.get("protocol", {}).get("is_full", False)]
    subtitle = "reduced protocol" if reduced else ""
    lines = ["# Results", "",
             f"Generated by `{command}` on {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} from "
             f"{len(inputs.sources)} results table(s). Do not edit by hand: rerun the command.", ""]
    if reduced:
        lines += ["> **Reduced protocol.** At least one table below was produced with fewer traffic levels, "
                  "scenarios or decisions per episode than the paper's protocol "
                  f"(n = {PAPER_VEHICLE_COUNTS[0]}, {PAPER_VEHICLE_COUNTS[1]}, ..., {PAPER_VEHICLE_COUNTS[-1]}; "
                  f"{PAPER_SCENARIOS_PER_COUNT} scenarios each; {DEFAULT_EPISODE_STEPS} decisions per episode). "
                  "Treat differences as indicative only. The full protocol for the same agents:", ">"]
        for src, m, d in inputs.sources:
            if m.get("protocol", {}).get("is_full", False):
                continue
            agents = [a.get("spec", "?") for a in m.get("agents", [])] or sorted(d["group"].unique())
            scen = m.get("protocol", {}).get("scenario", d["scenario"].iloc[0])
            lines.append(f"> `{full_protocol_command(scen, agents, 'results/' + scen + '_full')}`")
        lines.append("")
    head = lines
    lines = _budget_section(inputs)

    n_top = {s: int(part["n_vehicles"].max()) for s, part in df.groupby("scenario")}
    scenario_titles = {"highway": "Highway", "fast_lanes": "Fast Lanes"}
    for scen in sorted(n_top):
        present = list(dict.fromkeys(df.loc[df["scenario"] == scen, "group"]))
        learned = [g for g in GROUP_LABELS if g in present and g not in ("lc2013", "keep", "random")]
        order = learned + [g for g in present if g not in learned]
        overview = Comparison(f"overview_{scen}", f"{scenario_titles.get(scen, scen)}: all evaluated agents", scen,
                              tuple(order), "")
        fig = figures_dir / f"{overview.key}.png"
        drawn = plot_comparison(df, overview, fig, subtitle)
        stats_by = {g: curve_stats(df, scen, g).set_index("n_vehicles") for g in drawn}
        ns = sorted(set().union(*[set(st.index) for st in stats_by.values()]))
        rows = [[str(nv)] + [(f"{stats_by[g].loc[nv, 'mean']:.2f} ± {stats_by[g].loc[nv, 'std']:.2f}"
                              if nv in stats_by[g].index else "-") for g in drawn] for nv in ns]
        lines += [f"## {overview.title}", "", f"![{overview.title}]({rel(fig)})", "",
                  "Mean speed [m/s], mean ± std (over training runs where a group has several, else over "
                  "scenarios):", ""] + _md_table(["n"] + [label(g, df) for g in drawn], rows) + [""]
        refs = [g for g in ("lc2013", "keep") if g in drawn]
        trows = []
        for g in [g for g in drawn if g not in ("lc2013", "keep", "random")]:
            for r in refs:
                res = welch_test(df, scen, g, r, n_top[scen])
                if res is not None:
                    trows.append([f"{label(g, df)} vs {label(r, df)}", f"{res.mean_a:.3f} vs {res.mean_b:.3f}",
                                  f"{res.size_a} vs {res.size_b} {res.unit}", _fmt(res.t, 2), _fmt_p(res.p)])
        if trows:
            lines += [f"Learned agents against the references at {n_top[scen]} vehicles (Welch's t-test; a "
                      "reference comparison, not one of the paper's claims):", ""]
            lines += _md_table(["comparison", "mean speed [m/s]", "samples", "t", "p"], trows) + [""]
    summary_rows = []
    missing = []
    for comp in COMPARISONS:
        if comp.scenario not in n_top:
            missing.append((comp, list(comp.groups)))
            continue
        fig = figures_dir / f"{comp.key}.png"
        drawn = plot_comparison(df, comp, fig, subtitle)
        absent = [g for g in comp.groups if g not in drawn]
        if len([g for g in drawn if g in comp.groups]) < 2:  # nothing to compare
            fig.unlink(missing_ok=True)
            missing.append((comp, absent))
            continue
        n = n_top[comp.scenario]
        lines += [f"## {comp.title}", "", f"![{comp.title}]({rel(fig)})", "",
                  f"**Paper:** {comp.finding}", ""]
        if absent:
            lines += [f"Not evaluated here (no results): {', '.join(label(g) for g in absent)}.", ""]
        # mean speed table at every n
        groups = [g for g in dict.fromkeys(list(comp.groups) + list(comp.references)) if g in drawn]
        stats_by = {g: curve_stats(df, comp.scenario, g).set_index("n_vehicles") for g in groups}
        ns = sorted(set().union(*[set(s.index) for s in stats_by.values()]))
        header = ["n"] + [label(g, df) for g in groups]
        rows = [[str(nv)] + [(f"{stats_by[g].loc[nv, 'mean']:.2f} ± {stats_by[g].loc[nv, 'std']:.2f}"
                              if nv in stats_by[g].index else "-") for g in groups] for nv in ns]
        lines += ["Mean speed [m/s], mean ± std (over training runs where a group has several, else over "
                  "scenarios):", ""] + _md_table(header, rows) + [""]
        trows = []
        for claim in comp.claims:
            res = welch_test(df, comp.scenario, claim.better, claim.worse, n)
            v = verdict(res)
            summary_rows.append([comp.title, f"{label(claim.better, df)} > {label(claim.worse, df)}", str(n),
                                 _fmt_p(res.p) if res else "-", v])
            if res is None:
                trows.append([f"{label(claim.better, df)} > {label(claim.worse, df)}", "-", "-", "-", "-", v])
                continue
            trows.append([f"{label(claim.better, df)} > {label(claim.worse, df)}",
                          f"{res.mean_a:.3f} vs {res.mean_b:.3f}", f"{res.size_a} vs {res.size_b} {res.unit}",
                          _fmt(res.t, 2), _fmt_p(res.p), v])
        if trows:
            lines += [f"Welch's t-test at {n} vehicles (paper's claim: left is faster):", ""]
            lines += _md_table(["claim", "mean speed [m/s]", "samples", "t", "p", "ours vs paper"], trows) + [""]

    # fast lanes
    fl = fast_lane_stats(df)
    if not fl.empty:
        fig = figures_dir / "fast_lane_share.png"
        plot_fast_lane_share(df, fig, subtitle)
        sub = df[(df["scenario"] == "fast_lanes") & df["fast_lane_share"].notna()]
        overall = sub.groupby("group")["fast_lane_share"].agg(["mean", "std", "size"])
        lines += ["## Fast Lanes: time on a fast lane", "", f"![fast-lane share]({rel(fig)})", "",
                  "**Paper:** the learned agent drives on a fast lane 39.0 % of the time; the rule-based "
                  "controller rarely uses it.", ""]
        rows = [[label(g, df), f"{100 * r['mean']:.1f} %", f"{100 * (r['std'] if not math.isnan(r['std']) else 0):.1f} %",
                 str(int(r["size"]))] for g, r in overall.sort_values("mean", ascending=False).iterrows()]
        lines += _md_table(["agent", "share of time on a fast lane (all n)", "std over episodes", "episodes"], rows)
        lines.append("")
        from scipy import stats

        ref = sub[sub["group"] == "lc2013"]["fast_lane_share"].to_numpy()
        learned = [g for g in overall.index if g not in ("lc2013", "keep", "random")]
        if len(ref) >= 2 and learned:
            trows = []
            for g in learned:
                x = sub[sub["group"] == g]["fast_lane_share"].to_numpy()
                if len(x) < 2 or (np.ptp(x) == 0 and np.ptp(ref) == 0):
                    p = 0.0 if len(x) >= 2 and x[0] != ref[0] else math.nan
                else:
                    p = float(stats.ttest_ind(x, ref, equal_var=False).pvalue)
                res = WelchResult(0, float(x.mean()), float(ref.mean()), len(x), len(ref), math.nan, p, "episodes")
                v = verdict(res)
                trows.append([label(g, df), f"{100 * x.mean():.1f} % vs {100 * ref.mean():.1f} %", _fmt_p(p), v])
                summary_rows.append(["Fast Lanes: time on a fast lane",
                                     f"{label(g, df)} uses the fast lanes more than rule-based (SUMO LC2013)",
                                     "all", _fmt_p(p), v])
            for g in learned:
                x = sub[sub["group"] == g]["fast_lane_share"]
                summary_rows.append(["Fast Lanes: time on a fast lane",
                                     f"the learned agent is on a fast lane {100 * PAPER_FAST_LANE_SHARE:.1f} % of the time",
                                     "all", "-", f"{label(g, df)}: {100 * x.mean():.1f} % "
                                     f"({'lower' if x.mean() < PAPER_FAST_LANE_SHARE else 'higher'} than the paper's)"])
            lines += ["Welch's t-test of the per-episode share, learned agent vs rule-based (all traffic levels):", ""]
            lines += _md_table(["agent", "share vs rule-based", "p", "ours vs paper"], trows) + [""]

    # other metrics
    agg = (df.groupby(["scenario", "group"])
             .agg(episodes=("mean_speed", "size"), speed=("mean_speed", "mean"),
                  req=("lane_change_requests", "mean"), lc=("lane_changes", "mean"),
                  refused=("refused_lane_changes", "mean"), gate=("gate_rejections", "mean"),
                  gate_applied=("gate_applied", "all"), gate_mode=("gate_mode", "first"),
                  coll=("collisions", "sum"), steps=("steps", "mean"))
             .reset_index())
    lines += ["## All agents: per-episode metrics (means over all traffic levels)", ""]
    rows = [[r.scenario, label(r.group, df), str(r.episodes), f"{r.speed:.2f}", f"{r.req:.1f}", f"{r.lc:.1f}",
             f"{r.refused:.1f}", (f"{r.gate:.1f} ({r.gate_mode})" if r.gate_applied else "gate not applied"),
             str(int(r.coll)),
             f"{r.steps:.0f}"] for r in agg.itertuples()]
    lines += _md_table(["scenario", "agent", "episodes", "mean speed [m/s]", "lane-change requests",
                        "lane changes", "refused", "safety-gate rejections (gate mode)", "collisions (total)",
                        "decisions per episode"], rows) + [""]

    if summary_rows:  # first on the page, after the header
        head += ["## Agreement with the paper's findings", "",
                 f"Verdicts from Welch's t-test at the largest traffic level in the tables, significance level "
                 f"{SIGNIFICANCE}: 'agrees'/'disagrees' need p < 0.05; otherwise the direction of our difference "
                 "is given. Read them with the budgets below: our networks are trained far less than the "
                 "paper's where the budget table says so, and a group with one training run is compared over "
                 "episodes, not over training runs.", ""]
        head += _md_table(["comparison", "paper's claim", "n", "p", "ours"], summary_rows) + [""]
    lines = head + lines
    if missing:
        lines += ["## Not evaluated", "",
                  "These comparisons of the paper need trained networks we have not evaluated "
                  "(train them with `scene-decider experiment`, then evaluate and report):", ""]
        for comp, absent in missing:
            lines.append(f"- {comp.title}: missing {', '.join(label(g) for g in absent)}")
        lines.append("")
    text = "\n".join(lines)
    out_md.write_text(text)
    return text


# ------------------------------------------------------------------------------------ model cards

CARD_BEGIN = "<!-- BEGIN evaluation summary (generated by scene-decider report; do not edit) -->"
CARD_END = "<!-- END evaluation summary -->"


#: marker pairs that delimit a card's evaluation section; the content between them is replaced
CARD_MARKERS = (("<!-- EVALUATION START -->", "<!-- EVALUATION END -->"),)


def _card_section_bounds(lines: list[str]) -> tuple[int, int, str]:
    """(start, end, how) of the lines to replace.

    ``how`` is 'block' for our own BEGIN/END block (replaced with its markers), 'inner' for the lines
    between a pair of :data:`CARD_MARKERS` (the shipped cards' reserved section; markers kept), or
    'section' for the body of the first section whose heading mentions 'evaluation'.
    """
    import re

    def find(begin: str, end_marker: str) -> tuple[int, int] | None:
        for i, line in enumerate(lines):
            if line.strip() == begin:
                for j in range(i + 1, len(lines)):
                    if lines[j].strip() == end_marker:
                        return i, j
                raise ResultsError(f"{begin!r} without {end_marker!r}")
        return None

    for begin, end_marker in CARD_MARKERS:
        hit = find(begin, end_marker)
        if hit:
            return hit[0] + 1, hit[1], "inner"
    hit = find(CARD_BEGIN, CARD_END)
    if hit:
        return hit[0], hit[1] + 1, "block"
    for i, line in enumerate(lines):
        m = re.match(r"^(#{2,6})\s+.*evaluation", line, re.IGNORECASE)
        if m:
            level, end = len(m.group(1)), len(lines)
            for j in range(i + 1, len(lines)):
                h = re.match(r"^(#{1,6})\s", lines[j])
                if h and len(h.group(1)) <= level:
                    end = j
                    break
            return i + 1, end, "section"
    raise ResultsError("no evaluation section (no EVALUATION START/END markers, no heading mentioning 'evaluation')")


def model_card_summary(inputs: ReportInputs, policy_path: str, command: str, results_page: str) -> list[str]:
    """The evaluation-summary lines for the policy at ``policy_path`` (its rows in the tables)."""
    df = inputs.table
    mine = df[df["policy_path"].map(lambda p: bool(p) and Path(p).resolve() == Path(policy_path).resolve())]
    if mine.empty:
        raise ResultsError(f"no rows of the policy {policy_path} in the tables")
    scenario = str(mine["scenario"].iloc[0])
    group, run = str(mine["group"].iloc[0]), str(mine["training_run"].iloc[0])
    manifest = next((m for _, m, d in inputs.sources if ((d["policy_path"] == mine["policy_path"].iloc[0]).any())), {})
    machine = manifest.get("machine", {})
    lines = [CARD_BEGIN, "",
             f"Generated by `{command}`; the full page is [{results_page}]({results_page}).", "",
             f"- Protocol: {_protocol_line(manifest)}.",
             f"- Evaluated on: {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores; "
             f"evaluation command `{manifest.get('command', '?')}` "
             f"({_fmt_duration(manifest.get('wall_s'))} for all agents of that run)."]
    if not manifest.get("protocol", {}).get("is_full", False):
        lines.append(f"- **Reduced protocol**: indicative only. Full protocol: `scene-decider evaluate --scenario "
                     f"{scenario} --agent {group}={policy_path} --agent lc2013 --agent keep --out results/{scenario}`.")
    sub = df[df["scenario"] == scenario]
    others = [g for g in ("lc2013", "keep") if g in set(sub["group"])]
    rows = []
    this = sub[(sub["group"] == group) & (sub["training_run"] == run)]
    for n, part in this.groupby("n_vehicles"):
        cells = [str(n), f"{part['mean_speed'].mean():.2f} ± {part['mean_speed'].std(ddof=1) if len(part) > 1 else 0:.2f}"]
        for g in others:
            o = sub[(sub["group"] == g) & (sub["n_vehicles"] == n)]["mean_speed"]
            cells.append(f"{o.mean():.2f} ± {o.std(ddof=1) if len(o) > 1 else 0:.2f}" if len(o) else "-")
        rows.append(cells)
    lines += ["", "Mean speed [m/s] per traffic level (mean ± std over scenarios):", ""]
    lines += _md_table(["n", label(group, df) + " (this policy)"] + [label(g, df) for g in others], rows)
    n_top = int(this["n_vehicles"].max())
    tests = []
    for g in others:
        one = sub[((sub["group"] == group) & (sub["training_run"] == run)) | (sub["group"] == g)]
        res = welch_test(one, scenario, group, g, n_top)
        if res is not None:
            tests.append(f"{label(group, df)} {res.mean_a:.2f} vs {label(g, df)} {res.mean_b:.2f} m/s at n = {n_top}: "
                         f"Welch t = {_fmt(res.t)}, p = {_fmt_p(res.p)} ({res.size_a} vs {res.size_b} {res.unit})")
    if tests:
        lines += [""] + [f"- {t}" for t in tests]
    share = this["fast_lane_share"].dropna()
    if len(share):
        ref = sub[sub["group"] == "lc2013"]["fast_lane_share"].dropna()
        lines.append(f"- Time on a fast lane: {100 * share.mean():.1f} % (paper's learned agent: 39.0 %)"
                     + (f"; rule-based LC2013 on the same scenarios: {100 * ref.mean():.1f} %" if len(ref) else ""))
    lines.append(f"- Per episode ({len(this)} episodes): {this['lane_change_requests'].mean():.1f} lane-change requests, "
                 f"{this['lane_changes'].mean():.1f} executed, {this['refused_lane_changes'].mean():.1f} refused; "
                 + (f"{this['gate_rejections'].mean():.1f} the safety gate would reject ({this['gate_mode'].iloc[0]} mode)"
                    if this["gate_applied"].all() else "safety gate not applied")
                 + f"; collisions in total: {int(this['collisions'].sum())}.")
    lines += ["", CARD_END]
    return lines


def update_model_card(card: Path, summary: list[str]) -> None:
    """Replace only the evaluation-summary section of ``card`` with ``summary`` (idempotent)."""
    try:
        lines = card.read_text().splitlines()
    except FileNotFoundError as exc:
        raise ResultsError(f"{card}: no model card") from exc
    try:
        start, end, how = _card_section_bounds(lines)
    except ResultsError as exc:
        raise ResultsError(f"{card}: {exc}") from exc
    if how == "inner":  # between the card's own markers: our lines without our markers
        summary = [ln for ln in summary if ln not in (CARD_BEGIN, CARD_END)]
        while summary and not summary[0].strip():
            summary = summary[1:]
        while summary and not summary[-1].strip():
            summary = summary[:-1]
        body = summary
    else:
        body = summary if how == "block" else [""] + summary + [""]
    new = lines[:start] + body + lines[end:]
    card.write_text("\n".join(new).rstrip("\n") + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scene-decider report", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tables", nargs="+",
                        help="results directories (results.csv + manifest.json) or .csv/.parquet tables")
    parser.add_argument("--out", default="docs/results.md", help="Markdown page to write (default: %(default)s)")
    parser.add_argument("--figures", default="docs/figures", help="directory of the PNG figures (default: %(default)s)")
    parser.add_argument("--model-card", dest="model_cards", action="append", default=[], metavar="POLICY_DIR",
                        help="also rewrite the evaluation-summary section (only) of POLICY_DIR/MODEL_CARD.md "
                             "from this policy's rows (repeatable)")
    args = parser.parse_args(argv)
    command = "scene-decider report " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    try:
        inputs = load_inputs(args.tables)
    except ResultsError as exc:
        print(f"scene-decider report: {exc}", file=sys.stderr)
        return 2
    build_report(inputs, Path(args.out), Path(args.figures), command)
    print(f"wrote {args.out} and figures in {args.figures}")
    for policy_dir in args.model_cards:
        card = Path(policy_dir) / "MODEL_CARD.md"
        rel = os.path.relpath(Path(args.out).resolve(), card.parent.resolve())
        try:
            update_model_card(card, model_card_summary(inputs, policy_dir, command, rel))
        except ResultsError as exc:
            print(f"scene-decider report: {exc}", file=sys.stderr)
            return 2
        print(f"updated the evaluation summary of {card}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
