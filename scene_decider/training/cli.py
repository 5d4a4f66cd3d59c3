"""`scene-decider train`: offline clipped double-Q on a dataset, several seeds in parallel.

Example (Deep Scene-Sets on Fast Lanes, 2 seeds, one process each)::

    scene-decider train --dataset data/fast_lanes --arch scene_sets --steps 1250000 \
        --seeds 0 1 --workers 2 --out runs/deepscene_q

Each seed writes ``OUT/seed-<s>/`` (checkpoint.pt, tb/ TensorBoard scalars, metrics.json,
policy/). Re-running the same command resumes every seed from its checkpoint; raising ``--steps``
continues a finished run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from scene_decider.graphs import EDGE_MODES, GraphConfig
from scene_decider.models.config import ARCHS, ModelConfig
from scene_decider.training.config import TrainConfig


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scene-decider train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="dataset directory (manifest.json + shard-*.npz)")
    p.add_argument("--arch", required=True, choices=ARCHS)
    p.add_argument("--out", required=True, help="output directory; one seed-<s>/ subdirectory per seed")
    p.add_argument("--steps", type=int, default=TrainConfig.steps)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--workers", type=int, default=2, help="runs trained at once, one process each")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run")
    p.add_argument("--gamma", type=float, default=TrainConfig.gamma)
    p.add_argument("--lane-change-penalty", type=float, default=TrainConfig.lane_change_penalty)
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--tau", type=float, default=TrainConfig.tau)
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    p.add_argument("--checkpoint-every", type=int, default=TrainConfig.checkpoint_every)
    p.add_argument("--log-every", type=int, default=TrainConfig.log_every)
    p.add_argument("--vehicle-features", type=int, choices=(3, 4), default=None,
                   help="3: (dr, dv, dl) DeepSet-Q Highway features; 4: + length (default: 4)")
    p.add_argument("--edges", choices=EDGE_MODES, default=None, help="graph edge strategy (gcn, scene_graphs)")
    p.add_argument("--edge-weights", action="store_true", help="inverse-distance edge weights")
    p.add_argument("--model-json", default=None,
                   help="JSON object of ModelConfig fields overriding the paper's sizes, e.g. '{\"rho\": [20]}'")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop each run after this wall time with a checkpoint and a policy (resume later)")
    p.add_argument("--nice", type=int, default=0, help="niceness of the worker processes")
    p.add_argument("--no-progress", action="store_true")
    return p


def model_config_from_args(ns) -> ModelConfig:
    base = ModelConfig.paper(ns.arch).to_dict()
    if ns.model_json:
        try:
            over = json.loads(ns.model_json)
        except json.JSONDecodeError as exc:
            raise SystemExit(f"--model-json: invalid JSON: {exc}")
        graph_over = over.pop("graph", {})
        base.update(over)
        base["graph"].update(graph_over)
    if ns.vehicle_features is not None:
        base["vehicle_features"] = ns.vehicle_features
    if ns.edges is not None:
        base["graph"]["edges"] = ns.edges
    if ns.edge_weights:
        base["graph"]["edge_weights"] = True
    try:
        return ModelConfig.from_dict(base)
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"invalid model config: {exc}")


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    from scene_decider.dataset import DatasetError, read_manifest
    from scene_decider.training.parallel import train_many

    try:
        read_manifest(ns.dataset)
    except DatasetError as exc:
        print(f"scene-decider train: {exc}", file=sys.stderr)
        return 2
    model = model_config_from_args(ns)
    configs = [TrainConfig(model=model, steps=ns.steps, batch_size=ns.batch_size, lr=ns.lr, tau=ns.tau,
                           gamma=ns.gamma, lane_change_penalty=ns.lane_change_penalty, seed=s,
                           checkpoint_every=ns.checkpoint_every, log_every=ns.log_every, threads=ns.threads)
               for s in ns.seeds]
    out = Path(ns.out)
    out_dirs = [out / f"seed-{s}" for s in ns.seeds]
    out.mkdir(parents=True, exist_ok=True)
    (out / "command.json").write_text(json.dumps({"argv": sys.argv if argv is None else ["scene-decider", "train"] + list(argv),
                                                  "model": model.to_dict()}, indent=2))
    results = train_many(ns.dataset, configs, out_dirs, workers=ns.workers, progress=not ns.no_progress,
                         nice=ns.nice, max_seconds=None if ns.max_minutes is None else 60.0 * ns.max_minutes)
    for s, m in zip(ns.seeds, results):
        stop = " (stopped by --max-minutes)" if m.get("stopped_by_time_limit") else ""
        print(f"seed {s}: {m['steps']}/{m['target_steps']} steps{stop}, {m['steps_per_s']:.0f} steps/s, loss {m['final_loss']}, "
              f"mean Q {m['final_mean_q']}, policy {m.get('policy_path')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
