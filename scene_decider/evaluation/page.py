"""The Markdown results page (docs/results.md): loading the tables, one function per section.

Every number on the page comes from the tables given to :func:`load_inputs` and their manifests;
nothing is typed in by hand. Tables of one scenario must share one protocol (traffic levels,
scenarios per level, decisions per episode): :func:`load_inputs` refuses a mix, since one figure or
t-test over both would compare episodes of different length and seeds. Each action mask of a policy
is its own curve (:func:`scene_decider.evaluation.groups.curve_key`), so the paper's claims are
tested on the paper's setting (no mask) and the masked curves are compared with it separately.
"""
from __future__ import annotations

import math
import os
import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from scene_decider.machine import summary as machine_summary
from scene_decider.safety.action_mask import DEFAULT_MASK, MASK_MODES
from scene_decider.evaluation.figures import plot_comparison, plot_fast_lane_share
from scene_decider.evaluation.groups import (
    GROUP_LABELS,
    RULE_GROUPS,
    SCENARIO_TITLES,
    curve_key,
    display_label,
)
from scene_decider.evaluation.paper_claims import (
    COMPARISONS,
    EQUIVALENCE_MARGIN,
    PAPER_FAST_LANE_SHARE,
    PAPER_RUNS,
    PAPER_STEPS,
    Comparison,
    verdict,
)
from scene_decider.evaluation.protocol import (
    DEFAULT_EPISODE_STEPS,
    EVAL_SEED_BASE,
    PAPER_SCENARIOS_PER_COUNT,
    PAPER_VEHICLE_COUNTS,
)
from scene_decider.evaluation.results import (
    ResultsError,
    manifest_commands,
    read_manifest_if_any,
    read_table,
    table_paths,
    with_stale_counts_unmeasured,
)
from scene_decider.evaluation.stats import (
    SIGNIFICANCE,
    curve_stats,
    decision_quality,
    fast_lane_stats,
    claim_test,
    compare_groups,
    paired_test,
)

#: goals for a policy's proposals (issue #13): at most this share of requests refused, at most this
#: long stopped at lane ends per episode [s]
GOAL_REFUSED_SHARE = 0.10
GOAL_STOPPED_AT_LANE_END_S = 2.0
NOT_MEASURED = "not measured"

# --------------------------------------------------------------------------------------- format


def fmt(x: float, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}f}"


def fmt_duration(seconds) -> str:
    if not isinstance(seconds, (int, float)) or math.isnan(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def fmt_p(p: float) -> str:
    """A p-value for a table: "-" when not computed; one that underflowed to 0 in float64 is "< 1e-300"."""
    if math.isnan(p):
        return "-"
    if p <= 0.0:
        return "< 1e-300"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def _pct(x: float, missing: str = NOT_MEASURED) -> str:
    return missing if x is None or math.isnan(x) else f"{100 * x:.1f} %"


def _num(x: float, digits: int = 1, missing: str = NOT_MEASURED) -> str:
    return missing if x is None or math.isnan(x) else f"{x:.{digits}f}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def protocol_line(manifest: dict) -> str:
    p = manifest.get("protocol", {})
    if not p:
        return "protocol unknown (no manifest)"
    full = "full protocol" if p.get("is_full") else "**REDUCED protocol**"
    return (f"{full}: scenario {p.get('scenario')}, n = {', '.join(str(n) for n in p.get('vehicle_counts', []))}, "
            f"{p.get('scenarios_per_count')} scenarios per n, {p.get('episode_steps')} decisions "
            f"({p.get('episode_duration_s', 0):.0f} s) per episode, seeds {p.get('seed_formula', '?')}")


def commands_text(manifest: dict) -> str:
    """The command(s) that wrote a results directory, each in backticks (first recorded first)."""
    return " and ".join(f"`{c}`" for c in manifest_commands(manifest)) or "`?`"


def full_protocol_command(scenario: str, agents: Sequence[str], out: str, masks: Sequence[str] = ()) -> str:
    """The ``evaluate`` command of the full protocol for these agents (``masks``: of their policies).

    One call where one ``--mask`` choice gives exactly these masks (none given or only the default:
    no option; none + the default: ``both``; all three: ``all``), else one call per mask into the
    same ``out`` joined with ``&&`` (as docs/results/run.sh evaluates the masked table)."""
    kinds = frozenset(masks)
    options = {frozenset(): [""], frozenset({DEFAULT_MASK}): [""], frozenset({"none", DEFAULT_MASK}): [" --mask both"],
               frozenset(MASK_MODES): [" --mask all"]}.get(kinds) or [f" --mask {k}" for k in sorted(kinds)]
    call = "scene-decider evaluate --scenario " + scenario + " " + " ".join(f"--agent {shlex.quote(a)}" for a in agents)
    return " && ".join(call + option + f" --out {out}" for option in options)


# ---------------------------------------------------------------------------------------- inputs


@dataclass
class ReportInputs:
    """Loaded tables and their manifests; ``table['group']`` holds the curve key (group + mask)."""

    table: pd.DataFrame
    sources: list[tuple[str, dict, pd.DataFrame]] = field(default_factory=list)


def protocol_key(manifest: dict, df: pd.DataFrame, source: str) -> tuple:
    """(scenario, traffic levels, scenarios per level, decisions per episode, seed base) of one table."""
    p = manifest.get("protocol") or {}
    if p.get("vehicle_counts"):
        return (p.get("scenario"), tuple(sorted(p["vehicle_counts"])), int(p.get("scenarios_per_count", -1)),
                int(p.get("episode_steps", -1)), int(p.get("seed_base", EVAL_SEED_BASE)))
    steps = sorted(set(df["episode_steps"]))
    if len(steps) > 1:
        raise ResultsError(f"{source}: episodes of different lengths {steps} in one table")
    scen = sorted(set(df["scenario"]))
    bases = sorted(set((df["seed"] - 100 * df["n_vehicles"] - df["scenario_index"]).astype(int))) if len(df) else []
    return (scen[0] if len(scen) == 1 else tuple(scen), tuple(sorted({int(n) for n in df["n_vehicles"]})),
            int(df["scenario_index"].nunique()), int(steps[0]), bases[0] if len(bases) == 1 else tuple(bases))


def _describe(key: tuple) -> str:
    scen, ns, k, steps, base = key
    seeds = "" if base == EVAL_SEED_BASE else f", seeds {base} + 100 n + k (not the evaluation seeds)"
    return f"{scen}: n = {', '.join(map(str, ns))}, {k} scenarios per n, {steps} decisions{seeds}"


def load_inputs(paths: Sequence[str | Path]) -> ReportInputs:
    """Read every table (directory with results.csv + manifest.json, or a .csv/.parquet file; a
    directory without results.csv stands for every results directory below it, :func:`table_paths`).

    Raises ResultsError for a missing/malformed table, rows that appear in two tables, or two
    tables of one scenario with different protocols (report them separately).
    """
    if not paths:
        raise ResultsError("report needs at least one results table")
    paths = table_paths(paths)
    frames, sources, protocols = [], [], {}
    for p in paths:
        manifest = read_manifest_if_any(p)
        df = with_stale_counts_unmeasured(read_table(p), manifest)  # an earlier count: restate it
        for scen in sorted(set(df["scenario"])):
            key = protocol_key(manifest, df[df["scenario"] == scen], str(p))
            protocols.setdefault(scen, {}).setdefault(key, []).append(str(p))
        sources.append((str(p), manifest, df))
        frames.append(df)
    for scen, keys in protocols.items():
        if len(keys) > 1:
            listed = "; ".join(f"{', '.join(srcs)} ({_describe(k)})" for k, srcs in keys.items())
            raise ResultsError(f"tables of different protocols for {scen}: {listed}. One figure or t-test "
                               "over both would mix them: report them separately")
    table = pd.concat(frames, ignore_index=True)
    dup = table.duplicated(["agent", "training_run", "scenario", "n_vehicles", "scenario_index"])
    if dup.any():
        raise ResultsError(f"the tables {list(map(str, paths))} overlap: {int(dup.sum())} rows appear twice")
    table["group"] = [curve_key(g, m) for g, m in zip(table["group"], table["action_mask"])]
    return ReportInputs(table, sources)


# -------------------------------------------------------------------------------------- sections


def _header(inputs: ReportInputs, command: str, sections: Sequence[tuple[str, str]] = (),
            title: str = "Results", intro: str = "") -> list[str]:
    lines = [f"# {title}", "",
             f"Generated by `{command}` on {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')} from "
             f"{len(inputs.sources)} results table(s). Do not edit by hand: rerun the command.", ""]
    if intro.strip():
        lines += [intro.strip("\n"), ""]
    titles = [ln[3:].strip() for _, md in sections for ln in md.splitlines()[:1] if ln.startswith("## ")]
    if titles:
        lines += ["Also on this page, from other commands (near the end): "
                  + "; ".join(f"\"{t}\"" for t in titles) + ".", ""]
    reduced = [m for _, m, _ in inputs.sources if not m.get("protocol", {}).get("is_full", False)]
    if not reduced:
        return lines
    lines += ["> **Reduced protocol.** At least one table below was produced with fewer traffic levels, "
              "scenarios or decisions per episode than the paper's protocol "
              f"(n = {PAPER_VEHICLE_COUNTS[0]}, {PAPER_VEHICLE_COUNTS[1]}, ..., {PAPER_VEHICLE_COUNTS[-1]}; "
              f"{PAPER_SCENARIOS_PER_COUNT} scenarios each; {DEFAULT_EPISODE_STEPS} decisions per episode). "
              "Treat differences as indicative only. The full protocol for the same agents:", ">"]
    for _, m, d in inputs.sources:
        if m.get("protocol", {}).get("is_full", False):
            continue
        listed = m.get("agents", [])
        agents = list(dict.fromkeys(a.get("spec", "?") for a in listed)) or sorted(d["group"].unique())
        masks = [a.get("mask", "none") for a in listed if a.get("agent_kind") == "policy"]
        scen = m.get("protocol", {}).get("scenario", d["scenario"].iloc[0])
        lines.append(f"> `{full_protocol_command(scen, agents, 'results/' + scen + '_full', masks)}`")
    lines.append("")
    return lines


def _budget_section(inputs: ReportInputs) -> list[str]:
    lines = ["## Budget behind the numbers", ""]
    rows = []
    for src, manifest, df in inputs.sources:
        machine = manifest.get("machine", {})
        mdesc = machine_summary(machine) if machine else "unknown"
        derived = manifest.get("derived_from")
        rows.append([f"`{src}`", protocol_line(manifest), str(len(df)),
                     "- (rows copied)" if derived else fmt_duration(manifest.get("wall_s")),
                     fmt_duration(episodes_time(df)), mdesc,
                     f"rows copied from {derived}, written by {commands_text(manifest)}" if derived
                     else commands_text(manifest)])
    lines += ["Evaluation runs (wall time: every call that wrote the table, resumes and episodes recomputed "
              "later included; episode time: the kept episodes' own wall times summed, what a rerun costs "
              "one worker):", ""]
    lines += md_table(["table", "protocol", "episodes", "wall time", "episode time", "machine", "command"], rows)
    lines += ["", "Agents and their training budgets (from the saved policies' metadata):", ""]
    arows = []
    seen = set()
    for _, manifest, _ in inputs.sources:
        for agent in manifest.get("agents", []):
            key = (agent.get("agent"), agent.get("training_run"), manifest.get("protocol", {}).get("scenario"))
            if key not in seen:
                seen.add(key)
                arows.append(_budget_row(agent, key))
    lines += [f"The paper trains each network for {PAPER_STEPS:,} optimization steps on 500,000 transitions and "
              f"reports mean and std over {PAPER_RUNS} training runs per architecture; compare with the steps and "
              "runs below.", ""]
    if arows:
        lines += md_table(["scenario", "agent", "group", "training run", "training steps", "seed", "dataset",
                           "training wall time", "training machine", "hyperparameters"], arows)
    else:
        lines.append("(no manifest lists its agents)")
    lines += ["", compute_line(inputs), ""]
    return lines


def compute_line(inputs: ReportInputs) -> str:
    """The compute behind the page: training wall time of every distinct training run (and as process
    time: runs trained stacked in one process share its wall time) and the evaluations' wall time."""
    runs: dict = {}
    for _, manifest, _ in inputs.sources:
        for agent in manifest.get("agents", []):
            tr = agent.get("training") or {}
            if agent.get("agent_kind") == "policy" and isinstance(tr.get("wall_s"), (int, float)):
                runs[(agent.get("training_run"), tr.get("weights_sha256"))] = tr
    train_s = sum(t["wall_s"] for t in runs.values())
    process_s = sum(t["wall_s"] / max(1, int(t.get("seeds_in_process") or 1)) for t in runs.values())
    eval_s = sum(evaluation_wall_s(m, df) for _, m, df in inputs.sources)
    episode_s = sum(episodes_time(df) for _, _, df in inputs.sources)
    copied = any(m.get("derived_from") for _, m, _ in inputs.sources)
    return (f"Compute behind this page: {len(runs)} training run(s), {train_s / 3600:.2f} h of training wall time "
            f"({process_s / 3600:.2f} h of process time: runs trained stacked in one process share it), "
            f"{eval_s / 3600:.2f} h of evaluation wall time over {len(inputs.sources)} table(s) "
            + ("(a table of rows copied from another counts its episodes' time) " if copied else "")
            + f"({episode_s / 3600:.2f} h of episode time in the kept episodes).")


def evaluation_wall_s(manifest: dict, df: pd.DataFrame) -> float:
    """[s] the evaluation wall time a table stands for: its manifest's, or for rows copied from another
    table (``derived_from``; the manifest's wall time is the whole source run's) the rows' episode time."""
    if manifest.get("derived_from"):
        return episodes_time(df)
    return float(manifest.get("wall_s") or 0.0)


def episodes_time(df: pd.DataFrame) -> float:
    """The table's episodes' own wall times summed [s] (0 for tables without the column)."""
    if "wall_s" not in df.columns:
        return 0.0
    return float(pd.to_numeric(df["wall_s"], errors="coerce").fillna(0.0).sum())


def _budget_row(agent: dict, key: tuple) -> list[str]:
    tr = agent.get("training") or {}
    steps = tr.get("steps", agent.get("training_steps"))
    row = [str(key[2]), agent.get("agent", "?"), f"`{agent.get('group', '?')}`", agent.get("training_run", "-")]
    if agent.get("agent_kind") != "policy":
        return row + ["-"] * 6
    hyper = ", ".join(f"{k} {tr[k]:g}" if isinstance(tr[k], float) else f"{k} {tr[k]}"
                      for k in ("lr", "batch_size", "tau", "gamma", "lane_change_penalty") if tr.get(k) is not None)
    return row + [f"{steps:,}" if isinstance(steps, int) and steps >= 0 else "?",
                  str(tr.get("seed", agent.get("training_seed", "?"))),
                  str(tr.get("dataset", "?")) + (f" ({tr['dataset_transitions']:,} transitions)"
                                                 if tr.get("dataset_transitions") else ""),
                  fmt_duration(tr.get("wall_s")), str(tr.get("machine", "?")), hyper or "?"]


def _speed_table(df: pd.DataFrame, scenario: str, groups: Sequence[str]) -> list[str]:
    stats_by = {g: curve_stats(df, scenario, g).set_index("n_vehicles") for g in groups}
    ns = sorted(set().union(*[set(st.index) for st in stats_by.values()]))
    rows = [[str(nv)] + [(f"{stats_by[g].loc[nv, 'mean']:.2f} ± {stats_by[g].loc[nv, 'std']:.2f}"
                          if nv in stats_by[g].index else "-") for g in groups] for nv in ns]
    return (["Mean speed [m/s], mean ± std (over training runs where a group has several, else over "
             "scenarios):", ""] + md_table(["n"] + [display_label(g, df) for g in groups], rows) + [""])


def _curve_order(present: Sequence[str]) -> list[str]:
    """Learned curves in the order of the paper's groups (each unmasked before its masks), then the rest."""
    known = list(GROUP_LABELS)
    learned = [g for g in present if g.partition("+")[0] in known and g.partition("+")[0] not in RULE_GROUPS]
    learned.sort(key=lambda g: (known.index(g.partition("+")[0]), g))
    return learned + [g for g in present if g not in learned]


@dataclass
class _Context:
    df: pd.DataFrame
    figures_dir: Path
    out_md: Path
    subtitle: str
    n_top: dict

    def rel(self, p: Path) -> str:
        """``p`` as a link from the page: relative to the page's directory (``..`` where the figures are not below it)."""
        return Path(os.path.relpath(Path(p).resolve(), self.out_md.parent.resolve())).as_posix()


def _overview_section(ctx: _Context, scen: str) -> list[str]:
    df = ctx.df
    present = list(dict.fromkeys(df.loc[df["scenario"] == scen, "group"]))
    overview = Comparison(f"overview_{scen}", f"{SCENARIO_TITLES.get(scen, scen)}: all evaluated agents", scen,
                          tuple(_curve_order(present)), "")
    fig = ctx.figures_dir / f"{overview.key}.png"
    drawn = plot_comparison(df, overview, fig, ctx.subtitle)
    lines = [f"## {overview.title}", "", f"![{overview.title}]({ctx.rel(fig)})", ""] + _speed_table(df, scen, drawn)
    refs = [g for g in ("lc2013", "keep") if g in drawn]
    trows = []
    for g in [g for g in drawn if g not in RULE_GROUPS]:
        for r in refs:
            res = claim_test(df, scen, g, r, ctx.n_top[scen])
            if res is not None:
                trows.append([f"{display_label(g, df)} vs {display_label(r, df)}",
                              f"{res.mean_a:.3f} vs {res.mean_b:.3f}", res.samples, fmt(res.t, 2), fmt_p(res.p)])
    if trows:
        lines += [f"Learned agents against the references at {ctx.n_top[scen]} vehicles (two-sided t-tests as "
                  "in the agreement table; a reference comparison, not one of the paper's claims):", ""]
        lines += md_table(["comparison", "mean speed [m/s]", "samples", "t", "p"], trows) + [""]
    return lines


def _comparison_section(ctx: _Context, comp: Comparison, summary_rows: list) -> list[str] | None:
    """The section of one of the paper's figures; None when fewer than two of its groups were evaluated."""
    df = ctx.df
    fig = ctx.figures_dir / f"{comp.key}.png"
    drawn = plot_comparison(df, comp, fig, ctx.subtitle)
    absent = [g for g in comp.groups if g not in drawn]
    if len([g for g in drawn if g in comp.groups]) < 2:  # nothing to compare
        fig.unlink(missing_ok=True)
        return None
    n = ctx.n_top[comp.scenario]
    lines = [f"## {comp.title}", "", f"![{comp.title}]({ctx.rel(fig)})", "", f"**Paper:** {comp.finding}", ""]
    if absent:
        lines += [f"Not evaluated here (no results): {', '.join(display_label(g) for g in absent)}.", ""]
    groups = [g for g in dict.fromkeys(list(comp.groups) + list(comp.references)) if g in drawn]
    lines += _speed_table(df, comp.scenario, groups)
    trows = []
    for claim in comp.claims:
        res = claim_test(df, comp.scenario, claim.better, claim.worse, n)
        v = verdict(res, claim.similar)
        name = f"{display_label(claim.better, df)} {'≈' if claim.similar else '>'} {display_label(claim.worse, df)}"
        summary_rows.append([comp.title, name, str(n), fmt_p(res.p) if res else "-", v])
        if res is None:
            trows.append([name, "-", "-", "-", "-", v])
            continue
        trows.append([name, f"{res.mean_a:.3f} vs {res.mean_b:.3f}", res.samples, fmt(res.t, 2), fmt_p(res.p), v])
    if trows:
        lines += [f"Two-sided t-tests at {n} vehicles (paper's claim: left is faster, or with ≈ the two are "
                  "alike; the test per row as in the agreement table):", ""]
        lines += md_table(["claim", "mean speed [m/s]", "samples", "t", "p", "ours vs paper"], trows) + [""]
    return lines


def _fast_lane_section(ctx: _Context, summary_rows: list) -> list[str]:
    df = ctx.df
    if fast_lane_stats(df).empty:
        return []
    fig = ctx.figures_dir / "fast_lane_share.png"
    plot_fast_lane_share(df, fig, ctx.subtitle)
    sub = df[(df["scenario"] == "fast_lanes") & df["fast_lane_share"].notna()]
    overall = sub.groupby("group")["fast_lane_share"].agg(["mean", "std", "size"])
    lines = ["## Fast Lanes: time on a fast lane", "", f"![fast-lane share]({ctx.rel(fig)})", "",
             "**Paper:** the learned agent drives on a fast lane 39.0 % of the time; the rule-based "
             "controller rarely uses it.", ""]
    rows = [[display_label(g, df), f"{100 * r['mean']:.1f} %",
             f"{100 * (r['std'] if not math.isnan(r['std']) else 0):.1f} %",
             str(int(r["size"]))] for g, r in overall.sort_values("mean", ascending=False).iterrows()]
    lines += md_table(["agent", "share of time on a fast lane (all n)", "std over episodes", "episodes"], rows)
    lines.append("")
    ref = sub[sub["group"] == "lc2013"]
    learned = [g for g in overall.index if g not in RULE_GROUPS]
    if len(ref) < 2 or not learned:
        return lines
    trows = []
    for g in learned:
        res = compare_groups(sub[sub["group"] == g], ref, "fast_lane_share")
        v = verdict(res)
        trows.append([display_label(g, df), f"{100 * res.mean_a:.1f} % vs {100 * res.mean_b:.1f} %", res.samples,
                      fmt_p(res.p), v])
        if "+" in g:  # a masked curve: not the paper's setting, so not one of its claims
            continue
        summary_rows.append(["Fast Lanes: time on a fast lane",
                             f"{display_label(g, df)} uses the fast lanes more than rule-based (SUMO LC2013)",
                             "all", fmt_p(res.p), v])
    for g in [g for g in learned if "+" not in g]:
        x = sub[sub["group"] == g]["fast_lane_share"]
        summary_rows.append(["Fast Lanes: time on a fast lane",
                             f"the learned agent is on a fast lane {100 * PAPER_FAST_LANE_SHARE:.1f} % of the time",
                             "all", "-", f"{display_label(g, df)}: {100 * x.mean():.1f} % "
                             f"({'lower' if x.mean() < PAPER_FAST_LANE_SHARE else 'higher'} than the paper's)"])
    lines += ["Two-sided t-test of the share over all traffic levels, learned agent vs rule-based (over training "
              "runs where an agent has several, as in the agreement table):", ""]
    lines += md_table(["agent", "share vs rule-based", "samples", "p", "ours vs paper"], trows) + [""]
    return lines


def _all_agents_section(df: pd.DataFrame) -> list[str]:
    agg = (df.groupby(["scenario", "group"])
             .agg(episodes=("mean_speed", "size"), speed=("mean_speed", "mean"),
                  req=("lane_change_requests", "mean"), lc=("lane_changes", "mean"),
                  refused=("refused_lane_changes", "mean"), gate=("gate_rejections", "mean"),
                  gate_applied=("gate_applied", "all"), gate_mode=("gate_mode", "first"),
                  coll=("collisions", "sum"), steps=("steps", "mean"))
             .reset_index())
    rows = [[r.scenario, display_label(r.group, df), str(r.episodes), f"{r.speed:.2f}", f"{r.req:.1f}", f"{r.lc:.1f}",
             f"{r.refused:.1f}", (f"{r.gate:.1f} ({r.gate_mode})" if r.gate_applied else "gate not applied"),
             str(int(r.coll)), f"{r.steps:.0f}"] for r in agg.itertuples()]
    return (["## All agents: per-episode metrics (means over all traffic levels)", ""]
            + md_table(["scenario", "agent", "episodes", "mean speed [m/s]", "lane-change requests",
                        "lane changes", "refused", "safety-gate rejections (gate mode)", "collisions (total)",
                        "decisions per episode"], rows) + [""])


def _decision_quality_section(df: pd.DataFrame) -> list[str]:
    dq = decision_quality(df)
    dq = dq[~dq["group"].isin(["keep"])]
    lines = ["## Decision quality: what a planner gets from the proposals", "",
             "Pooled over all episodes of an agent: the share of its lane-change requests that were refused (in "
             "total, by SUMO's own check among those it received, and by the offline safety gate; in shadow mode "
             "the gate only counts), the time stopped (2 s decision intervals below 0.5 m/s) per episode and the "
             "part of it within 25 m of the end of the ego's lane, executed lane changes per km driven, and how "
             "often the action mask replaced the policy's argmax. "
             f"'{NOT_MEASURED}': the table was written before the column existed.", ""]
    rows = [[r.scenario, display_label(r.group, df), str(r.episodes), _num(r.requests_per_episode),
             _pct(r.refused_share, "-"), _pct(r.sumo_refused_share, "-"),
             _pct(r.gate_share, "gate not applied") + (f" ({r.gate_mode})" if not math.isnan(r.gate_share) else ""),
             _num(r.stopped_s), _num(r.stopped_at_lane_end_s) + (
                 f" (max {r.stopped_at_lane_end_max_s:.0f})" if not math.isnan(r.stopped_at_lane_end_max_s) else ""),
             _num(r.changes_per_km, 2, "-"), _num(r.mask_overrides_per_episode)]
            for r in dq.itertuples()]
    lines += md_table(["scenario", "agent", "episodes", "requests per episode", "refused", "refused by SUMO",
                       "rejected by the gate", "stopped per episode [s]", "stopped at lane ends per episode [s]",
                       "lane changes per km", "mask overrides per episode"], rows) + [""]
    return lines + _mask_comparison(df, dq)


def _significantly_slower(res) -> bool:
    return res is not None and res.mean_a < res.mean_b and not math.isnan(res.p) and res.p < SIGNIFICANCE


def _mask_comparison(df: pd.DataFrame, dq: pd.DataFrame) -> list[str]:
    """Each masked curve against the same policy without a mask: speed (paired t), refused share, stops, goals."""
    rows = []
    for r in dq[dq["action_mask"] != "none"].itertuples():
        base = r.group.partition("+")[0]
        plain = dq[(dq["scenario"] == r.scenario) & (dq["group"] == base)]
        if plain.empty:
            continue
        p = plain.iloc[0]
        sub = df[df["scenario"] == r.scenario]
        n_top = int(sub["n_vehicles"].max())
        masked, plain_eps = sub[sub["group"] == r.group], sub[sub["group"] == base]
        res = paired_test(masked, plain_eps)
        top = paired_test(masked[masked["n_vehicles"] == n_top], plain_eps[plain_eps["n_vehicles"] == n_top])
        met = lambda ok: "met" if ok else "not met"
        goals = [f"refused <= {100 * GOAL_REFUSED_SHARE:.0f} %: {met(r.refused_share <= GOAL_REFUSED_SHARE)}",
                 f"stopped at lane ends <= {GOAL_STOPPED_AT_LANE_END_S:.0f} s: "
                 + (NOT_MEASURED if math.isnan(r.stopped_at_lane_end_s)
                    else met(r.stopped_at_lane_end_s <= GOAL_STOPPED_AT_LANE_END_S)),
                 "speed not below the unmasked: " + ("met" if not _significantly_slower(res)
                                                     and not _significantly_slower(top) else "not met")]
        rows.append([r.scenario, display_label(r.group, df), f"{res.mean_a:.3f} vs {res.mean_b:.3f}",
                     res.samples, fmt_p(res.p), f"{top.mean_a:.3f} vs {top.mean_b:.3f}, p = {fmt_p(top.p)}",
                     f"{_pct(r.refused_share, '-')} vs {_pct(p.refused_share, '-')}",
                     f"{_num(r.stopped_at_lane_end_s)} vs {_num(p.stopped_at_lane_end_s)}", "; ".join(goals)])
    if not rows:
        return []
    return (["Action mask against the paper's plain argmax (same policy, same scenarios; two-sided paired t-test "
             "of the per-episode mean speed, episode against the same seed's, over all traffic levels and at the "
             "largest; the speed goal counts as met "
             f"unless the masked policy is significantly slower in either, p < {SIGNIFICANCE}):", ""]
            + md_table(["scenario", "masked policy", "mean speed [m/s] masked vs plain", "samples", "p",
                        "at the largest n: masked vs plain [m/s], paired p",
                        "refused masked vs plain", "stopped at lane ends [s] masked vs plain", "goals"], rows)
            + [""])


def _agreement_section(summary_rows: list) -> list[str]:
    if not summary_rows:
        return []
    return (["## Agreement with the paper's findings", "",
             f"Verdicts from two-sided t-tests at the largest traffic level in the tables, significance level "
             f"{SIGNIFICANCE}: for 'A > B', 'agrees'/'disagrees' need p < 0.05 and the direction of the paper's "
             "claim / the opposite, otherwise the direction of our difference is given; for 'A ≈ B' (the paper: "
             "alike), 'disagrees' needs p < 0.05 and 'agrees' a 90 % confidence interval of the difference within "
             f"±{EQUIVALENCE_MARGIN} m/s (two one-sided tests), otherwise 'not shown either way'. The unit is a "
             "training run, on the episodes every run of both groups has: two groups with several runs are "
             "compared by Welch's t-test of the runs' means; several runs against a rule-based agent by a "
             "one-sample t-test of the runs' means against its mean on the same seeds; several runs against a "
             "single training run by Crawford and Howell's single-case t-test; two single runs by Welch's "
             "t-test over their episodes (which then says nothing about the variance between training runs). "
             "Read them with the training budgets: our networks are trained far less than the paper's where "
             "the budget table says so.", ""]
            + md_table(["comparison", "paper's claim", "n", "p", "ours"], summary_rows) + [""])


def _missing_section(missing: list) -> list[str]:
    if not missing:
        return []
    lines = ["## Not evaluated", "",
             "These comparisons of the paper need trained networks we have not evaluated "
             "(train them with `scene-decider experiment`, then evaluate and report):", ""]
    for comp, absent in missing:
        lines.append(f"- {comp.title}: missing {', '.join(display_label(g) for g in absent)}")
    return lines + [""]


def build_report(inputs: ReportInputs, out_md: Path, figures_dir: Path, command: str,
                 sections: Sequence[tuple[str, str]] = (), title: str = "Results", intro: str = "") -> str:
    """Write figures and the Markdown page; returns the page text.

    ``sections``: (source path, Markdown text) of pages generated by other commands (e.g. the learning
    curves' table), each placed verbatim before "Not evaluated" under a line naming its source.
    ``title``: the page's heading; ``intro``: Markdown placed verbatim after the "Generated by" line
    (what the page holds and where its companion pages are).
    """
    df = inputs.table
    figures_dir.mkdir(parents=True, exist_ok=True)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    reduced = any(not m.get("protocol", {}).get("is_full", False) for _, m, _ in inputs.sources)
    ctx = _Context(df, figures_dir, out_md, "reduced protocol" if reduced else "",
                   {s: int(part["n_vehicles"].max()) for s, part in df.groupby("scenario")})
    body = _budget_section(inputs)
    for scen in sorted(ctx.n_top):
        body += _overview_section(ctx, scen)
    summary_rows, missing = [], []
    for comp in COMPARISONS:
        section = _comparison_section(ctx, comp, summary_rows) if comp.scenario in ctx.n_top else None
        if section is None:
            drawn = set(df.loc[df["scenario"] == comp.scenario, "group"])
            missing.append((comp, [g for g in comp.groups if g not in drawn]))
        else:
            body += section
    body += _fast_lane_section(ctx, summary_rows) + _all_agents_section(df) + _decision_quality_section(df)
    for source, md in sections:
        body += [f"<!-- included from {source} by --section -->", md.rstrip("\n"), ""]
    text = "\n".join(_header(inputs, command, sections, title, intro) + _agreement_section(summary_rows) + body
                     + _missing_section(missing))
    out_md.write_text(text)
    return text
