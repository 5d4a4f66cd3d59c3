"""`scene-decider train`: offline clipped double-Q on a dataset, many seeds at once.

Example (Deep Scene-Sets on Fast Lanes, 10 seeds, a policy snapshot every 50k steps)::

    scene-decider train --dataset data/fast_lanes --arch scene_sets --steps 1250000 \\
        --seeds 0..9 --snapshot-every 50000 --out runs/deepscene_q

Budget: the paper trains 1.25M steps with tau 1e-4. The shipped policies' step counts, tau and
training wall times (and the machine) are in their model cards, scene_decider/policies/*/MODEL_CARD.md;
docs/results/learning_curves/table.md shows the validation mean speed at each budget on the way.

The seeds are laid out automatically (docs/learning.md, "Several runs at once"): how many seeds
train stacked in one process and how many processes run side by side (--seeds-per-process and
--processes override it). Each seed writes ``OUT/seed-<s>/`` (checkpoint.pt, tb/ TensorBoard
scalars, metrics.json with the cumulative training wall time, policy/, snapshots/step_<N>/).
Re-running the same command resumes every seed from its checkpoint (also after a hard kill, bit-identically;
a checkpoint of another config or dataset is refused); raising ``--steps`` continues a finished run.
Ctrl-C stops every seed with a checkpoint and its policy. One trainer at a time per OUT (it holds
``OUT/train.lock``); a loss that becomes NaN or infinite stops the run (exit 2) without writing it.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from scene_decider.graphs import EDGE_MODES
from scene_decider.models.config import ARCHS, ModelConfig
from scene_decider.training.config import (TrainConfig, add_train_config_arguments, parse_int_list, train_config_kwargs,
                                           valid_seed)

PROG = "scene-decider train"


class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


def default_device() -> str:
    """cpu; the accelerator where the user asks for it (--device cuda)."""
    return "cpu"


def add_device_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default=default_device(),
                   help="torch device of the training processes: cpu, or cuda / cuda:N where a GPU is present "
                        "(the same code path; all seeds then train stacked in one process)")


def check_device(device: str) -> None:
    import torch

    try:
        torch.device(device)
    except (RuntimeError, ValueError, TypeError):  # a malformed name
        raise ValueError(f"--device {device!r}: not a torch device (use cpu, cuda or cuda:N)") from None
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: no CUDA device is available here")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=_Formatter)
    p.add_argument("--dataset", required=True, help="dataset directory (manifest.json + shard-*.npz)")
    p.add_argument("--arch", required=True, choices=ARCHS, help="network")
    p.add_argument("--out", required=True, help="output directory; one seed-<s>/ subdirectory per seed")
    p.add_argument("--seeds", nargs="+", default=["0"], help="training seeds: 0..9, 0,1,2 or 0 1 2")
    add_train_config_arguments(p)
    p.add_argument("--snapshot-every", type=int, default=None,
                   help="also write each seed's policy every N steps to seed-<s>/snapshots/step_<N>/")
    p.add_argument("--vehicle-features", type=int, choices=(3, 4), default=None,
                   help="3: (dr, dv, dl) DeepSet-Q Highway features; 4: + length (default of the model: 4)")
    p.add_argument("--edges", choices=EDGE_MODES, default=None, help="graph edge strategy (gcn, scene_graphs)")
    p.add_argument("--edge-weights", action="store_true", help="inverse-distance edge weights")
    p.add_argument("--model-json", default=None,
                   help="JSON object of ModelConfig fields overriding the paper's sizes, e.g. '{\"rho\": [20]}'")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop each process after this wall time with a checkpoint and a policy (resume later)")
    add_device_argument(p)
    p.add_argument("--seeds-per-process", type=int, default=None,
                   help="seeds stacked in one process (default: the fastest measured for the device and network)")
    p.add_argument("--processes", "--workers", dest="processes", type=int, default=None,
                   help="processes at once (default: one per core on the CPU, one on a GPU)")
    p.add_argument("--nice", type=int, default=0, help="niceness of the worker processes")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def model_config_from_args(ns) -> ModelConfig:
    base = ModelConfig.paper(ns.arch).to_dict()
    if ns.model_json:
        try:
            over = json.loads(ns.model_json)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--model-json: invalid JSON: {exc}") from None
        if not isinstance(over, dict):
            raise ValueError("--model-json: expected a JSON object")
        graph_over = over.pop("graph", {})
        if not isinstance(graph_over, dict):
            raise ValueError(f"--model-json: \"graph\" must be a JSON object of GraphConfig fields, got "
                             f"{json.dumps(graph_over)}")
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
        raise ValueError(f"invalid model config: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    from scene_decider.dataset import DatasetError, check_dataset
    from scene_decider.training.layout import plan_layout

    try:
        seeds = parse_int_list(ns.seeds)
        if not seeds or len(set(seeds)) != len(seeds):
            raise ValueError(f"--seeds: need distinct seeds, got {list(seeds)}")
        out_of_range = [s for s in seeds if not valid_seed(s)]
        if out_of_range:
            raise ValueError(f"--seeds: seeds must be integers in [0, 2**63), got {out_of_range}")
        check_dataset(ns.dataset)
        check_device(ns.device)
        model = model_config_from_args(ns)
        configs = [TrainConfig(model=model, seed=s, **train_config_kwargs(ns)) for s in seeds]
        if ns.snapshot_every is not None and ns.snapshot_every <= 0:
            raise ValueError("--snapshot-every must be positive")
        if ns.max_minutes is not None and not (ns.max_minutes > 0 and math.isfinite(ns.max_minutes)):
            raise ValueError(f"--max-minutes must be a finite number > 0, got {ns.max_minutes}")
        out = Path(ns.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out}: exists and is not a directory")
        if ns.processes is not None and ns.processes < 1:
            raise ValueError(f"--processes (--workers) must be >= 1, got {ns.processes}")
        layout = plan_layout(len(seeds), ns.arch, ns.device, seeds_per_process=ns.seeds_per_process,
                             processes=ns.processes)
    except (DatasetError, ValueError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    out_dirs = [out / f"seed-{s}" for s in seeds]
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = lock_output(out)  # held until training ends (closed below, or by the kernel when killed)
        (out / "command.json").write_text(json.dumps({"argv": sys.argv if argv is None else ["scene-decider", "train"] + list(argv),
                                                      "model": model.to_dict(), "layout": layout.describe()}, indent=2))
    except OutputBusy as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG}: --out {out}: cannot write: {exc}", file=sys.stderr)
        return 2
    try:
        return _train_and_report(ns, seeds, configs, out_dirs, layout)
    finally:
        lock.close()


def _train_and_report(ns, seeds, configs, out_dirs, layout) -> int:
    """Train (train_many) and print one line per seed; the exit status."""
    from scene_decider.dataset import DatasetError
    from scene_decider.training.parallel import TrainingError, train_many

    print(f"{PROG}: {len(seeds)} seed(s) of {ns.arch}, layout {layout.describe()}", file=sys.stderr)
    try:
        results = train_many(ns.dataset, configs, out_dirs, progress=not ns.no_progress, nice=ns.nice,
                             max_seconds=None if ns.max_minutes is None else 60.0 * ns.max_minutes,
                             layout=layout, snapshot_every=ns.snapshot_every)
    except (TrainingError, DatasetError, ValueError, OSError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    interrupted = False
    for s, m in zip(seeds, results):
        if m is None:
            print(f"seed {s}: not started (interrupted)")
            interrupted = True
            continue
        interrupted |= bool(m.get("interrupted"))
        stop = " (interrupted)" if m.get("interrupted") else " (stopped by --max-minutes)" if m.get("stopped_by_time_limit") else ""
        loss = "-" if m["final_loss"] is None else f"{m['final_loss']:.4g}"
        q = "-" if m["final_mean_q"] is None else f"{m['final_mean_q']:.4g}"
        print(f"seed {s}: {m['steps']}/{m['target_steps']} steps{stop}, {m['steps_per_s']:.0f} steps/s this call, "
              f"{m['train_wall_s'] / 60:.1f} min training in total, loss {loss}, mean Q {q}, policy {m.get('policy_path')}")
    if interrupted:
        if all(m is None for m in results):  # Ctrl-C while the workers started or loaded the data
            print(f"{PROG}: interrupted before training started; rerun the same command to start", file=sys.stderr)
        else:
            print(f"{PROG}: interrupted; checkpoints and policies are written, rerun the same command to resume",
                  file=sys.stderr)
        return 130
    return 0


LOCK_FILE = "train.lock"


class OutputBusy(OSError):
    """Another trainer holds the output directory's lock."""


def lock_output(out: Path):
    """An exclusive ``fcntl.flock`` on ``out/train.lock`` (the open file: the lock lasts while it is open,
    the kernel drops it when the process dies); OutputBusy naming the directory where another process
    holds it. Without fcntl (not POSIX) no lock is taken."""
    try:
        import fcntl
    except ImportError:
        return open(out / LOCK_FILE, "a")
    f = open(out / LOCK_FILE, "a")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise OutputBusy(f"--out {out}: another trainer is running in this directory (it holds {out / LOCK_FILE}); "
                         f"wait for it to finish or stop it, or use another --out") from None
    return f


if __name__ == "__main__":
    sys.exit(main())
