"""The newly shipped policy against the one it replaced, on the committed full-protocol tables.

    .venv/bin/python docs/results/shipped/compare_with_replaced.py --rev 9b26118 --scenario highway \
        --group graph_q_all_close

Reads the group's rows of docs/results/<scenario>/results.csv (plain argmax) and
docs/results/masked/<scenario>/results.csv (the action mask) at git revision --rev (the tables of
the replaced policy) and in the working tree (the new one): the same fixed-seed episodes for both,
so the comparison is episode for episode. Prints mean speed over all n and at the largest n with
Welch's t-test, and the refused share of requests; and the new policy with the mask (the decider's
default) against the replaced one's plain argmax.
"""
from __future__ import annotations

import argparse
import io
import subprocess
from pathlib import Path

import pandas as pd
from scipy.stats import ttest_ind

REPO = Path(__file__).resolve().parents[3]


def table(rev: str | None, path: str) -> pd.DataFrame:
    if rev is None:
        return pd.read_csv(REPO / path)
    text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{path}"], check=True, capture_output=True,
                          text=True).stdout
    return pd.read_csv(io.StringIO(text))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rev", required=True, help="git revision whose tables hold the replaced policy's rows")
    p.add_argument("--scenario", required=True, choices=("fast_lanes", "highway"))
    p.add_argument("--group", required=True, help="the policy's group in the tables, e.g. graph_q_all_close")
    a = p.parse_args()
    print(f"{a.scenario}, group {a.group}: working tree (new) vs {a.rev} (replaced), full-protocol tables")
    paths = {"plain argmax": f"docs/results/{a.scenario}/results.csv",
             "action mask": f"docs/results/masked/{a.scenario}/results.csv"}
    rows = {}  # (setting, revision) -> the group's rows, each table read once
    for setting, path in paths.items():
        for rev in (None, a.rev):
            t = table(rev, path)
            rows[(setting, rev)] = t[t.group == a.group]
    for setting, path in paths.items():
        new, old = rows[(setting, None)], rows[(setting, a.rev)]
        if new.empty or old.empty:
            print(f"{setting}: no rows of {a.group} in {path} at one of the revisions")
            continue
        top = int(new.n_vehicles.max())
        for label, n in (("all n", None), (f"n = {top}", top)):
            x, y = (d.mean_speed if n is None else d[d.n_vehicles == n].mean_speed for d in (new, old))
            test = ttest_ind(x, y, equal_var=False)
            print(f"  {setting}, {label}: new {x.mean():.3f} vs replaced {y.mean():.3f} m/s "
                  f"({len(x)} vs {len(y)} episodes), Welch p = {test.pvalue:.2g}")
        share = lambda d: d.refused_lane_changes.sum() / max(1, d.lane_change_requests.sum())  # noqa: E731
        print(f"  {setting}: refused share new {share(new):.1%} vs replaced {share(old):.1%}")
    # the deployed setting of the new policy against the paper setting of the replaced one (issue #13's
    # "mean speed not below today's")
    x, y = rows[("action mask", None)].mean_speed, rows[("plain argmax", a.rev)].mean_speed
    if len(x) and len(y):
        print(f"  new with the action mask vs replaced plain argmax, all n: {x.mean():.3f} vs {y.mean():.3f} m/s, "
              f"Welch p = {ttest_ind(x, y, equal_var=False).pvalue:.2g}")


if __name__ == "__main__":
    main()
