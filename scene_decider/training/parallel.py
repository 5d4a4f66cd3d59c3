"""Several independent runs at once: groups of seeds stacked in one process, processes side by side.

``train_many`` groups the runs that differ only in their seed (and sit at the same checkpoint step),
splits every group by the :class:`~scene_decider.training.layout.Layout` (seeds per process,
processes at once; :func:`~scene_decider.training.layout.plan_layout` by default) and trains each
part with one :class:`~scene_decider.training.trainer.Trainer` in its own process (one thread). A
seed's result does not depend on what trains beside it: stacked seeds share no parameter and no
data stream (test/test_training.py checks seed k of a K-seed process against the seed alone).

Ctrl-C: every worker checkpoints at its next step and writes its policies (metrics ``"interrupted":
True``); the parent waits for them and starts no further job (those runs' metrics are None). Workers
start with SIGINT blocked (inherited) and unblock it after their imports, so a Ctrl-C during start-up
is no traceback from a half-imported torch. An error in a worker (a bad shard, a bad checkpoint, a
full disk) comes back as a :class:`TrainingError` with the worker's one-line message; a worker that
exits without a result (killed, out of memory) stops the others the same way as Ctrl-C and is a
TrainingError naming its seeds and exit status.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import traceback
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from scene_decider.parent_death import die_with_parent
from scene_decider.training.config import TrainConfig
from scene_decider.training.layout import Layout, plan_layout

# stop glibc from returning memory to the OS after every step (worth ~20 %; training-performance.md)
MALLOC_TUNABLES = "glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296"


class TrainingError(RuntimeError):
    """A training worker failed; the message is the worker's error (naming the file where there is one)."""


def _job(job: dict) -> list[dict]:
    import torch

    from scene_decider.training.trainer import train_seeds

    torch.set_num_threads(job["config"].threads)
    ms = train_seeds(job["dataset"], job["config"], job["seeds"], job["out_dirs"], progress=job["progress"],
                     position=job["position"], max_seconds=job["max_seconds"],
                     snapshot_every=job["snapshot_every"], device=job["device"])
    for m in ms:
        m.pop("trainer", None)
    return ms


def _worker(job: dict, queue, nice: int, parent_pid: int | None = None) -> None:
    if parent_pid is not None:
        die_with_parent(parent_pid)
    if nice:
        os.nice(nice)
    try:
        import torch  # noqa: F401  (imported, like the rest of start-up, with SIGINT blocked: _sigint_blocked)

        import scene_decider.training.trainer  # noqa: F401
        _set_sigint_blocked(False)  # a Ctrl-C that came during the imports raises KeyboardInterrupt here
        queue.put((job["index"], "ok", _job(job)))
    except KeyboardInterrupt:  # before training started (imports, loading the data): nothing to save
        queue.put((job["index"], "interrupted", None))
    except BaseException as exc:  # reported to the parent, which raises it there
        from scene_decider.dataset import DatasetError

        one_line = isinstance(exc, (DatasetError, ValueError, OSError))
        queue.put((job["index"], "error", str(exc) if one_line else traceback.format_exc()))


def _set_sigint_blocked(blocked: bool) -> None:
    """Block (or unblock) SIGINT in this thread; a SIGINT that came while blocked is handled on unblocking."""
    if hasattr(signal, "pthread_sigmask"):  # POSIX
        signal.pthread_sigmask(signal.SIG_BLOCK if blocked else signal.SIG_UNBLOCK, {signal.SIGINT})


@contextmanager
def _sigint_blocked():
    """SIGINT blocked while a worker is started: the spawned process inherits the blocked mask, so a Ctrl-C
    during its imports waits until ``_worker`` unblocks it (no traceback from a half-imported torch); the
    parent's own Ctrl-C of that moment arrives when the block ends (a KeyboardInterrupt there)."""
    _set_sigint_blocked(True)
    try:
        yield
    finally:
        _set_sigint_blocked(False)


def _groups(configs: Sequence[TrainConfig], out_dirs: Sequence[Path]) -> list[list[int]]:
    """Indices of the runs that can share a process: same config but the seed, same checkpoint step.

    A seed whose checkpoint is ahead of the rest of the set of seeds that wrote it (a kill between
    their writes, trainer module docstring) counts at that set's last complete step, so the set
    trains together again."""
    from scene_decider.training.trainer import read_checkpoint_head

    keys = [json.dumps(replace(c, seed=0).to_dict(), sort_keys=True) for c in configs]
    heads = [read_checkpoint_head(o) for o in out_dirs]
    steps = []
    for i, (step, group, prev) in enumerate(heads):
        if group and prev is not None and prev < step:
            partners = [j for j in range(len(configs)) if keys[j] == keys[i] and configs[j].seed in group]
            if len(partners) == len(group) and min(heads[j][0] for j in partners) == prev:
                step = prev
        steps.append(step)
    keyed: dict[str, list[int]] = {}
    for i, (key, step) in enumerate(zip(keys, steps)):
        keyed.setdefault(f"{key}@{step}", []).append(i)
    return list(keyed.values())


def plan_jobs(dataset: str | Path, configs: Sequence[TrainConfig], out_dirs: Sequence[str | Path],
              layout: Layout | None = None, progress: bool = True, max_seconds: float | None = None,
              snapshot_every: int | None = None) -> tuple[list[dict], Layout]:
    """The jobs (one Trainer each) ``train_many`` runs, and the layout used."""
    out_dirs = [Path(o) for o in out_dirs]
    layout = layout or plan_layout(len(configs), configs[0].model.arch)
    jobs = []
    for members in _groups(configs, out_dirs):
        seeds = [configs[i].seed for i in members]
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"train_many: seed {seeds} listed twice for one configuration")
        for part in layout.groups(members):
            jobs.append({"index": len(jobs), "members": list(part), "dataset": str(dataset),
                         "config": replace(configs[part[0]], threads=layout.threads),
                         "seeds": [configs[i].seed for i in part], "out_dirs": [str(out_dirs[i]) for i in part],
                         "progress": progress, "position": len(jobs) % max(layout.processes, 1),
                         "max_seconds": max_seconds, "snapshot_every": snapshot_every, "device": layout.device})
    return jobs, layout


def train_many(dataset: str | Path, configs: Sequence[TrainConfig], out_dirs: Sequence[str | Path],
               workers: int | None = None, progress: bool = True, nice: int = 0,
               max_seconds: float | None = None, layout: Layout | None = None,
               snapshot_every: int | None = None) -> list[dict]:
    """Train ``configs`` (one output directory each) by ``layout``; returns each run's metrics in order.

    ``workers`` (processes at once) overrides the layout's. Runs resume from their
    ``out_dir/checkpoint.pt``; ``max_seconds`` bounds each process's wall time (it stops with a
    checkpoint). One process in total runs in this process.
    """
    if len(configs) != len(out_dirs):
        raise ValueError("train_many: one output directory per config")
    if not configs:
        return []
    layout = layout or plan_layout(len(configs), configs[0].model.arch)
    if workers is not None:
        if workers < 1:
            raise ValueError(f"train_many: workers must be >= 1, got {workers}")
        layout = replace(layout, processes=workers)
    jobs, layout = plan_jobs(dataset, configs, out_dirs, layout, progress, max_seconds, snapshot_every)
    results: list[dict | None] = [None] * len(configs)
    if layout.processes <= 1:
        for job in jobs:
            for i, m in zip(job["members"], _job(job)):
                results[i] = m
        return results
    for job, ms in _run_processes(jobs, layout.processes, nice):
        for i, m in zip(job["members"], ms):
            results[i] = m
    return results


def _run_processes(jobs: list[dict], processes: int, nice: int):
    """Run ``jobs`` in ``processes`` spawned workers at a time; yields (job, metrics) as they finish.

    Ctrl-C (also while workers start) is passed on to the workers, which checkpoint and stop; a worker that
    exits without a result (killed, crashed) stops the others the same way and is a TrainingError."""
    os.environ.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)  # inherited by the spawned workers
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    pending = list(jobs)
    running: dict[int, mp.Process] = {}
    interrupted = stopping = False
    errors = []
    while pending or running:
        try:
            while pending and len(running) < processes and not stopping:
                job = pending.pop(0)
                with _sigint_blocked():
                    p = ctx.Process(target=_worker, args=(job, queue, nice, os.getpid()))
                    p.start()
                    running[job["index"]] = p
            if not running:
                break
            index, status, payload = _next_message(queue, running)
        except KeyboardInterrupt:  # the workers got it too (same process group); make sure, then wait
            if not interrupted:
                _stop(running)
            interrupted = stopping = True
            continue
        running.pop(index).join()
        if status == "error":
            errors.append(payload)
        elif status == "ok":
            interrupted |= any(m.get("interrupted") for m in payload)  # a worker got SIGINT alone
            stopping |= interrupted
            yield jobs[index], payload
        elif status == "died":
            if not (interrupted or payload in (130, -signal.SIGINT)):
                errors.append(_died(jobs[index], payload))
                if not stopping:
                    _stop(running)
            stopping = True
        else:
            interrupted = stopping = True
    if errors:
        raise TrainingError(errors[0].strip())


def _next_message(queue, running: dict[int, mp.Process]) -> tuple:
    """The next (index, status, payload) a worker sent, or (index, "died", exit code) for a worker in
    ``running`` that exited without sending one."""
    import queue as queue_mod

    while True:
        try:
            return queue.get(timeout=0.5)
        except queue_mod.Empty:
            pass
        for index, p in running.items():
            if p.exitcode is not None:  # what it sent is in the pipe before it exits (Queue flushes at exit)
                try:
                    return queue.get(timeout=1.0)
                except queue_mod.Empty:
                    return index, "died", p.exitcode


def _stop(running: dict[int, mp.Process]) -> None:
    """SIGINT to the running workers: they checkpoint at their next step and stop."""
    for p in running.values():
        if p.is_alive():
            try:
                os.kill(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass


def _died(job: dict, exitcode: int) -> str:
    how = f"killed by signal {-exitcode}" if exitcode < 0 else f"exit status {exitcode}"
    seeds = ", ".join(str(s) for s in job["seeds"])
    return (f"the training process of seed(s) {seeds} ended without a result ({how}: killed, or out of memory?); "
            f"the other processes were stopped with a checkpoint; rerun the same command to resume")
