"""Choose the training run to ship (issue #13, item 4) from a finished (or partly finished) experiment.

    .venv/bin/python docs/results/shipped/select_policy.py \
        --experiment runs/experiments/highway-paper-10seeds --variant graph_q_all_close
    .venv/bin/python docs/results/shipped/select_policy.py \
        --experiment runs/experiments/fast_lanes-paper-10seeds --variant deep_scene_sets

Evaluates every finished run of the variant on the validation protocol (n = 30, 40, ..., 90, 4
scenarios each, 150 decisions, seeds 700000 + 100 n + k: never an evaluation seed), proposing as
the decider does by default (--mask, default the decider's gate-check action mask; --mask none:
the paper's plain argmax; gate in shadow mode), and picks the highest mean validation speed
(`scene_decider.evaluation.selection`). Writes, under --out (default
docs/results/shipped/selection/<variant>/): the validation table (results.csv + manifest.json,
resumable) and selection.json (the chosen run, its policy directory, every run's scores, the
protocol). The chosen run's full-protocol evaluation is the one the experiment already ran on the
evaluation seeds. Shipping it (copying the policy into scene_decider/policies/, its model card, the
re-evaluation of docs/results) is a separate step.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def main(argv=None) -> int:
    from scene_decider.evaluation.protocol import EvaluationProtocol
    from scene_decider.evaluation.runner import AgentSpec, evaluate
    from scene_decider.evaluation.selection import SelectionError, choose_run, finished_runs, score_runs
    from scene_decider.safety.action_mask import DEFAULT_MASK, MASK_MODES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", required=True, help="experiment directory (runs/experiments/<name>)")
    p.add_argument("--variant", required=True, help="e.g. graph_q_all_close, deep_scene_sets")
    p.add_argument("--out", default=None, help="default: docs/results/shipped/selection/<variant>")
    p.add_argument("--reference", action="append", default=[], metavar="POLICY_DIR",
                   help="also score this policy (e.g. the one shipped now) on the same validation episodes; "
                        "shown beside the runs, never chosen (repeatable)")
    p.add_argument("--mask", choices=MASK_MODES, default=DEFAULT_MASK,
                   help="how the candidates propose: the decider's default mask (%(default)s), the setting the "
                        "shipped policy drives in, or none (the paper's plain argmax)")
    p.add_argument("--workers", type=int, default=2)
    ns = p.parse_args(argv)
    exp = Path(ns.experiment)
    try:
        scenario = json.loads((exp / "experiment.json").read_text())["config"]["scenario"]
        runs = finished_runs(exp, ns.variant)
    except (OSError, KeyError, ValueError) as exc:
        print(f"select_policy: {exc}", file=sys.stderr)
        return 2
    out = Path(ns.out or REPO / "docs" / "results" / "shipped" / "selection" / ns.variant)
    protocol = EvaluationProtocol.validation(scenario)
    agents = [AgentSpec.policy(r["policy"], group=ns.variant, training_run=r["name"], mask=ns.mask) for r in runs]
    refs = {f"reference:{Path(r).name}": r for r in ns.reference}
    agents += [AgentSpec.policy(path, group=ns.variant, training_run=name, mask=ns.mask) for name, path in refs.items()]
    t0 = time.time()
    df = evaluate(agents, protocol, out, workers=ns.workers)
    try:
        scores = score_runs(df)
        chosen = choose_run(scores.drop(index=list(refs)))
    except SelectionError as exc:
        print(f"select_policy: {exc}", file=sys.stderr)
        return 2
    by_name = {r["name"]: r for r in runs}
    record = {"variant": ns.variant, "experiment": str(exp), "chosen": chosen, "mask": ns.mask,
              "policy": by_name[chosen]["policy"], "protocol": protocol.to_dict(),
              "validation_wall_s": time.time() - t0, "references": refs,
              "beats_references": {n: bool(scores.loc[chosen, "mean_speed"] > scores.loc[n, "mean_speed"]) for n in refs},
              "scores": {k: {c: (None if v != v else v) for c, v in row.items()}
                         for k, row in scores.to_dict("index").items()},
              "experiment_metrics": {r["name"]: r["metrics"] for r in runs}}
    (out / "selection.json").write_text(json.dumps(record, indent=2, default=float))
    print(scores.to_string(float_format=lambda x: f"{x:.3f}"))
    print(f"chosen: {chosen} ({by_name[chosen]['policy']}); written {out / 'selection.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
