"""Choosing the training run to ship from an experiment, on validation seeds only (issue #13, item 4).

Every finished run of one variant of a ``scene-decider experiment`` is evaluated on the validation
protocol (:meth:`EvaluationProtocol.validation`: seeds 700,000 + 100 n + k, disjoint from the
evaluation seeds, so the evaluation of the chosen run stays an unbiased estimate); the run with the
highest mean validation speed wins, ties broken by the lower refused share of lane-change
requests, then by the run name. :func:`finished_runs` lists the candidates, :func:`score_runs`
aggregates the validation table per run, :func:`choose_run` picks one.
"""
from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from scene_decider.evaluation.experiment import EXPERIMENT_FILE, TRIAL_DONE


class SelectionError(ValueError):
    """No run can be chosen; the message says why (no finished run, no validation rows, ...)."""


def finished_runs(experiment_dir: str | Path, variant: str) -> list[dict]:
    """The finished runs of ``variant`` in an experiment directory: name, seed, policy dir, metrics."""
    exp = Path(experiment_dir)
    if not (exp / EXPERIMENT_FILE).is_file():
        raise SelectionError(f"{exp}: no {EXPERIMENT_FILE} (not a scene-decider experiment directory)")
    runs = []
    for done in sorted((exp / "runs").glob(f"*/{TRIAL_DONE}")):
        t = json.loads(done.read_text())
        if t.get("variant") == variant and (done.parent / "policy" / "policy.json").is_file():
            runs.append({"name": t["name"], "seed": t["seed"], "policy": str(done.parent / "policy"),
                         "metrics": t.get("metrics", {})})
    if not runs:
        raise SelectionError(f"{exp}: no finished run of variant {variant!r}")
    return runs


def score_runs(df: pd.DataFrame) -> pd.DataFrame:
    """Per training run: validation episodes, mean speed [m/s], refused share of requests, collisions."""
    if df.empty:
        raise SelectionError("the validation table is empty")
    g = df.groupby("training_run")
    out = pd.DataFrame({
        "episodes": g.size(),
        "mean_speed": g["mean_speed"].mean(),
        "refused_share": g["refused_lane_changes"].sum() / g["lane_change_requests"].sum().where(
            g["lane_change_requests"].sum() > 0),
        "collisions": g["collisions"].sum(),
    })
    return out.sort_index()


def choose_run(scores: pd.DataFrame) -> str:
    """The run to ship: highest mean speed, then lower refused share (no requests counts as 0), then name."""
    if scores.empty:
        raise SelectionError("no scored run to choose from")
    key = scores.assign(refused=scores["refused_share"].fillna(0.0), name=scores.index)
    best = key.sort_values(["mean_speed", "refused", "name"], ascending=[False, True, True])
    return str(best.index[0])
