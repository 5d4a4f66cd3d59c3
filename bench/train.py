"""Training throughput per architecture: layouts of many seeds vs. a naive baseline, in one invocation.

For every architecture it measures the aggregate run-steps/s (seeds x steps per second, all
processes together) of several layouts of independent runs on this machine: one run alone (solo,
1 process x 1 seed x 1 thread), 1 process with K seeds stacked (the K-seed trainer), 2 processes side
by side with K seeds each; the best of them; the layout ``scene-decider train --seeds 0..9`` would choose
(training/layout.py); FLOPs per step (matmul/bmm/conv, forward + backward, both Q-nets and both
targets, counted with torch.utils.flop_counter, sparse matmuls by their nonzeros) and the share of
the FLOP bound (cores x the fp32 matmul peak this script measures, 512 x 512 mm, 1 thread); peak RSS
per process; transitions/s (run-steps/s x batch) at batch 64, 256 and 512 (2 processes x 1 seed).
The naive baseline (PyG ``Batch.from_data_list`` per step, ``GCNConv(normalize=True)``, unstacked
nn.Linear nets, plain Adam, a Python loop soft update) runs for DeepSets, GCN and Deep Scene-Sets as
2 processes x 1 thread, and best / naive is printed.

    .venv/bin/python bench/train.py                      # the four set/graph networks, ~5-6 min
    .venv/bin/python bench/train.py --quick              # a 1-2 minute smoke run for development
    .venv/bin/python bench/train.py --archs gcn scene_sets --seconds 20 --dataset data/highway

Synthetic data: scenes with 0-25 vehicles (uniform) and 3-5 lanes, like training-performance.md's
probe. Timings on a shared machine vary by 10-20 %; the script prints the machine and the load.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scene_decider.machine import summary as machine_summary
from scene_decider.training.parallel import MALLOC_TUNABLES

os.environ.setdefault("GLIBC_TUNABLES", MALLOC_TUNABLES)  # inherited by the measured worker processes

ARCH_LIST = ("deepsets", "gcn", "scene_sets", "scene_graphs", "vbin", "social_cnn")
DEFAULT_ARCHS = ("deepsets", "gcn", "scene_sets", "scene_graphs")
NAIVE = ("deepsets", "gcn", "scene_sets")
#: (processes, seeds per process, batch) measured per architecture; the full and the --quick set
LAYOUTS = [(1, 1, 64), (1, 2, 64), (1, 4, 64), (2, 1, 64), (2, 2, 64), (2, 4, 64), (2, 1, 256), (2, 1, 512)]
LAYOUTS_QUICK = [(1, 1, 64), (1, 2, 64), (2, 1, 64), (2, 2, 64), (2, 1, 256), (2, 1, 512)]


def synthetic_dataset(path: Path, states: int = 20_000, seed: int = 0) -> Path:
    from scene_decider.dataset import Episode, write_manifest, write_shard
    from scene_decider.features import SceneFeatures

    rng = np.random.default_rng(seed)
    eps, length = [], 200
    for e in range(states // (length + 1)):
        sts = []
        for _ in range(length + 1):
            k = int(rng.integers(0, 26))
            veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)]
            veh = veh[np.lexsort((veh[:, 2], veh[:, 0]))].astype(np.float32)
            n_l = int(rng.integers(3, 6))
            lanes = np.c_[np.zeros(n_l), np.ones(n_l), np.ones(n_l), np.arange(n_l) - int(rng.integers(0, n_l))]
            sts.append(SceneFeatures(veh, lanes.astype(np.float32), rng.uniform(0, 1, 3).astype(np.float32)))
        eps.append(Episode(e, sts, [int(a) for a in rng.integers(0, 3, length)],
                           [float(r) for r in rng.uniform(0, 1, length)], [True] * length))
    path.mkdir(parents=True, exist_ok=True)
    write_shard(path / "shard-00000.npz", eps)
    write_manifest(path, {"scenario": "synthetic"})
    return path


# ---- the naive baseline ----------------------------------------------------------------------------
def _naive_setup(ds, arch: str):
    import torch
    from torch import nn
    from torch_geometric.data import Data
    from torch_geometric.nn import GCNConv, global_add_pool

    from scene_decider.graphs import GraphConfig, build_graphs

    def mlp(*dims, last_relu=True):
        layers = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(dims) - 2 or last_relu:
                layers.append(nn.ReLU())
        return nn.Sequential(*layers)

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            if arch == "scene_sets":
                self.pv, self.pl, self.last = mlp(4, 20, 80), mlp(4, 20, 80), nn.Linear(80, 80)
                self.rho = mlp(80, 80, 80)
            else:
                self.phi = mlp(4, 20, 80)
                self.rho = mlp(80, 80, 80) if arch == "deepsets" else None
                self.conv = GCNConv(80, 80, normalize=True) if arch == "gcn" else None
            self.head = mlp(83, 100, 100, 3, last_relu=False)

        def forward(self, b):
            if arch == "scene_sets":
                h = torch.relu(self.last(torch.cat([self.pv(b.x), self.pl(b.lane)])))
                h = global_add_pool(h, torch.cat([b.batch, b.lane_batch]), size=b.num_graphs)
            else:
                h = self.phi(b.x)
                if self.conv is not None:
                    h = torch.relu(self.conv(h, b.edge_index))
                h = global_add_pool(h, b.batch, size=b.num_graphs)
                if self.rho is not None:
                    h = self.rho(h)
            return self.head(torch.cat([h, b.static], 1))

    veh, veh_n, lane, lane_n, static = ds.gather_states(np.arange(ds.num_states))
    vp = np.concatenate([[0], np.cumsum(veh_n)])
    lp = np.concatenate([[0], np.cumsum(lane_n)])
    g = build_graphs(veh, veh_n, lane, lane_n, GraphConfig(edges="all_close"), 80.0) if arch == "gcn" else None
    data = []
    for i in range(ds.num_states):
        x = torch.from_numpy(veh[vp[i]:vp[i + 1]])
        d = dict(static=torch.from_numpy(static[i:i + 1]), lane=torch.from_numpy(lane[lp[i]:lp[i + 1]]))
        if arch == "gcn":
            x = torch.cat([torch.tensor([[0, 0, 0, 0.45]]), x])
            sl = slice(g.edge_ptr[i], g.edge_ptr[i + 1])
            keep = g.src[sl] != g.dst[sl]
            d["edge_index"] = torch.from_numpy(np.stack([g.src[sl][keep], g.dst[sl][keep]]))
        data.append(Data(x=x, **d))
    return Net, data


def naive_worker(dataset: str, arch: str, seconds: float, threads: int, seed: int, q) -> None:
    import copy

    import torch
    from torch_geometric.data import Batch

    from scene_decider.dataset import load_dataset

    torch.set_num_threads(threads)
    ds = load_dataset(dataset)
    net_cls, data = _naive_setup(ds, arch)
    torch.manual_seed(seed)
    q1, q2 = net_cls(), net_cls()
    t1, t2 = copy.deepcopy(q1), copy.deepcopy(q2)
    opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=1e-4, foreach=False)
    rew = torch.from_numpy(ds.reward(0.05))
    act = torch.from_numpy(ds.action)
    done = torch.from_numpy(ds.terminal.astype(np.float32))
    rng = np.random.default_rng(seed)
    follow = ["lane"]

    def step():
        idx = rng.integers(0, ds.num_transitions, 64)
        b = Batch.from_data_list([data[i] for i in ds.state[idx]], follow_batch=follow)
        b2 = Batch.from_data_list([data[i] for i in ds.next_state[idx]], follow_batch=follow)
        ti = torch.from_numpy(idx)
        with torch.no_grad():
            y = rew[ti] + 0.99 * (1 - done[ti]) * torch.min(t1(b2), t2(b2)).max(1).values
        a = act[ti].view(-1, 1)
        loss = ((q1(b).gather(1, a).squeeze(1) - y) ** 2).mean() + ((q2(b).gather(1, a).squeeze(1) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            for net, tgt in ((q1, t1), (q2, t2)):
                for p, pt in zip(net.parameters(), tgt.parameters()):
                    pt.mul_(1 - 1e-4).add_(p, alpha=1e-4)

    _timed(step, seconds, q)


def ours_worker(dataset: str, arch: str, seconds: float, threads: int, seed: int, q) -> None:
    import torch

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    ds = load_dataset(dataset)
    tr = Trainer(ds, TrainConfig(model=ModelConfig.paper(arch), seed=seed, threads=threads))
    torch.set_num_threads(threads)
    state = {"i": 0}

    def step():
        tr.update(*tr.batch(state["i"]))
        state["i"] += 1

    _timed(step, seconds, q)


def layouts_worker(dataset: str, arch: str, seconds: float, specs, rank: int, barrier, q) -> None:
    """Measure every (seeds, batch) of ``specs`` in turn; the sibling processes time the same spec at
    the same time (``barrier``). Puts (spec index, run-steps/s, peak RSS [bytes]) per spec."""
    import resource

    import torch

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    ds = load_dataset(dataset)
    for i, (seeds, batch) in enumerate(specs):
        cfg = TrainConfig(model=ModelConfig.paper(arch), batch_size=batch)
        tr = Trainer(ds, cfg, seeds=[100 * rank + k for k in range(seeds)])
        for step in range(20):  # warm-up (allocator, first chunk)
            tr.update(*tr.batch(step))
        barrier.wait()
        t0 = time.perf_counter()
        n = 0
        while time.perf_counter() - t0 < seconds:
            tr.update(*tr.batch(20 + n))
            n += 1
        dt = time.perf_counter() - t0
        q.put((i, seeds * n / dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))
        del tr
        barrier.wait()


def measure_layouts(dataset: str, arch: str, seconds: float, procs: int, specs) -> list[tuple[float, int]]:
    """Aggregate run-steps/s and the largest peak RSS of ``procs`` processes for each (seeds, batch)."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    barrier = ctx.Barrier(procs)
    ps = [ctx.Process(target=layouts_worker, args=(dataset, arch, seconds, list(specs), r, barrier, q))
          for r in range(procs)]
    for p in ps:
        p.start()
    rate = [0.0] * len(specs)
    rss = [0] * len(specs)
    for _ in range(procs * len(specs)):
        i, r, m = q.get()
        rate[i] += r
        rss[i] = max(rss[i], m)
    for p in ps:
        p.join()
    return list(zip(rate, rss))


def _timed(step, seconds: float, q) -> None:
    for _ in range(30):  # warm-up (allocator, first chunk)
        step()
    if q is not None:  # wait for the sibling process so both measure while running side by side
        q.put(("ready", None))
        while not os.path.exists(q.go_file):
            time.sleep(0.01)
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < seconds:
        step()
        n += 1
    dt = time.perf_counter() - t0
    if q is not None:
        q.put(("done", (n, dt)))
    else:
        print(json.dumps({"steps": n, "seconds": dt}))


class _Queue:
    def __init__(self, ctx, go_file):
        self._q = ctx.Queue()
        self.go_file = go_file

    def put(self, x):
        self._q.put(x)

    def get(self):
        return self._q.get()

    def __getstate__(self):
        return {"_q": self._q, "go_file": self.go_file}


def measure(worker, dataset: str, arch: str, seconds: float, procs: int, threads: int) -> float:
    """Aggregate steps/s of ``procs`` processes x ``threads`` threads running at the same time."""
    ctx = mp.get_context("spawn")
    go = tempfile.mktemp(prefix="bench-go-")
    q = _Queue(ctx, go)
    ps = [ctx.Process(target=worker, args=(dataset, arch, seconds, threads, i, q)) for i in range(procs)]
    for p in ps:
        p.start()
    for _ in ps:
        assert q.get()[0] == "ready"
    Path(go).touch()
    res = [q.get()[1] for _ in ps]
    for p in ps:
        p.join()
    os.unlink(go)
    return sum(n / dt for n, dt in res)


def flops_per_step(dataset: str, arch: str) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    from scene_decider.models import layers

    tr = Trainer(load_dataset(dataset), TrainConfig(model=ModelConfig.paper(arch)))
    total = 0.0
    for i in range(20):
        b = tr.batch(i)
        layers.SPMM_LOG = []
        with FlopCounterMode(display=False) as fc:
            tr.update(*b)
        # the counter charges a sparse matmul as dense (2 * rows * cols * k): use 2 * nnz * k
        total += fc.get_total_flops() - sum(2 * r * c * k - 2 * nnz * k for r, c, nnz, k in layers.SPMM_LOG)
        layers.SPMM_LOG = None
    return total / 20


def matmul_peak() -> float:
    import torch

    torch.set_num_threads(1)
    a, b = torch.randn(512, 512), torch.randn(512, 512)
    for _ in range(10):
        a @ b
    best = 0.0
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(20):
            a @ b
        best = max(best, 20 * 2 * 512 ** 3 / (time.perf_counter() - t))
    return best


def bench_arch(dataset: str, arch: str, seconds: float, layouts, peak: float, cores: int, naive_on: bool) -> dict:
    from scene_decider.training.layout import plan_layout

    rates = {}
    for procs in sorted({p for p, _, _ in layouts}):
        specs = [(k, b) for p, k, b in layouts if p == procs]
        for (k, b), (rate, rss) in zip(specs, measure_layouts(dataset, arch, seconds, procs, specs)):
            rates[(procs, k, b)] = (rate, rss)
    at64 = {key: v for key, v in rates.items() if key[2] == 64}
    best_key = max(at64, key=lambda key: at64[key][0])
    solo = rates[(1, 1, 64)][0]
    best = at64[best_key][0]
    fl = flops_per_step(dataset, arch)
    naive = measure(naive_worker, dataset, arch, seconds, 2, 1) if naive_on and arch in NAIVE else None
    plan = plan_layout(10, arch, cores=cores)
    return {"arch": arch, "solo": solo, "best": best, "best_layout": f"{best_key[0]} proc x {best_key[1]} seeds",
            "planned_layout": plan.describe(), "mflop": fl / 1e6,
            "solo_peak_share": fl * solo / peak, "best_bound_share": fl * best / (cores * peak),
            "naive": naive, "ratio": best / naive if naive else None,
            "peak_rss_mb": max(v[1] for v in rates.values()) / 2**20,
            "layouts": {f"{p}x{k}@{b}": {"run_steps_per_s": r, "peak_rss_mb": m / 2**20} for (p, k, b), (r, m) in rates.items()},
            "transitions_per_s": {b: rates[(2, 1, b)][0] * b for b in (64, 256, 512) if (2, 1, b) in rates}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--archs", nargs="+", default=list(DEFAULT_ARCHS), choices=ARCH_LIST)
    p.add_argument("--seconds", type=float, default=None, help="timed seconds per measurement (default 4, --quick 1.5)")
    p.add_argument("--quick", action="store_true", help="fewer layouts, shorter cells (development)")
    p.add_argument("--dataset", default=None, help="dataset directory (default: synthetic)")
    p.add_argument("--no-naive", action="store_true")
    p.add_argument("--json", default=None, help="also write the results here")
    ns = p.parse_args(argv)
    seconds = ns.seconds or (1.5 if ns.quick else 4.0)
    layouts = LAYOUTS_QUICK if ns.quick else LAYOUTS
    t_start = time.time()
    load0 = os.getloadavg()
    tmp = tempfile.TemporaryDirectory()
    dataset = ns.dataset or str(synthetic_dataset(Path(tmp.name) / "synthetic"))
    peak = matmul_peak()
    from scene_decider.training.layout import available_cores

    cores = available_cores()
    print(f"machine: {machine_summary()} ({cores} usable); load average {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} "
          f"(1/5/15 min) at the start; fp32 matmul peak (512^3, 1 thread) {peak / 1e9:.0f} GFLOP/s, "
          f"FLOP bound = {cores} x that")
    print(f"data: {dataset}; {seconds:g} s per measurement; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    hdr = ("arch", "solo steps/s", "best agg run-steps/s", "best layout", "chosen for 10 seeds", "MFLOP/step",
           "% FLOP bound (best)", "naive agg", "best / naive", "peak RSS/proc", "transitions/s b64 / b256 / b512")
    print("| " + " | ".join(hdr) + " |\n|" + "---|" * len(hdr))
    rows = []
    for arch in ns.archs:
        r = bench_arch(dataset, arch, seconds, layouts, peak, cores, not ns.no_naive)
        rows.append(r)
        tps = " / ".join(f"{r['transitions_per_s'][b] / 1000:.0f}k" for b in (64, 256, 512) if b in r["transitions_per_s"])
        naive = "-" if r["naive"] is None else f"{r['naive']:.0f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.1f}x"
        print(f"| {arch} | {r['solo']:.0f} | {r['best']:.0f} | {r['best_layout']} | {r['planned_layout']} | "
              f"{r['mflop']:.0f} | {100 * r['best_bound_share']:.0f} % | {naive} | {ratio} | {r['peak_rss_mb']:.0f} MB | {tps} |",
              flush=True)
    print("\nall layouts (aggregate run-steps/s; processes x seeds per process @ batch):")
    for r in rows:
        print(f"  {r['arch']}: " + ", ".join(f"{k} {v['run_steps_per_s']:.0f}" for k, v in r["layouts"].items()))
    load1 = os.getloadavg()
    print(f"duration {time.time() - t_start:.0f} s, load average at the end {load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f}")
    if ns.json:
        Path(ns.json).write_text(json.dumps({"peak_flops": peak, "cores": cores, "machine": machine_summary(),
                                             "load_start": load0, "load_end": load1, "rows": rows}, indent=2,
                                            default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
