"""Training throughput per architecture: ours vs. a naive baseline, measured in one invocation.

For every architecture: steps/s of one run (1 process x 1 thread), of one run on 2 threads, and
the aggregate run-steps/s of 2 processes x 1 thread (independent runs side by side); FLOPs per
step (matmul/bmm/conv, forward + backward, both Q-nets and both targets, counted with
torch.utils.flop_counter) and the share of a fp32 matmul peak this script measures itself
(512 x 512 mm, 1 thread). The naive baseline (PyG ``Batch.from_data_list`` per step, ``GCNConv
(normalize=True)``, unstacked nn.Linear nets, plain Adam, a Python loop soft update) runs for GCN,
Deep Scene-Sets and DeepSets with the same parallel settings, and the ratio is printed.

    .venv/bin/python bench/train.py                      # all archs, synthetic data
    .venv/bin/python bench/train.py --archs gcn scene_sets --seconds 20 --dataset data/highway

Synthetic data: scenes with 0-25 vehicles (uniform) and 3-5 lanes, like training-performance.md's
probe. Timings on a shared machine vary by 10-20 %; the script prints the machine and load.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296")

ARCH_LIST = ("deepsets", "gcn", "scene_sets", "scene_graphs", "vbin", "social_cnn")
NAIVE = ("deepsets", "gcn", "scene_sets")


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
    import torch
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--archs", nargs="+", default=list(ARCH_LIST), choices=ARCH_LIST)
    p.add_argument("--seconds", type=float, default=12.0, help="timed seconds per measurement")
    p.add_argument("--dataset", default=None, help="dataset directory (default: synthetic)")
    p.add_argument("--no-naive", action="store_true")
    p.add_argument("--json", default=None, help="also write the results here")
    ns = p.parse_args(argv)
    t_start = time.time()
    tmp = tempfile.TemporaryDirectory()
    dataset = ns.dataset or str(synthetic_dataset(Path(tmp.name) / "synthetic"))
    peak = matmul_peak()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}; fp32 matmul peak (512^3, 1 thread) {peak / 1e9:.0f} GFLOP/s")
    print(f"data: {dataset}; {ns.seconds:.0f} s per measurement")
    hdr = ("arch", "1x1 steps/s", "1x2thr", "2x1 agg", "best agg", "MFLOP/step", "% peak", "naive agg", "ratio")
    print("| " + " | ".join(hdr) + " |\n|" + "---|" * len(hdr))
    rows = []
    for arch in ns.archs:
        one = measure(ours_worker, dataset, arch, ns.seconds, 1, 1)
        two_thr = measure(ours_worker, dataset, arch, ns.seconds, 1, 2)
        two_proc = measure(ours_worker, dataset, arch, ns.seconds, 2, 1)
        best = max(one, two_thr, two_proc)
        fl = flops_per_step(dataset, arch)
        share = fl * one / peak
        naive = measure(naive_worker, dataset, arch, ns.seconds, 2, 1) if arch in NAIVE and not ns.no_naive else None
        row = dict(arch=arch, one=one, two_threads=two_thr, two_procs=two_proc, best=best, mflop=fl / 1e6,
                   peak_share=share, naive_agg=naive, ratio=(best / naive) if naive else None)
        rows.append(row)
        print(f"| {arch} | {one:.0f} | {two_thr:.0f} | {two_proc:.0f} | {best:.0f} | {fl / 1e6:.0f} | {100 * share:.0f} % | "
              f"{'-' if naive is None else f'{naive:.0f}'} | {'-' if naive is None else f'{best / naive:.1f}x'} |", flush=True)
    print(f"duration {time.time() - t_start:.0f} s, load average at the end {os.getloadavg()[0]:.2f}")
    if ns.json:
        Path(ns.json).write_text(json.dumps({"peak_flops": peak, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
