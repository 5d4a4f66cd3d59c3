"""Statistics of results tables: curves over traffic levels, Welch's t-test, fast-lane share, decision quality.

Pure functions of a results table (:mod:`.results`); the report (:mod:`.page`) formats them. A
*curve* is one group of the table (``group`` column); the report gives each action mask of a group
its own curve (:func:`scene_decider.evaluation.groups.curve_key`).

Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``) compares per-run means where both
groups have >= 2 training runs, else per-episode values. It cannot be computed with fewer than two
samples on a side (``reason`` "too few samples"), nor when neither side varies (``reason`` "no
variance"): then equal means give no p-value and different means give p = 0 with an infinite t (the
limit of the test), said so in ``reason``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

#: significance level of the report's verdicts
SIGNIFICANCE = 0.05
TOO_FEW = "too few samples"
NO_VARIANCE = "no variance in either group"


@dataclass(frozen=True)
class WelchResult:
    """Welch's t-test of a metric between two groups (at one traffic level, or over all: n_vehicles 0)."""

    n_vehicles: int
    mean_a: float
    mean_b: float
    size_a: int
    size_b: int
    t: float
    p: float
    unit: str  # "training runs" or "episodes"
    reason: str = ""  # why p is NaN or degenerate: TOO_FEW, NO_VARIANCE, "" for a regular test


def welch(xa: np.ndarray, xb: np.ndarray) -> tuple[float, float, str]:
    """(t, p, reason) of Welch's t-test between two samples; see the module docstring for degenerate cases."""
    from scipy import stats

    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    if len(xa) < 2 or len(xb) < 2:
        return math.nan, math.nan, TOO_FEW
    if np.ptp(xa) == 0 and np.ptp(xb) == 0:
        if xa[0] == xb[0]:
            return math.nan, math.nan, NO_VARIANCE
        return math.copysign(math.inf, xa[0] - xb[0]), 0.0, NO_VARIANCE
    res = stats.ttest_ind(xa, xb, equal_var=False)
    return float(res.statistic), float(res.pvalue), ""


def run_means(df: pd.DataFrame) -> pd.DataFrame:
    """Mean speed per (group, training run, scenario, n): the mean over the scenarios of one run."""
    return (df.groupby(["scenario", "group", "training_run", "n_vehicles"], as_index=False)
              .agg(mean_speed=("mean_speed", "mean"), episodes=("mean_speed", "size")))


def curve_stats(df: pd.DataFrame, scenario: str, group: str) -> pd.DataFrame:
    """Per n: mean speed over training runs (or episodes), its std, and which of the two the std is over."""
    sub = df[(df["scenario"] == scenario) & (df["group"] == group)]
    if sub.empty:
        return pd.DataFrame(columns=["n_vehicles", "mean", "std", "runs", "episodes", "std_over"])
    runs = run_means(sub)
    out = []
    for n, part in runs.groupby("n_vehicles"):
        eps = sub[sub["n_vehicles"] == n]["mean_speed"].to_numpy()
        if len(part) >= 2:
            mean, std, over = part["mean_speed"].mean(), part["mean_speed"].std(ddof=1), "training runs"
        else:
            mean, std, over = eps.mean(), (eps.std(ddof=1) if len(eps) > 1 else 0.0), "scenarios"
        out.append({"n_vehicles": int(n), "mean": float(mean), "std": float(std), "runs": len(part),
                    "episodes": len(eps), "std_over": over})
    return pd.DataFrame(out)


def welch_test(df: pd.DataFrame, scenario: str, group_a: str, group_b: str, n_vehicles: int) -> WelchResult | None:
    """Welch's t-test of mean speed, group_a vs group_b at n_vehicles, or None if either has no data there."""
    sub = df[(df["scenario"] == scenario) & (df["n_vehicles"] == n_vehicles)]
    a, b = sub[sub["group"] == group_a], sub[sub["group"] == group_b]
    if a.empty or b.empty:
        return None
    ra, rb = run_means(a), run_means(b)
    if len(ra) >= 2 and len(rb) >= 2:
        xa, xb, unit = ra["mean_speed"].to_numpy(), rb["mean_speed"].to_numpy(), "training runs"
    else:
        xa, xb, unit = a["mean_speed"].to_numpy(), b["mean_speed"].to_numpy(), "episodes"
    t, p, reason = welch(xa, xb)
    return WelchResult(int(n_vehicles), float(xa.mean()), float(xb.mean()), len(xa), len(xb), t, p, unit, reason)


def welch_of_values(xa, xb, n_vehicles: int = 0, unit: str = "episodes") -> WelchResult:
    """Welch's t-test of two samples of any metric (e.g. fast-lane shares over all traffic levels)."""
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    t, p, reason = welch(xa, xb)
    return WelchResult(n_vehicles, float(xa.mean()) if len(xa) else math.nan,
                       float(xb.mean()) if len(xb) else math.nan, len(xa), len(xb), t, p, unit, reason)


def fast_lane_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Per group on Fast Lanes: mean and std of the per-episode fast-lane share, per n and overall."""
    sub = df[(df["scenario"] == "fast_lanes") & df["fast_lane_share"].notna()]
    return (sub.groupby(["group", "n_vehicles"], as_index=False)
               .agg(share=("fast_lane_share", "mean"), std=("fast_lane_share", "std"),
                    episodes=("fast_lane_share", "size")))


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0 else math.nan


def _mean_if_measured(col: pd.Series) -> float:
    """Mean of a column, NaN ("not measured") if any episode lacks it (an older table)."""
    return math.nan if col.isna().any() else float(col.mean())


def decision_quality(df: pd.DataFrame) -> pd.DataFrame:
    """Per (scenario, group): the decision-quality figures, pooled over every episode of the group.

    refused_share: refused / requested lane changes; sumo_refused_share: SUMO's refusals / requests
    the environment received; gate_share: gate rejections / requests (NaN where no gate ran);
    stopped_s, stopped_at_lane_end_s (mean, and max over episodes) [s per episode];
    changes_per_km: executed lane changes / km driven (mean_speed x duration_s);
    mask_overrides: per episode. NaN where the table did not measure a figure.
    """
    rows = []
    for (scenario, group), part in df.groupby(["scenario", "group"], sort=True):
        requests = float(part["lane_change_requests"].sum())
        sent = requests - float(part["gate_rejections"].where(part["gate_mode"] == "enforce", 0).sum())
        km = float((part["mean_speed"] * part["duration_s"]).sum()) / 1000.0
        gate_ran = bool(part["gate_applied"].all())
        rows.append({
            "scenario": scenario, "group": group, "episodes": len(part),
            "action_mask": str(part["action_mask"].iloc[0]),
            "gate_mode": str(part["gate_mode"].iloc[0]) if gate_ran else "not applied",
            "requests_per_episode": requests / len(part),
            "refused_share": _ratio(float(part["refused_lane_changes"].sum()), requests),
            "sumo_refused_share": _ratio(float(part["sumo_refusals"].sum()), sent),
            "gate_share": _ratio(float(part["gate_rejections"].sum()), requests) if gate_ran else math.nan,
            "stopped_s": _mean_if_measured(part["stopped_s"]),
            "stopped_at_lane_end_s": _mean_if_measured(part["stopped_at_lane_end_s"]),
            "stopped_at_lane_end_max_s": (math.nan if part["stopped_at_lane_end_s"].isna().any()
                                          else float(part["stopped_at_lane_end_s"].max())),
            "changes_per_km": _ratio(float(part["lane_changes"].sum()), km),
            "mask_overrides_per_episode": float(part["mask_overrides"].mean()),
        })
    return pd.DataFrame(rows)
