"""The newly shipped policy against the one it replaced, on the committed full-protocol tables.

    .venv/bin/python docs/results/shipped/compare_with_replaced.py --rev 9b26118 --scenario highway \
        --group graph_q_all_close

Reads the group's rows of docs/results/<scenario>/results.csv (plain argmax) and
docs/results/masked/<scenario>/results.csv (one set of rows per action mask, e.g. `gate` and
`gate+lane_end`) at git revision --rev (the tables of the replaced policy) and in the working tree
(the new one). Both ran the same fixed-seed episodes, so every comparison is **paired by episode**
(same n, scenario index and seed; a paired t-test over the episode differences), separately for
each action mask (a table holding two masks is never pooled). Prints mean speed over all n and at
the largest n, the refused share of requests, and the new policy with the decider's default mask
against the replaced one's plain argmax (there also Welch's unpaired test, which issue #13 names).
"""
from __future__ import annotations

import argparse
import io
import subprocess
from pathlib import Path

import pandas as pd
from scipy.stats import ttest_ind, ttest_rel

REPO = Path(__file__).resolve().parents[3]
EPISODE = ["n_vehicles", "scenario_index", "seed"]
DEFAULT_MASK = "gate+lane_end"  # the decider's default action_mask


def table(rev: str | None, path: str) -> pd.DataFrame:
    if rev is None:
        return pd.read_csv(REPO / path)
    text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{path}"], check=True, capture_output=True,
                          text=True).stdout
    return pd.read_csv(io.StringIO(text))


def settings(rev: str | None, scenario: str, group: str) -> dict[str, pd.DataFrame]:
    """Setting label ('plain argmax', 'mask gate', ...) -> the group's rows, one row per episode."""
    out = {}
    plain = table(rev, f"docs/results/{scenario}/results.csv")
    out["plain argmax"] = plain[plain.group == group]
    masked = table(rev, f"docs/results/masked/{scenario}/results.csv")
    for mask, rows in masked[masked.group == group].groupby("action_mask"):
        out[f"mask {mask}"] = rows
    for label, rows in out.items():
        if rows.duplicated(EPISODE).any():
            raise SystemExit(f"{label} at {rev or 'working tree'}: an episode appears twice; cannot pair")
    return out


def paired(new: pd.DataFrame, old: pd.DataFrame, label: str) -> str:
    both = new.merge(old, on=EPISODE, suffixes=("_new", "_old"))
    x, y = both.mean_speed_new, both.mean_speed_old
    test = ttest_rel(x, y)
    return (f"{label}: new {x.mean():.3f} vs replaced {y.mean():.3f} m/s ({len(both)} paired episodes), "
            f"paired t-test p = {test.pvalue:.2g}")


def refused_share(d: pd.DataFrame) -> float:
    return d.refused_lane_changes.sum() / max(1, d.lane_change_requests.sum())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rev", required=True, help="git revision whose tables hold the replaced policy's rows")
    p.add_argument("--scenario", required=True, choices=("fast_lanes", "highway"))
    p.add_argument("--group", required=True, help="the policy's group in the tables, e.g. graph_q_all_close")
    a = p.parse_args()
    print(f"{a.scenario}, group {a.group}: working tree (new) vs {a.rev} (replaced), full-protocol tables")
    new_s, old_s = settings(None, a.scenario, a.group), settings(a.rev, a.scenario, a.group)
    for label in sorted(set(new_s) | set(old_s), key=lambda s: (s != "plain argmax", s)):
        new, old = new_s.get(label), old_s.get(label)
        if new is None or old is None or new.empty or old.empty:
            print(f"  {label}: no rows of {a.group} at one of the revisions")
            continue
        top = int(new.n_vehicles.max())
        print("  " + paired(new, old, f"{label}, all n"))
        print("  " + paired(new[new.n_vehicles == top], old[old.n_vehicles == top], f"{label}, n = {top}"))
        print(f"  {label}: refused share new {refused_share(new):.1%} vs replaced {refused_share(old):.1%}")
    # the deployed setting of the new policy against the paper setting of the replaced one (issue #13's
    # "mean speed not below today's"); Highway's masked table has only the `gate` mask
    deployed = next((s for s in (f"mask {DEFAULT_MASK}", "mask gate") if s in new_s), None)
    if deployed and "plain argmax" in old_s:
        new, old = new_s[deployed], old_s["plain argmax"]
        welch = ttest_ind(new.mean_speed, old.mean_speed, equal_var=False).pvalue  # the test issue #13 names
        print("  " + paired(new, old, f"new with {deployed} vs replaced plain argmax, all n")
              + f" (Welch's unpaired test: p = {welch:.2g})")


if __name__ == "__main__":
    main()
