"""The tidy results table (one row per agent x episode) and its manifest.

A results directory holds::

    results.csv      one row per (agent, training run, scenario): RESULT_COLUMNS
    manifest.json    protocol, agents with their training budgets, machine, wall time, command,
                     git commit, package versions, and whether the protocol was the full one
    partial.jsonl    rows appended while an evaluation runs (resume skips rows already there);
                     removed once results.csv is written

Columns (units in SI):

agent            display label of the curve, e.g. "Deep Scene-Sets"
group            curve key used by the report to select comparisons, e.g. "deep_scene_sets"
agent_kind       "policy", "lc2013", "keep" or "random"
training_run     identity of one trained network (policy directory name); the report takes the
                 std over training runs of one group; "-" for agents that are not trained
policy_path      saved policy directory ("" for rule-based agents)
training_steps   optimization steps of the policy (0 for rule-based agents; -1 unknown)
training_seed    seed of the training run (-1 for rule-based agents / unknown)
scenario         "highway" or "fast_lanes"
n_vehicles       traffic level
scenario_index   k within the traffic level
seed             the scenario's a-priori fixed seed (protocol.scenario_seed)
episode_steps    decisions the protocol asked for (an episode ends earlier only on a collision)
gate_mode        offline safety gate: "shadow" (rejections counted, proposals passed on),
                 "enforce" (rejected changes become KEEP) or "off" (not applied)
action_mask      "gate" (a policy proposing the best action the gate approves,
                 scene_decider.safety.action_mask) or "none" (the paper's argmax; every other agent)
+ the metrics of scene_decider.evaluation.metrics.METRIC_COLUMNS
wall_s [s]       wall time of the episode

Tables written before a column existed still load (:data:`LATER_COLUMNS`): ``action_mask`` is
"none" and ``mask_overrides`` 0 (there was no mask then), ``sumo_refusals`` follows from the other
counts and the gate mode (refused_lane_changes, minus gate_rejections where the gate enforced),
and the stop times are NaN: not measured.
"""
from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from scene_decider.atomic_write import write_atomically, write_text_atomically
from scene_decider.evaluation.metrics import METRIC_COLUMNS, STOPPED_AT_LANE_END_DEFINITION
from scene_decider.machine import machine_description, package_versions  # noqa: F401  (re-exported: manifests import them from here)

IDENTITY_COLUMNS: tuple[str, ...] = (
    "agent", "group", "agent_kind", "training_run", "policy_path", "training_steps", "training_seed",
    "scenario", "n_vehicles", "scenario_index", "seed", "episode_steps", "gate_mode", "action_mask",
)
RESULT_COLUMNS: tuple[str, ...] = IDENTITY_COLUMNS + METRIC_COLUMNS + ("wall_s",)
ROW_KEY: tuple[str, ...] = ("agent", "training_run", "scenario", "n_vehicles", "scenario_index")

RESULTS_FILE = "results.csv"
MANIFEST_FILE = "manifest.json"
PARTIAL_FILE = "partial.jsonl"


class ResultsError(ValueError):
    """A results table or manifest is missing or malformed; the message names the file and column."""


def _sumo_refusals(df: pd.DataFrame) -> pd.Series:
    """Requests SUMO refused, from the counts of a table without the column (see the module docstring)."""
    return df["refused_lane_changes"] - df["gate_rejections"].where(df["gate_mode"] == "enforce", 0)


#: how the metrics whose definition changed are counted now; every evaluation's manifest records it
#: ("metric_definitions"), a manifest without it counted them as before (:func:`metric_definition`)
METRIC_DEFINITIONS: dict[str, str] = {"stopped_at_lane_end_s": STOPPED_AT_LANE_END_DEFINITION}
#: the definitions before the manifests recorded them
EARLIER_DEFINITIONS: dict[str, str] = {"stopped_at_lane_end_s": "end"}


def metric_definition(manifest: dict, column: str) -> str:
    """How ``column`` was counted in the table of ``manifest`` (METRIC_DEFINITIONS' value or an earlier one)."""
    recorded = manifest.get("metric_definitions") if isinstance(manifest, dict) else None
    return (recorded or {}).get(column, EARLIER_DEFINITIONS[column])


def rows_counted_otherwise(df: pd.DataFrame, manifest: dict) -> pd.Series:
    """The rows of a table (with ``manifest``) whose stopped_at_lane_end_s today's definition may count
    differently: those with stopped time, where the manifest's definition is an earlier one (a row
    without stopped time has none at lane ends under every definition). A table without a manifest
    (a bare .csv) says nothing about how it was counted and is taken as it stands."""
    if not manifest or metric_definition(manifest, "stopped_at_lane_end_s") == STOPPED_AT_LANE_END_DEFINITION:
        return pd.Series(False, index=df.index)
    return df["stopped_s"].fillna(0) > 0


def with_stale_counts_unmeasured(df: pd.DataFrame, manifest: dict) -> pd.DataFrame:
    """``df`` with stopped_at_lane_end_s NaN (not measured) in the rows :func:`rows_counted_otherwise` names:
    how the report and an experiment's combined table read a table of an earlier count."""
    stale = rows_counted_otherwise(df, manifest)
    if stale.any():
        df = df.copy()
        df.loc[stale, "stopped_at_lane_end_s"] = float("nan")
    return df


#: columns added after the first tables were committed -> how an older table gets them
LATER_COLUMNS: dict[str, object] = {
    "action_mask": lambda df: "none",
    "mask_overrides": lambda df: 0,
    "sumo_refusals": _sumo_refusals,
    "stopped_s": lambda df: float("nan"),
    "stopped_at_lane_end_s": lambda df: float("nan"),
}


def complete_older_table(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with every column of :data:`LATER_COLUMNS` it lacks (a copy; ``df`` is not changed)."""
    missing = [c for c in LATER_COLUMNS if c not in df.columns]
    if not missing:
        return df
    df = df.copy()
    for col in missing:
        needs = [c for c in ("refused_lane_changes", "gate_rejections", "gate_mode") if c not in df.columns]
        if col == "sumo_refusals" and needs:
            continue  # check_table names the missing base columns
        df[col] = LATER_COLUMNS[col](df)
    return df


def check_table(df: pd.DataFrame, source: str = "results table") -> pd.DataFrame:
    """Raise ResultsError unless ``df`` has every RESULT_COLUMN and no duplicate rows of ROW_KEY."""
    missing = [c for c in RESULT_COLUMNS if c not in df.columns]
    if missing:
        raise ResultsError(f"{source}: missing columns {missing}")
    dup = df.duplicated(list(ROW_KEY))
    if dup.any():
        raise ResultsError(f"{source}: {int(dup.sum())} duplicate rows of {list(ROW_KEY)}, "
                           f"e.g. {df.loc[dup, list(ROW_KEY)].iloc[0].tolist()}")
    if df["mean_speed"].isna().any():
        raise ResultsError(f"{source}: column mean_speed has missing values")
    return df


def table_paths(paths: Iterable[str | Path]) -> list[str]:
    """The results tables ``paths`` name: a results directory or a .csv/.parquet file as given, and a
    directory without a results table (e.g. an experiment's stash) as every results directory below it,
    in sorted order; ResultsError for such a directory that holds none."""
    out: list[str] = []
    for p in paths:
        path = Path(p)
        if path.is_dir() and not (path / RESULTS_FILE).is_file():
            found = sorted(d.parent for d in path.rglob(RESULTS_FILE))
            if not found:
                raise ResultsError(f"{path}: no {RESULTS_FILE} in it or in any directory below it")
            out += [str(d) for d in found]
        else:
            out.append(str(p))
    return out


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a results table: a results directory, a .csv or a .parquet file."""
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_FILE
    try:
        df = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path, keep_default_na=False,
                                                                                    na_values=["", "nan", "NaN"])
    except FileNotFoundError as exc:
        raise ResultsError(f"{path}: no such results table") from exc
    except Exception as exc:
        raise ResultsError(f"{path}: cannot read results table: {exc}") from exc
    for col in ("policy_path", "training_run", "agent", "group"):
        if col in df.columns:
            df[col] = df[col].fillna("").astype(str)
    return check_table(complete_older_table(df), str(path))


def write_table(df: pd.DataFrame, path: str | Path) -> Path:
    """Write atomically as CSV (or Parquet when ``path`` ends in .parquet), rows sorted by ROW_KEY."""
    path = Path(path)
    df = check_table(complete_older_table(df), str(path))
    df = df[list(RESULT_COLUMNS)].sort_values(list(ROW_KEY)).reset_index(drop=True)
    if path.suffix == ".parquet":
        return write_atomically(path, lambda tmp: df.to_parquet(tmp, index=False))
    return write_atomically(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.6g"))


def read_partial(directory: str | Path) -> list[dict]:
    """Rows appended so far by an interrupted evaluation (a torn last line is ignored)."""
    path = Path(directory) / PARTIAL_FILE
    if not path.exists():
        return []
    rows = []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read the rows of the interrupted evaluation: {exc}") from exc
    for n, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # the process was killed while writing this line
        missing = [k for k in ROW_KEY if k not in row] if isinstance(row, dict) else list(ROW_KEY)
        if missing:
            raise ResultsError(f"{path}: line {n} is not a row of an evaluation (missing {missing}); "
                               "use another --out directory")
        rows.append(row)
    return rows


def append_partial(directory: str | Path, rows: Iterable[dict]) -> None:
    with open(Path(directory) / PARTIAL_FILE, "a") as fh:
        fh.writelines(json.dumps(row) + "\n" for row in rows)
        fh.flush()
        os.fsync(fh.fileno())


def write_manifest(directory: str | Path, manifest: dict) -> Path:
    return write_text_atomically(Path(directory) / MANIFEST_FILE,
                                 json.dumps(manifest, indent=2, sort_keys=True, default=str) + "\n")


def read_manifest_if_any(directory: str | Path) -> dict:
    """The manifest of a results directory (or of the table ``directory`` names); ``{}`` where there is none.

    A table copied without its manifest still reports (the manifest only adds provenance); a
    manifest that is there but broken is a :class:`ResultsError`. Unlike
    :func:`scene_decider.dataset.read_manifest`, which a dataset cannot do without.
    """
    path = Path(directory)
    path = path / MANIFEST_FILE if path.is_dir() else path.with_name(MANIFEST_FILE)
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except json.JSONDecodeError as exc:
        raise ResultsError(f"{path}: invalid JSON: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: cannot read: {exc}") from exc
    if not isinstance(manifest, dict):
        raise ResultsError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    return manifest


def git_commit(repo: str | Path | None = None) -> str:
    repo = Path(repo) if repo else Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "") if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def manifest_commands(manifest: dict) -> list[str]:
    """The commands of every call that wrote into a results directory, first first (``commands``;
    manifests from before it was recorded: their one ``command``)."""
    if manifest.get("commands"):
        return list(manifest["commands"])
    return [manifest["command"]] if manifest.get("command") else []

