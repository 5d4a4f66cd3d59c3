"""Peak memory (RSS) of one training process with K seeds stacked, on a real dataset.

    .venv/bin/python bench/train_memory.py --dataset data/fast_lanes --arch scene_sets --seeds 1 5 10
    .venv/bin/python bench/train_memory.py --dataset data/highway --arch gcn --vehicle-features 3 --seeds 1 10

Each K runs in a fresh process: load the dataset, build the graphs (graph networks), build the K-seed
trainer, train ``--steps`` steps (two chunks at the default 300, so a chunk is prepared while the
previous one is alive), then report the process's peak RSS (ru_maxrss), the dataset's arrays in
memory and the run-steps/s of those steps (not a throughput figure: see bench/train.py).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

from scene_decider.training.parallel import MALLOC_TUNABLES

os.environ.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)  # inherited by the measured worker processes


def _one(dataset: str, arch: str, k: int, steps: int, vehicle_features: int | None, q) -> None:
    import resource

    import numpy as np
    import torch

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    ds = load_dataset(dataset)
    data_bytes = sum(v.nbytes for v in vars(ds).values() if isinstance(v, np.ndarray))
    over = {"vehicle_features": vehicle_features} if vehicle_features else {}
    tr = Trainer(ds, TrainConfig(model=ModelConfig.paper(arch, **over)), seeds=list(range(k)))
    t1 = time.perf_counter()
    for step in range(steps):
        tr.update(*tr.batch(step))
    t2 = time.perf_counter()
    q.put({"k": k, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "dataset_arrays_mb": data_bytes / 2**20, "setup_s": t1 - t0, "run_steps_per_s": k * steps / (t2 - t1)})


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--arch", required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 10], help="seeds per process to measure")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--vehicle-features", type=int, choices=(3, 4), default=None)
    ns = p.parse_args(argv)
    ctx = mp.get_context("spawn")
    print(f"{ns.arch} on {ns.dataset}, {ns.steps} steps, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"load average {os.getloadavg()[0]:.2f}")
    for k in ns.seeds:
        q = ctx.Queue()
        proc = ctx.Process(target=_one, args=(ns.dataset, ns.arch, k, ns.steps, ns.vehicle_features, q))
        proc.start()
        r = q.get()
        proc.join()
        print(f"  {k:3d} seeds in one process: peak RSS {r['peak_rss_mb']:.0f} MB (dataset arrays "
              f"{r['dataset_arrays_mb']:.0f} MB), setup {r['setup_s']:.0f} s, {r['run_steps_per_s']:.0f} run-steps/s",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
