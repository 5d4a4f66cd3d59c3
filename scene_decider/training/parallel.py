"""Several independent runs at once: one process per run, one thread each.

Measured on this 2-core machine (docs/learning.md, bench/train.py): N processes x 1 thread beat
1 process x N threads and beat stacking runs into one model for every network but DeepSets. Each run
lives in its own process with its own seed, data stream and single-threaded kernels, so its result
does not depend on what trains beside it (test/test_training.py checks this bit for bit).
"""
from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path
from typing import Sequence

from scene_decider.training.config import TrainConfig

# stop glibc from returning memory to the OS after every step (worth ~20 %; training-performance.md)
MALLOC_TUNABLES = "glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296"


def _run(args) -> dict:
    dataset, config, out_dir, progress, position, max_seconds = args
    import torch

    from scene_decider.training.trainer import train

    torch.set_num_threads(config.threads)
    m = train(dataset, config, out_dir, progress=progress, position=position, max_seconds=max_seconds)
    m.pop("trainer", None)
    return m


def train_many(dataset: str | Path, configs: Sequence[TrainConfig], out_dirs: Sequence[str | Path],
               workers: int = 2, progress: bool = True, nice: int = 0,
               max_seconds: float | None = None) -> list[dict]:
    """Train ``configs`` (one output directory each), ``workers`` processes at a time.

    Runs resume from their ``out_dir/checkpoint.pt`` when present; ``max_seconds`` bounds each run's
    wall time (it stops with a checkpoint). Returns each run's metrics in order.
    """
    if len(configs) != len(out_dirs):
        raise ValueError("train_many: one output directory per config")
    jobs = [(str(dataset), c, str(o), progress, i % max(workers, 1), max_seconds) for i, (c, o) in enumerate(zip(configs, out_dirs))]
    if workers <= 1:
        return [_run(j) for j in jobs]
    os.environ.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)  # inherited by the spawned workers
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(nice,), maxtasksperchild=1) as pool:
        return pool.map(_run, jobs, chunksize=1)


def _init_worker(nice: int) -> None:
    if nice:
        os.nice(nice)
