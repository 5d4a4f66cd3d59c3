"""How many seeds per process and how many processes: the layout of several training runs.

K seeds of one configuration can train in one process (stacked networks, one batched op per layer
for all K x 2 Q-networks, scene_decider.training.trainer) or in separate processes (one thread
each). Which is faster depends on the device and the network: on a GPU one process with every seed
wins (one kernel launch per layer for all of them); on the quiet 2-core CPU bench/train.py measured
4 stacked seeds per process (one process per core) fastest for DeepSets, Deep Scene-Sets and VBIN
and one seed per process for the graph networks and Social-CNN (their activations outgrow the L2 cache when stacked,
docs/learning.md): SEEDS_PER_PROCESS_CPU.
:func:`plan_layout` turns that into the seed groups a command runs; bench/train.py prints it.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Sequence

#: best measured seeds per process on the CPU, per architecture (bench/train.py on the quiet 2-core
#: machine, 2026-12-14 23:44, docs/learning.md: 2 processes x 4 stacked seeds beat 2 x 1 by 1.7x for
#: DeepSets and 1.4x for Deep Scene-Sets; for the graph networks stacking gained nothing or lost)
SEEDS_PER_PROCESS_CPU: dict[str, int] = {"deepsets": 4, "gcn": 1, "scene_sets": 4, "scene_graphs": 1,
                                         "vbin": 4, "social_cnn": 1}
#: on a GPU all seeds go into one process, up to this many
MAX_SEEDS_PER_PROCESS_GPU = 64


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Layout:
    """``processes`` run at once, each training ``seeds_per_process`` seeds stacked, ``threads`` each."""

    processes: int
    seeds_per_process: int
    threads: int = 1
    device: str = "cpu"

    def groups(self, seeds: Sequence[int]) -> list[tuple[int, ...]]:
        """``seeds`` split into consecutive groups of at most ``seeds_per_process`` (sizes differ by <= 1)."""
        seeds = list(seeds)
        n = max(1, math.ceil(len(seeds) / self.seeds_per_process)) if seeds else 0
        out, start = [], 0
        for i in range(n):
            size = len(seeds) // n + (1 if i < len(seeds) % n else 0)
            out.append(tuple(seeds[start:start + size]))
            start += size
        return out

    def describe(self) -> str:
        return (f"{self.processes} process{'es' if self.processes != 1 else ''} x {self.seeds_per_process} "
                f"seed{'s' if self.seeds_per_process != 1 else ''} x {self.threads} thread"
                f"{'s' if self.threads != 1 else ''} on {self.device}")


def plan_layout(n_seeds: int, arch: str, device: str = "cpu", cores: int | None = None,
                seeds_per_process: int | None = None, processes: int | None = None) -> Layout:
    """The fastest measured layout for ``n_seeds`` runs of ``arch``; explicit arguments override it.

    CPU: one process per core (at most one per group of seeds), the architecture's measured best
    seeds per process; CUDA: one process with all seeds (up to MAX_SEEDS_PER_PROCESS_GPU).
    An explicit ``seeds_per_process`` or ``processes`` below 1 is a ValueError (None: the measured default).
    """
    for name, value in (("seeds_per_process", seeds_per_process), ("processes", processes)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ValueError(f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}")
    n_seeds = max(1, n_seeds)
    cores = cores or available_cores()
    if device.startswith("cuda"):
        k = seeds_per_process or min(n_seeds, MAX_SEEDS_PER_PROCESS_GPU)
        return Layout(processes or 1, k, 1, device)
    k = seeds_per_process or SEEDS_PER_PROCESS_CPU.get(arch, 1)
    k = max(1, min(k, n_seeds))
    groups = math.ceil(n_seeds / k)
    if seeds_per_process is None and groups < cores:  # spread over every core rather than stack
        k = math.ceil(n_seeds / min(cores, n_seeds))
        groups = math.ceil(n_seeds / k)
    return Layout(processes or max(1, min(cores, groups)), k, 1, device)
