"""Recount `stopped_at_lane_end_s` in committed results tables by today's definition, checking the rest.

    nice -n 10 .venv/bin/python docs/results/restate_stopped_at_lane_end.py docs/results [more dirs] [--workers 2]

Until 2026-12-15 21:30 UTC the evaluation tested the lane end on the scene at the **end** of each 2 s
interval only, so the interval in which a stopped ego finally merges out of an ending lane counted
in `stopped_s` but not at the lane end (an outside oracle found it). Today's definition
(scene_decider.evaluation.metrics, `STOPPED_AT_LANE_END_DEFINITION`) tests the start and the end.
An episode without stopped time has no stopped time at lane ends under either definition, so only
the episodes with `stopped_s > 0` can change: this script reruns exactly those (the evaluation is
deterministic: same agent, seed, gate, mask settings, from the table's manifest), **checks that
every other column of the rerun equals the committed row** (to the table's 6 significant digits; a
difference stops that table with the row and columns, nothing written), writes the new
`stopped_at_lane_end_s`, and records the definition and this call in the manifest
(`metric_definitions`, `restated`). A table whose policy has other weights now than its manifest
records (a path that got a newer policy) cannot be rerun: it is left as it is and named at the end
(exit 1); the report reads its stopped rows' `stopped_at_lane_end_s` as not measured. Tables already counted by today's definition are skipped, so a
rerun resumes. Each directory argument stands for every results directory below it; tables of rows copied from
another (a manifest with `derived_from`, e.g. the experiment's baselines) are skipped: restate the
source. Progress: one line per table; the episodes' wall time goes into `restated`, not into the table's evaluation time.
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

#: compared columns are all but these (the recounted one, and the rerun's own wall time)
NOT_COMPARED = ("stopped_at_lane_end_s", "wall_s")


def _same(a, b) -> bool:
    """Equal as the table stores them (CSV with 6 significant digits); NaN equals NaN."""
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return a == b
        if math.isnan(fa) or math.isnan(fb):
            return math.isnan(fa) and math.isnan(fb)
        return float(f"{fa:.6g}") == float(f"{fb:.6g}")
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b)
    return a == b or str(a) == str(b)


def tasks_for(directory: Path, df, manifest: dict) -> list[tuple]:
    """One evaluation task (runner._task's arguments) per row to recount, in the table's row order."""
    from scene_decider.evaluation.protocol import EvaluationScenario
    from scene_decider.evaluation.results import rows_counted_otherwise
    from scene_decider.evaluation.runner import AgentSpec, started_mask_settings

    specs = {}
    for a in manifest.get("agents", []):
        spec = AgentSpec(kind=a["kind"], path=a.get("path", ""), group=a.get("group", ""), label=a.get("label", ""),
                         training_run=a.get("training_run", "-"), mask=a.get("mask", "none"))
        specs[(a.get("agent"), a.get("training_run"))] = spec
    gate = manifest.get("gate", "shadow")
    params = (manifest.get("gate_params") or {}).get("params_file")
    if params == "RssParams defaults":  # the table ran without a parameter file
        params = None
    elif params and not Path(params).is_file():
        raise Unrepeatable(f"{directory}: its gate parameter file {params} is gone: its episodes cannot be rerun "
                           "as they ran; left as it is")
    mask_settings = started_mask_settings(manifest)
    tasks = []
    for i in df.index[rows_counted_otherwise(df, manifest)]:
        r = df.loc[i]
        spec = specs.get((r["agent"], r["training_run"]))
        if spec is None:
            raise SystemExit(f"{directory}: row {r['agent']!r} / {r['training_run']!r} has no agent in the manifest")
        scenario = EvaluationScenario(r["scenario"], int(r["n_vehicles"]), int(r["scenario_index"]), int(r["seed"]))
        tasks.append((i, (spec, scenario, int(r["episode_steps"]), gate, params, mask_settings)))
    return tasks


class Unrepeatable(RuntimeError):
    """A table whose episodes this code cannot reproduce (other weights, or a rerun that differs)."""


def _changed_weights(manifest: dict, specs) -> list[str]:
    """The policy paths of ``specs`` whose weights differ from the manifest's weights_sha256 (or are gone)."""
    import hashlib

    from scene_decider.policy import WEIGHTS_FILE

    recorded = {(a.get("path"), a.get("training_run")): (a.get("training") or {}).get("weights_sha256")
                for a in manifest.get("agents", [])}
    changed = []
    for spec in specs:
        want = recorded.get((spec.path, spec.training_run))
        if spec.kind != "policy" or not want:
            continue
        weights = Path(spec.path) / WEIGHTS_FILE
        if not weights.is_file() or hashlib.sha256(weights.read_bytes()).hexdigest() != want:
            changed.append(spec.path)
    return sorted(set(changed))


def restate(directory: Path, pool, command: str) -> str:
    """Recount one table (episodes on ``pool``, a process pool, or here when None); returns its progress line.
    Unrepeatable (nothing written) where its policies changed or a rerun differs from the table."""
    from scene_decider.evaluation.metrics import STOPPED_AT_LANE_END_DEFINITION
    from scene_decider.evaluation.results import (
        METRIC_DEFINITIONS,
        metric_definition,
        read_manifest_if_any,
        read_table,
        write_manifest,
        write_table,
    )

    manifest = read_manifest_if_any(directory)
    if not manifest:
        return f"{directory}: no manifest, skipped (the agents cannot be rerun without it)"
    if metric_definition(manifest, "stopped_at_lane_end_s") == STOPPED_AT_LANE_END_DEFINITION:
        return f"{directory}: already counted by today's definition"
    if manifest.get("derived_from"):  # e.g. the experiment's baselines: rewritten from their source by run.py --report
        return f"{directory}: rows copied from {manifest['derived_from']}, skipped (restate the source)"
    if (directory / "partial.jsonl").exists():
        raise Unrepeatable(f"{directory}: holds the partial.jsonl of an interrupted evaluation: finish it with "
                           "`scene-decider evaluate` first (it recounts as it resumes); left as it is")
    df = read_table(directory)
    tasks = tasks_for(directory, df, manifest)
    changed_weights = _changed_weights(manifest, {t[1][0] for t in tasks})
    if changed_weights:
        raise Unrepeatable(f"{directory}: the policy at {', '.join(changed_weights)} has other weights than when "
                           "the table was written (weights_sha256): its episodes cannot be rerun; left as it is, "
                           "its stopped_at_lane_end_s reads 'not measured' by today's definition")
    t0 = time.perf_counter()
    from scene_decider.evaluation.runner import _task  # importable by the workers (this script is not)

    reruns = (pool.map if pool is not None else map)(_task, [args for _, args in tasks])
    rows = dict(zip([i for i, _ in tasks], reruns))
    before = df["stopped_at_lane_end_s"].copy()
    for i, new in rows.items():
        old = df.loc[i]
        diff = [c for c in df.columns if c not in NOT_COMPARED and c in new and not _same(old[c], new[c])]
        if diff:
            raise Unrepeatable(f"{directory}: the rerun of {old['agent']} n = {old['n_vehicles']} k = "
                             f"{old['scenario_index']} differs from the table in {diff}: "
                             + ", ".join(f"{c} {old[c]!r} -> {new[c]!r}" for c in diff) + "; nothing written")
        was, now = old["stopped_at_lane_end_s"], new["stopped_at_lane_end_s"]
        # today's count tests the end as before and the start besides: never less, never above stopped_s
        if not (now <= new["stopped_s"] and (math.isnan(was) or now >= was)):
            raise Unrepeatable(f"{directory}: the rerun of {old['agent']} n = {old['n_vehicles']} k = "
                               f"{old['scenario_index']} counts {now} s at lane ends against {was} s before and "
                               f"{new['stopped_s']} s stopped: not a recount; nothing written")
        df.loc[i, "stopped_at_lane_end_s"] = now
    changed = int((df["stopped_at_lane_end_s"] != before).sum())
    manifest["metric_definitions"] = dict(METRIC_DEFINITIONS)
    manifest.setdefault("restated", []).append({
        "command": command, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "episodes_rerun": len(rows), "rows_changed": changed, "wall_s": round(time.perf_counter() - t0, 1),
        "what": "stopped_at_lane_end_s recounted by today's definition; every other column of the rerun "
                "episodes equal to the table's"})
    if changed:
        write_table(df, directory / "results.csv")
    write_manifest(directory, manifest)
    return (f"{directory}: {len(rows)} episodes with stopped time rerun, every other column equal; "
            f"stopped_at_lane_end_s changed in {changed}; {time.perf_counter() - t0:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", type=Path, help="results directories, or directories holding them")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    import multiprocessing as mp

    from scene_decider.evaluation.results import table_paths
    from scene_decider.evaluation.runner import _init_worker

    command = shlex.join(["docs/results/restate_stopped_at_lane_end.py", *(argv if argv is not None else sys.argv[1:])])
    tables = [Path(t) for t in table_paths(args.dirs)]
    print(f"[restate] {len(tables)} tables", flush=True)
    pool = None if args.workers <= 1 else ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn"),
                                                              initializer=_init_worker, initargs=(0,))
    left = []
    try:
        for k, t in enumerate(tables, 1):
            try:
                line = restate(t, pool, command)
            except Unrepeatable as exc:
                left.append(str(exc))
                line = f"NOT RESTATED: {exc}"
            print(f"[restate {time.strftime('%H:%M:%S')}] {k}/{len(tables)} {line}", flush=True)
    finally:
        if pool is not None:
            pool.shutdown()
    if left:
        print(f"[restate] {len(left)} table(s) not restated:\n" + "\n".join(f"- {x}" for x in left), flush=True)
    return 1 if left else 0


if __name__ == "__main__":
    sys.exit(main())
