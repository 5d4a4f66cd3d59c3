"""Statistics of results tables: curves over traffic levels, Welch's t-test, fast-lane share, decision quality.

Pure functions of a results table (:mod:`.results`); the report (:mod:`.page`) formats them. A
*curve* is one group of the table (``group`` column); the report gives each action mask of a group
its own curve (:func:`scene_decider.evaluation.groups.curve_key`).

Tests between two groups (:func:`compare_groups`; every p-value is two-sided, the verdicts add the
direction of the means). The unit is a training run; only episodes every run of both groups has
(the same (n, seed) pairs, the metric measured) are used, so a run's missing or unmeasured episode
never changes the unit:

- both groups have >= 2 training runs: Welch's t-test of the per-run means;
- one group has >= 2 runs, the other is a rule-based agent (or anything not trained): a one-sample
  t-test of the runs' means against the agent's mean on the same seeds (conditional on the seeds; pooling
  the runs' episodes would count one run's 20 scenarios as 20 independent samples of the architecture);
- one group has >= 2 runs, the other a single *training run*: Crawford & Howell's test of a single case
  against a sample, t = (mean_runs - single) / (s * sqrt(1 + 1/k)) with k - 1 degrees of freedom (the
  single run is itself one draw of its architecture; a one-sample test would ignore its variance);
- both are single runs (or rule-based): Welch's t-test of the per-episode values, which then says
  nothing about the variance between training runs.

:func:`paired_test` compares two single-run groups on the same seeds episode by episode (the action
mask against the same policy's plain argmax). :meth:`TestResult.ci` gives the confidence interval of
the difference of means, for the equivalence verdicts of :mod:`.paper_claims`.

A test cannot be computed with too few samples (``reason`` "too few samples"), nor when nothing
varies (``reason`` "no variance"): then equal means give no p-value and different means give p = 0 with
an infinite t (the limit of the test), said so in ``reason``.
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
    unit: str  # a key of UNITS
    reason: str = ""  # why p is NaN or degenerate: TOO_FEW, NO_VARIANCE, "" for a regular test
    se: float = math.nan  # standard error of mean_a - mean_b
    dof: float = math.nan  # degrees of freedom of t
    dropped: int = 0  # episodes left out because not every run of both groups has them

    def ci(self, level: float = 0.95) -> tuple[float, float]:
        """The two-sided confidence interval of mean_a - mean_b at ``level`` (NaNs without a regular test)."""
        from scipy import stats

        if self.reason or not (self.se > 0 and self.dof > 0):
            return math.nan, math.nan
        half = float(stats.t.ppf(0.5 + level / 2, self.dof)) * self.se
        d = self.mean_a - self.mean_b
        return d - half, d + half

    @property
    def samples(self) -> str:
        """The samples behind the test, for a table cell: '10 vs 10 training runs (Welch)'."""
        text = UNITS[self.unit].format(a=self.size_a, b=self.size_b)
        return text + (f"; {self.dropped} episode(s) not shared by every run left out" if self.dropped else "")


#: TestResult.unit -> how its samples read in a table
UNITS = {
    "training runs": "{a} vs {b} training runs (Welch)",
    "training runs vs reference": "{a} vs {b} runs: the runs' means against the rule-based agent's mean on the "
                                  "same seeds (one-sample t)",
    "training runs vs one run": "{a} vs {b} training runs (Crawford-Howell t of a single run against the others)",
    "episodes": "{a} vs {b} episodes (Welch)",
    "episode pairs": "{a} episode pairs on the same seeds (paired t)",
}


def _t_test(diff: float, se: float, dof: float) -> tuple[float, float, str]:
    """(t, p, reason) of a two-sided t-test of ``diff`` with standard error ``se`` and ``dof`` degrees of freedom."""
    from scipy import stats

    if not dof > 0:
        return math.nan, math.nan, TOO_FEW
    if se == 0:
        if diff == 0:
            return math.nan, math.nan, NO_VARIANCE
        return math.copysign(math.inf, diff), 0.0, NO_VARIANCE
    t = diff / se
    return float(t), float(2 * stats.t.sf(abs(t), dof)), ""


def welch(xa, xb) -> tuple[float, float, str, float, float]:
    """(t, p, reason, se, dof) of Welch's two-sided t-test between two samples (each needs >= 2 values)."""
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    if len(xa) < 2 or len(xb) < 2:
        return math.nan, math.nan, TOO_FEW, math.nan, math.nan
    va, vb = xa.var(ddof=1) / len(xa), xb.var(ddof=1) / len(xb)
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (len(xa) - 1) + vb ** 2 / (len(xb) - 1)) if se > 0 else math.inf
    return (*_t_test(float(xa.mean() - xb.mean()), se, dof), se, dof)


def one_sample(x, mean: float) -> tuple[float, float, str, float, float]:
    """(t, p, reason, se, dof) of the two-sided one-sample t-test of ``x`` against a fixed ``mean``."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return math.nan, math.nan, TOO_FEW, math.nan, math.nan
    se = float(x.std(ddof=1)) / math.sqrt(len(x))
    return (*_t_test(float(x.mean() - mean), se, len(x) - 1), se, len(x) - 1)


def single_case(x, y: float) -> tuple[float, float, str, float, float]:
    """(t, p, reason, se, dof) of Crawford & Howell's test of ``x``'s mean against one observation ``y``:
    se = s * sqrt(1 + 1/k), k - 1 degrees of freedom (Student's pooled t-test with a sample of one)."""
    x = np.asarray(x, float)
    if len(x) < 2:
        return math.nan, math.nan, TOO_FEW, math.nan, math.nan
    se = float(x.std(ddof=1)) * math.sqrt(1 + 1 / len(x))
    return (*_t_test(float(x.mean() - y), se, len(x) - 1), se, len(x) - 1)


def run_means(df: pd.DataFrame) -> pd.DataFrame:
    """Mean speed per (group, training run, scenario, n): the mean over the scenarios of one run."""
    return (df.groupby(["scenario", "group", "training_run", "n_vehicles"], as_index=False)
              .agg(mean_speed=("mean_speed", "mean"), episodes=("mean_speed", "size")))


def _learned(df: pd.DataFrame) -> bool:
    """True if the episodes are a trained policy's (not a rule-based agent's)."""
    if "agent_kind" in df.columns:
        return bool((df["agent_kind"] == "policy").any())
    return bool((df["training_run"] != "-").any())


def _shared_episodes(a: pd.DataFrame, b: pd.DataFrame, metric: str) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """``a`` and ``b`` restricted to the (n, seed) episodes that every training run of both has, with the
    metric measured; and how many episodes that left out."""
    a, b = a[a[metric].notna()], b[b[metric].notna()]
    keys = None
    for df in (a, b):
        for _, part in df.groupby("training_run"):
            mine = set(zip(part["n_vehicles"], part["seed"]))
            keys = mine if keys is None else keys & mine
    keys = keys or set()

    def keep(df):
        return df[[k in keys for k in zip(df["n_vehicles"], df["seed"])]]

    ka, kb = keep(a), keep(b)
    return ka, kb, len(a) + len(b) - len(ka) - len(kb)


def compare_groups(a: pd.DataFrame, b: pd.DataFrame, metric: str = "mean_speed", n_vehicles: int = 0) -> TestResult:
    """The two-sided test of ``metric`` between the episodes ``a`` and ``b`` (module docstring: which test)."""
    a, b, dropped = _shared_episodes(a, b, metric)
    ra, rb = a.groupby("training_run")[metric].mean(), b.groupby("training_run")[metric].mean()
    n = int(n_vehicles)
    if len(ra) >= 2 and len(rb) >= 2:
        res, unit, ma, mb = welch(ra, rb), "training runs", float(ra.mean()), float(rb.mean())
    elif len(ra) >= 2 and len(rb) == 1 or len(rb) >= 2 and len(ra) == 1:
        many, one, flip = (ra, b, 1.0) if len(ra) >= 2 else (rb, a, -1.0)
        learned = _learned(one)
        t, p, reason, se, dof = (single_case if learned else one_sample)(many.to_numpy(float), float(one[metric].mean()))
        res = (flip * t, p, reason, se, dof)
        unit = "training runs vs one run" if learned else "training runs vs reference"
        ma, mb = (float(ra.mean()), float(b[metric].mean())) if flip > 0 else (float(a[metric].mean()), float(rb.mean()))
    else:
        xa, xb = a[metric].to_numpy(float), b[metric].to_numpy(float)
        res, unit = welch(xa, xb), "episodes"
        ma, mb = (float(xa.mean()) if len(xa) else math.nan), (float(xb.mean()) if len(xb) else math.nan)
        ra, rb = xa, xb
    t, p, reason, se, dof = res
    return TestResult(n, ma, mb, len(ra), len(rb), t, p, unit, reason, se, dof, dropped)


def paired_test(a: pd.DataFrame, b: pd.DataFrame, metric: str = "mean_speed") -> TestResult:
    """Two-sided paired t-test of ``metric`` over the episodes of ``a`` and ``b`` on the same (n, seed).

    :func:`compare_groups` unless both are one training run each; episodes only one side has are left out.
    """
    if a["training_run"].nunique() != 1 or b["training_run"].nunique() != 1:
        return compare_groups(a, b, metric)
    a, b, dropped = _shared_episodes(a, b, metric)
    key = ["n_vehicles", "seed"]
    m = a[key + [metric]].merge(b[key + [metric]], on=key, suffixes=("_a", "_b"))
    xa, xb = m[f"{metric}_a"].to_numpy(float), m[f"{metric}_b"].to_numpy(float)
    d = xa - xb
    if len(d) < 2:
        t, p, reason, se, dof = math.nan, math.nan, TOO_FEW, math.nan, math.nan
    else:
        se, dof = float(d.std(ddof=1)) / math.sqrt(len(d)), len(d) - 1
        t, p, reason = _t_test(float(d.mean()), se, dof)
    return TestResult(0, float(xa.mean()) if len(xa) else math.nan, float(xb.mean()) if len(xb) else math.nan,
                      len(d), len(d), t, p, "episode pairs", reason, se, dof, dropped)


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
