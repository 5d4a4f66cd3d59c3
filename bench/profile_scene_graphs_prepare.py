"""Share of Deep Scene-Graphs' training step spent preparing graph inputs (models/inputs.py), and of it
the per-chunk edge re-sort, under cProfile (docs/learning.md, issue #12).

    .venv/bin/python bench/profile_scene_graphs_prepare.py [--steps 300]

One thread, the bench's synthetic dataset (bench/train.py), the paper's Deep Scene-Graphs. Prints the
plain step time (no profiler), then the profiled totals of ``prepare``, ``_graph`` and numpy's
``argsort`` (the re-sort of each chunk's edges) as shares of the profiled run, and the load average.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300)
    a = p.parse_args()
    import torch
    from train import synthetic_dataset

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    ds = load_dataset(synthetic_dataset(Path(tempfile.mkdtemp()) / "ds"))
    tr = Trainer(ds, TrainConfig(model=ModelConfig.paper("scene_graphs"), seed=0, threads=1))
    i = 0
    for _ in range(30):  # warm-up
        tr.update(*tr.batch(i))
        i += 1
    t0 = time.perf_counter()
    for _ in range(a.steps):
        tr.update(*tr.batch(i))
        i += 1
    plain = (time.perf_counter() - t0) / a.steps
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for _ in range(a.steps):
        tr.update(*tr.batch(i))
        i += 1
    prof.disable()
    profiled = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}

    def cumulative(name: str, file_part: str = "") -> float:
        return sum(v[3] for (f, _, n), v in stats.items() if n == name and file_part in f)

    prep, graph = cumulative("prepare", "inputs.py"), cumulative("_graph", "inputs.py")
    sort = sum(v[2] for (f, _, n), v in stats.items() if "argsort" in n)
    print(f"Deep Scene-Graphs, 1 thread, {a.steps} steps: {plain * 1e3:.2f} ms/step without the profiler; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"profiled {profiled / a.steps * 1e3:.2f} ms/step: prepare {prep / profiled:.1%} "
          f"(_graph {graph / profiled:.1%}, argsort {sort / profiled:.1%})")


if __name__ == "__main__":
    main()
