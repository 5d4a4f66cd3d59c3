"""How fast could a training step be if everything but its matrix products took no time?

#12's goal (>= 1,000 aggregate run-steps/s on the 2 cores for Deep Scene-Sets, GCN, Deep Scene-Graphs)
is measured against this: the script records every matrix product one real clipped double-Q step
runs (forward of the online and target nets, the backward; aten mm/addmm/bmm/baddbmm and the sparse
A_hat products, with their actual operands, captured below autograd by a TorchDispatchMode over 20
steps of the trainer on bench/train.py's synthetic data), then times, in the same processes:

- ``step``: the real step (``Trainer.update``), as bench/train.py does (1 thread);
- ``matmuls only``: replaying just those recorded products on their recorded operands, back to back
  (no autograd, no elementwise ops, no optimizer, no Python model code), each step's products 5
  times in a row so that their operands are warm in cache as they would be in a fused step — an
  optimistic upper bound of the run-steps/s any implementation of the same fp32 arithmetic can reach
  with these kernels;

and ``kernels only``: the replay's time less its per-call cost (an aten bmm of 1 x 1 x 1 operands
timed in the same loop), the products' own arithmetic;

for one process alone (1 seed) and for 2 processes side by side (one per core, started together)
with 1, 2 and 4 seeds stacked in each (the K-seed trainer's layouts), and prints the aggregate
run-steps/s of each and the share of the step the products take; per architecture the best
kernels-only figure is the bound a layout of these could reach.

    .venv/bin/python bench/matmul_bound.py                        # deepsets gcn scene_sets scene_graphs
    .venv/bin/python bench/matmul_bound.py --archs scene_sets --seconds 5

Quote figures only from a quiet machine (the script prints the load average at start and end).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import synthetic_dataset  # noqa: E402

from scene_decider.machine import summary as machine_summary  # noqa: E402
from scene_decider.training.parallel import MALLOC_TUNABLES  # noqa: E402

os.environ.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)

MATMUL_OPS = ("mm", "addmm", "bmm", "baddbmm", "addbmm", "_sparse_mm", "_sparse_addmm", "_sparse_csr_mm")
CAPTURED_STEPS = 20
REPEATS = 5  # replays of one step's products in a row
#: (processes, seeds stacked per process) measured: the solo run and bench/train.py's 2-process layouts
LAYOUTS = [(1, 1), (2, 1), (2, 2), (2, 4)]


def capture(trainer, first_step: int, steps: int) -> list[list]:
    """Per step, the (op, args, kwargs) of each of its matrix products (operands kept alive)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    per_step: list[list] = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func.overloadpacket.__name__ in MATMUL_OPS:
                per_step[-1].append((func, args, kwargs))
            return func(*args, **kwargs)

    for i in range(steps):
        batch = trainer.batch(first_step + i)
        per_step.append([])
        with Record():
            trainer.update(*batch)
    return per_step


def worker(dataset: str, arch: str, seconds: float, seeds: int, rank: int, barrier, q) -> None:
    import torch

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    tr = Trainer(load_dataset(dataset), TrainConfig(model=ModelConfig.paper(arch), threads=1),
                 seeds=[100 * rank + k for k in range(seeds)])
    for i in range(30):  # warm-up (allocator, first chunk)
        tr.update(*tr.batch(i))
    steps = capture(tr, 30, CAPTURED_STEPS)
    state = {"i": 60}

    def step():
        tr.update(*tr.batch(state["i"]))
        state["i"] += 1

    def replay():  # each step's products REPEATS times in a row: operands warm in cache (optimistic)
        with torch.no_grad():
            for calls in steps:
                for _ in range(REPEATS):
                    for func, args, kwargs in calls:
                        func(*args, **kwargs)

    out = {}
    for name, fn, per_call in (("step", step, 1), ("matmuls", replay, CAPTURED_STEPS * REPEATS)):
        barrier.wait()
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds:
            fn()
            n += per_call
        out[name] = n / (time.perf_counter() - t0)
    products = sum(map(len, steps)) / CAPTURED_STEPS
    tiny = (torch.ones(1, 1, 1), torch.ones(1, 1, 1))
    t0 = time.perf_counter()
    for _ in range(20_000):  # the replay loop's cost per product without the arithmetic
        torch.ops.aten.bmm.default(*tiny)
    overhead = (time.perf_counter() - t0) / 20_000
    out["kernels"] = 1.0 / (1.0 / out["matmuls"] - products * overhead)  # the products' own time
    q.put({key: seeds * rate for key, rate in out.items()} | {"products": products, "overhead": overhead})


def measure(dataset: str, arch: str, seconds: float, procs: int, seeds: int) -> dict:
    """Aggregate run-steps/s (step, matmuls, kernels) of ``procs`` processes x ``seeds`` stacked seeds."""
    ctx = mp.get_context("spawn")
    q, barrier = ctx.Queue(), ctx.Barrier(procs)
    ps = [ctx.Process(target=worker, args=(dataset, arch, seconds, seeds, r, barrier, q)) for r in range(procs)]
    for p in ps:
        p.start()
    res = [q.get() for _ in ps]
    for p in ps:
        p.join()
    total = {key: sum(r[key] for r in res) for key in ("step", "matmuls", "kernels")}
    return dict(total, products=res[0]["products"], overhead=res[0]["overhead"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--archs", nargs="+", default=["deepsets", "gcn", "scene_sets", "scene_graphs"],
                    choices=["deepsets", "gcn", "scene_sets", "scene_graphs", "vbin"])
    ap.add_argument("--seconds", type=float, default=3.0, help="timed seconds per measurement")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error("--seconds must be positive")
    t_start = time.time()
    print(f"machine: {machine_summary()}; load average at start {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ds = str(synthetic_dataset(Path(tmp) / "synthetic"))
        for arch in args.archs:
            for procs, seeds in LAYOUTS:
                m = measure(ds, arch, args.seconds, procs, seeds)
                rows.append((arch, procs, seeds, m))
                print(f"{arch} {procs} x {seeds}: {m['products']:.0f} products/step, step {m['step']:.0f}, "
                      f"matmuls only {m['matmuls']:.0f}, kernels only {m['kernels']:.0f} run-steps/s "
                      f"({m['overhead'] * 1e6:.1f} us per call)", flush=True)
    print("\n| arch | processes x seeds | products/step | step | matmuls only | kernels only | "
          "products' share of the step |")
    print("|---|---|---|---|---|---|---|")
    for arch, procs, seeds, m in rows:
        print(f"| {arch} | {procs} x {seeds} | {m['products']:.0f} | {m['step']:,.0f} | {m['matmuls']:,.0f} | "
              f"{m['kernels']:,.0f} | {m['step'] / m['matmuls']:.0%} |")
    for arch in args.archs:
        best = max((m for a, _, _, m in rows if a == arch), key=lambda m: m["kernels"])
        print(f"{arch}: best kernels-only bound {best['kernels']:,.0f} run-steps/s")
    print(f"\nload average at end {os.getloadavg()[0]:.2f}; {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
