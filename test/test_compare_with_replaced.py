"""docs/results/shipped/compare_with_replaced.py: per-mask rows, paired by episode.

An outside review (2026-12-15) found that the script pooled the `gate` and `gate+lane_end` rows of a
masked table (520 "episodes" of one policy) and compared paired episodes with Welch's test. The
oracle here is scipy's paired t-test on hand-made rows.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import ttest_rel

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare_with_replaced",
                                               REPO / "docs/results/shipped/compare_with_replaced.py")
cwr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cwr)


def _rows(speeds, mask, group="g", n=30):
    return pd.DataFrame({"group": group, "action_mask": mask, "n_vehicles": n,
                         "scenario_index": range(len(speeds)), "seed": [900000 + 100 * n + k for k in range(len(speeds))],
                         "mean_speed": speeds, "lane_change_requests": 10, "refused_lane_changes": 1})


def test_masks_are_kept_apart_and_pairs_matched(monkeypatch):
    rng = np.random.default_rng(0)
    plain = _rows(rng.normal(8, 1, 12), "none")
    gate, lane_end = _rows(rng.normal(8, 1, 12), "gate"), _rows(rng.normal(7, 1, 12), "gate+lane_end")
    tables = {"docs/results/s/results.csv": plain,
              "docs/results/masked/s/results.csv": pd.concat([gate, lane_end, _rows([1.0] * 12, "gate", group="other")])}
    monkeypatch.setattr(cwr, "table", lambda rev, path: tables[path])
    s = cwr.settings(None, "s", "g")
    assert sorted(s) == ["mask gate", "mask gate+lane_end", "plain argmax"]
    assert len(s["mask gate"]) == 12 and (s["mask gate+lane_end"].mean_speed == lane_end.mean_speed.values).all()
    # paired by episode although the replaced table lists its episodes in another order
    old = lane_end.assign(mean_speed=lane_end.mean_speed + rng.normal(0.3, 0.2, 12)).iloc[::-1]
    line = cwr.paired(lane_end, old, "x")
    expected = ttest_rel(lane_end.mean_speed.values, old.sort_values("scenario_index").mean_speed.values)
    assert "12 paired episodes" in line and f"p = {expected.pvalue:.2g}" in line


def test_an_episode_twice_is_refused(monkeypatch):
    dup = pd.concat([_rows([8.0, 8.1], "gate"), _rows([8.0], "gate")])
    monkeypatch.setattr(cwr, "table", lambda rev, path: dup if "masked" in path else _rows([8.0], "none"))
    with pytest.raises(SystemExit, match="appears twice"):
        cwr.settings(None, "s", "g")
