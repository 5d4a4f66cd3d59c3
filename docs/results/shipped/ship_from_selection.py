"""Ship the training run select_policy.py chose (issue #13, item 4) as scene_decider/policies/<NAME>/.

    .venv/bin/python docs/results/shipped/ship_from_selection.py graph_q_highway \
        --selection docs/results/shipped/selection/graph_q_all_close/selection.json

Copies the run's policy (policy.json, policy.safetensors) into the installed package, its training
record (train_metrics.json from the run's trial.json and the policy's metadata: steps, final loss
and mean Q, the training wall time summed over every call and resume, the configuration) and a
train_wall.json with that cumulative time, writes provenance.json (experiment, run, seed, the
validation scores of every candidate and the reference policies), keeps the trainer checkpoint
outside the package (docs/results/shipped/<NAME>/train_checkpoint.pt) and rewrites MODEL_CARD.md
(make_model_card.py; its evaluation section is kept until `bash docs/results/run.sh` re-evaluates
the shipped policies and regenerates it). The policy's dataset path is stored relative to the
repository (data/<name>). Refuses a selection whose files are missing, naming them.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
POLICY_FILES = ("policy.json", "policy.safetensors")


def ship(name: str, selection_path: Path, ship_root: Path, keep_root: Path) -> Path:
    sel = json.loads(selection_path.read_text())
    policy_dir = Path(sel["policy"])
    run_dir = policy_dir.parent
    needed = [policy_dir / f for f in POLICY_FILES] + [run_dir / "checkpoint.pt", run_dir / "trial.json"]
    missing = [str(p) for p in needed if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{selection_path}: the chosen run lacks {', '.join(missing)}")
    dest, keep = ship_root / name, keep_root / name
    dest.mkdir(parents=True, exist_ok=True)
    keep.mkdir(parents=True, exist_ok=True)
    pol = json.loads((policy_dir / "policy.json").read_text())
    ds = Path(pol.get("metadata", {}).get("dataset_path") or "")
    if ds.is_absolute() and ds.parent.name == "data":
        pol["metadata"]["dataset_path"] = f"data/{ds.name}"  # the checkout's data/, wherever it was trained
    (dest / "policy.json").write_text(json.dumps(pol, indent=2))
    shutil.copy2(policy_dir / "policy.safetensors", dest / "policy.safetensors")
    trial = json.loads((run_dir / "trial.json").read_text())
    meta, tm = pol.get("metadata", {}), trial.get("metrics", {})
    wall = tm.get("train_wall_s", meta.get("train_wall_s"))
    metrics = {"steps": tm.get("step", meta.get("steps")), "final_loss": tm.get("loss"), "final_mean_q": tm.get("mean_q"),
               "train_wall_s": wall, "seeds_in_process": tm.get("seeds_in_process"), "config": meta["train_config"],
               "source": f"{run_dir.name}/trial.json and policy.json metadata"}
    (dest / "train_metrics.json").write_text(json.dumps(metrics, indent=2))
    finished = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime((run_dir / "trial.json").stat().st_mtime))
    (dest / "train_wall.json").write_text(json.dumps({
        "wall_s": wall, "cumulative": True, "finished": finished,
        "host": pol.get("metadata", {}).get("machine", "?"),
        "seeds_in_process": trial.get("metrics", {}).get("seeds_in_process")}, indent=2))
    shutil.copy2(run_dir / "checkpoint.pt", keep / "train_checkpoint.pt")
    (dest / "provenance.json").write_text(json.dumps({
        "source": "experiment", "experiment": sel["experiment"], "run": sel["chosen"], "variant": sel["variant"],
        "seed": trial.get("seed"), "selection_protocol": sel["protocol"], "scores": sel["scores"],
        "selection_mask": sel.get("mask", "none"),
        "references": sel.get("references", {}), "beats_references": sel.get("beats_references", {}),
        "command": "nice -n 19 .venv/bin/python docs/results/paper_experiment/run.py"}, indent=2))
    return dest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", help="installed policy name, e.g. graph_q_highway, deepscene_q_fast_lanes")
    p.add_argument("--selection", required=True, type=Path, help="selection.json of select_policy.py")
    p.add_argument("--ship-root", type=Path, default=REPO / "scene_decider" / "policies")
    p.add_argument("--keep-root", type=Path, default=REPO / "docs" / "results" / "shipped")
    ns = p.parse_args(argv)
    try:
        dest = ship(ns.name, ns.selection, ns.ship_root, ns.keep_root)
    except (OSError, KeyError, ValueError) as exc:
        print(f"ship_from_selection: {exc}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(Path(__file__).parent))
    import make_model_card

    make_model_card.main(ns.name, shipped=ns.ship_root)
    print(f"shipped {dest}; now re-evaluate: bash docs/results/run.sh")
    return 0


if __name__ == "__main__":
    sys.exit(main())
