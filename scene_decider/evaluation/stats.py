"""Statistics of results tables: curves over traffic levels, Welch's t-test, fast-lane share, decision quality.

Pure functions of a results table (:mod:`.results`); the report (:mod:`.page`) formats them. A
*curve* is one group of the table (``group`` column); the report gives each action mask of a group
its own curve (:func:`scene_decider.evaluation.groups.curve_key`).

Tests between two groups (:func:`compare_groups`; every p-value is two-sided, the verdicts add the
direction of the means):

- both groups have >= 2 training runs: Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``)
  of the per-run means (the unit is a training run);
- one group has >= 2 training runs and the other exactly one (a single learned run, or a rule-based
  agent), each run evaluated on the other's scenario seeds: a one-sample t-test
  (``scipy.stats.ttest_1samp``) of the runs' means against the single group's mean on those seeds
  (the unit is still a training run; pooling the runs' episodes would count one run's 20 scenarios
  as 20 independent samples of the architecture and overstate the evidence by orders of magnitude);
- otherwise (one run on each side, or different seeds) Welch's t-test of the per-episode values.

:func:`paired_test` compares two single-run groups on the same seeds episode by episode
(``scipy.stats.ttest_rel``; the action mask against the same policy's plain argmax).

A test cannot be computed with fewer than two samples (``reason`` "too few samples"), nor when no
side varies (``reason`` "no variance"): then equal means give no p-value and different means give
p = 0 with an infinite t (the limit of the test), said so in ``reason``.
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
class TestResult:
    """A two-sided t-test of a metric between two groups (at one traffic level, or over all: n_vehicles 0)."""

    n_vehicles: int
    mean_a: float
    mean_b: float
    size_a: int
    size_b: int
    t: float
    p: float
    unit: str  # "training runs", "episodes", "training runs vs one" or "episode pairs"
    reason: str = ""  # why p is NaN or degenerate: TOO_FEW, NO_VARIANCE, "" for a regular test

    @property
    def samples(self) -> str:
        """The samples behind the test, for a table cell: '10 vs 10 training runs (Welch)'."""
        if self.unit == "episode pairs":
            return f"{self.size_a} episode pairs on the same seeds (paired t)"
        if self.unit == "training runs vs one":
            return (f"{self.size_a} vs {self.size_b} runs (one-sample t of the runs' means against the single "
                    "run's mean on the same seeds)")
        return f"{self.size_a} vs {self.size_b} {self.unit} (Welch)"


def _degenerate(xa: np.ndarray, xb: np.ndarray) -> tuple[float, float, str] | None:
    """(t, p, reason) where no regular test exists: too few samples, or no variance on any side."""
    if len(xa) < 2 or len(xb) < 1:
        return math.nan, math.nan, TOO_FEW
    if np.ptp(xa) == 0 and np.ptp(xb) == 0:
        if xa[0] == xb[0]:
            return math.nan, math.nan, NO_VARIANCE
        return math.copysign(math.inf, xa[0] - xb[0]), 0.0, NO_VARIANCE
    return None


def welch(xa: np.ndarray, xb: np.ndarray) -> tuple[float, float, str]:
    """(t, p, reason) of Welch's two-sided t-test between two samples (degenerate cases: module docstring)."""
    from scipy import stats

    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    if len(xb) < 2:
        return math.nan, math.nan, TOO_FEW
    bad = _degenerate(xa, xb)
    if bad:
        return bad
    res = stats.ttest_ind(xa, xb, equal_var=False)
    return float(res.statistic), float(res.pvalue), ""


def one_sample(x: np.ndarray, mean: float) -> tuple[float, float, str]:
    """(t, p, reason) of the two-sided one-sample t-test of ``x`` against a fixed ``mean``."""
    from scipy import stats

    x = np.asarray(x, float)
    bad = _degenerate(x, np.array([mean], float))
    if bad:
        return bad
    res = stats.ttest_1samp(x, mean)
    return float(res.statistic), float(res.pvalue), ""


def run_means(df: pd.DataFrame) -> pd.DataFrame:
    """Mean speed per (group, training run, scenario, n): the mean over the scenarios of one run."""
    return (df.groupby(["scenario", "group", "training_run", "n_vehicles"], as_index=False)
              .agg(mean_speed=("mean_speed", "mean"), episodes=("mean_speed", "size")))


def _seeds_covered(runs: pd.DataFrame, reference: pd.DataFrame) -> bool:
    """True if every training run in ``runs`` was evaluated on exactly the reference's (n, seed) episodes."""
    want = set(zip(reference["n_vehicles"], reference["seed"]))
    return len(want) == len(reference) and all(
        len(part) == len(want) and set(zip(part["n_vehicles"], part["seed"])) == want
        for _, part in runs.groupby("training_run"))


def compare_groups(a: pd.DataFrame, b: pd.DataFrame, metric: str = "mean_speed", n_vehicles: int = 0) -> TestResult:
    """The two-sided test of ``metric`` between the episodes ``a`` and ``b`` (module docstring: which test)."""
    a, b = a[a[metric].notna()], b[b[metric].notna()]
    ra, rb = a.groupby("training_run")[metric].mean(), b.groupby("training_run")[metric].mean()
    if len(ra) >= 2 and len(rb) >= 2:
        xa, xb = ra.to_numpy(float), rb.to_numpy(float)
        t, p, reason = welch(xa, xb)
        return TestResult(int(n_vehicles), float(xa.mean()), float(xb.mean()), len(xa), len(xb), t, p,
                          "training runs", reason)
    if len(ra) >= 2 and len(rb) == 1 and _seeds_covered(a, b):
        t, p, reason = one_sample(ra.to_numpy(float), float(b[metric].mean()))
        return TestResult(int(n_vehicles), float(ra.mean()), float(b[metric].mean()), len(ra), 1, t, p,
                          "training runs vs one", reason)
    if len(rb) >= 2 and len(ra) == 1 and _seeds_covered(b, a):
        t, p, reason = one_sample(rb.to_numpy(float), float(a[metric].mean()))
        return TestResult(int(n_vehicles), float(a[metric].mean()), float(rb.mean()), 1, len(rb), -t, p,
                          "training runs vs one", reason)
    xa, xb = a[metric].to_numpy(float), b[metric].to_numpy(float)
    t, p, reason = welch(xa, xb)
    return TestResult(int(n_vehicles), float(xa.mean()) if len(xa) else math.nan,
                      float(xb.mean()) if len(xb) else math.nan, len(xa), len(xb), t, p, "episodes", reason)


def paired_test(a: pd.DataFrame, b: pd.DataFrame, metric: str = "mean_speed") -> TestResult:
    """Two-sided paired t-test of ``metric`` over the episodes of ``a`` and ``b`` on the same (n, seed).

    Falls back to :func:`compare_groups` unless both are one training run on exactly the same seeds.
    """
    from scipy import stats

    if a["training_run"].nunique() != 1 or b["training_run"].nunique() != 1 or not _seeds_covered(a, b):
        return compare_groups(a, b, metric)
    key = ["n_vehicles", "seed"]
    m = a[key + [metric]].merge(b[key + [metric]], on=key, suffixes=("_a", "_b")).dropna()
    xa, xb = m[f"{metric}_a"].to_numpy(float), m[f"{metric}_b"].to_numpy(float)
    d = xa - xb
    if len(d) < 2:
        t, p, reason = math.nan, math.nan, TOO_FEW
    elif np.ptp(d) == 0:
        t, p, reason = (math.nan, math.nan, NO_VARIANCE) if d[0] == 0 else (math.copysign(math.inf, d[0]), 0.0,
                                                                             NO_VARIANCE)
    else:
        res = stats.ttest_rel(xa, xb)
        t, p, reason = float(res.statistic), float(res.pvalue), ""
    return TestResult(0, float(xa.mean()) if len(xa) else math.nan, float(xb.mean()) if len(xb) else math.nan,
                      len(d), len(d), t, p, "episode pairs", reason)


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


def claim_test(df: pd.DataFrame, scenario: str, group_a: str, group_b: str, n_vehicles: int) -> TestResult | None:
    """The test of mean speed, group_a vs group_b at n_vehicles (:func:`compare_groups`); None if either has no data."""
    sub = df[(df["scenario"] == scenario) & (df["n_vehicles"] == n_vehicles)]
    a, b = sub[sub["group"] == group_a], sub[sub["group"] == group_b]
    if a.empty or b.empty:
        return None
    return compare_groups(a, b, "mean_speed", n_vehicles)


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
