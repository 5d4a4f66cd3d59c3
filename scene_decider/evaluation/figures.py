"""PNG figures of the report (matplotlib, Agg backend): mean speed vs traffic, fast-lane share."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from scene_decider.evaluation.groups import display_label
from scene_decider.evaluation.paper_claims import PAPER_FAST_LANE_SHARE, Comparison
from scene_decider.evaluation.stats import curve_stats, fast_lane_stats


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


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
                        label=f"{display_label(group, df)} ({band})")
        ax.fill_between(st["n_vehicles"], st["mean"] - st["std"], st["mean"] + st["std"],
                        color=line.get_color(), alpha=0.12 if ref else 0.22, lw=0)
        drawn.append(group)
    ax.set_xlabel("number of vehicles")
    ax.set_ylabel("mean speed of the agent [m/s]")
    ax.grid(alpha=0.3)
    return drawn


def plot_comparison(df: pd.DataFrame, comp: Comparison, path: Path, subtitle: str = "") -> list[str]:
    """Mean speed vs n for the comparison's groups (+ references); returns the groups drawn."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    drawn = _plot_curves(ax, df, comp.scenario, comp.groups, comp.references)
    ax.set_title(comp.title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    if drawn:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return drawn


def plot_fast_lane_share(df: pd.DataFrame, path: Path, subtitle: str = "") -> bool:
    """Time on a fast lane vs n per group (Fast Lanes) with the paper's 39 %; False if there is nothing to draw."""
    st = fast_lane_stats(df)
    if st.empty:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for group, part in st.groupby("group"):
        ax.plot(part["n_vehicles"], 100 * part["share"], marker="o", ms=3, label=display_label(group, df))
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
