"""Training throughput of the K-seed trainer on one device: the GPU measurement #12 asks for, ready to run.

    .venv/bin/python bench/train_device.py --device cuda                  # K = 1, 10, 32, 64 seeds stacked
    .venv/bin/python bench/train_device.py --device cuda --archs scene_sets --seeds 10 64 --seconds 20
    .venv/bin/python bench/train_device.py --device cpu --seeds 1 --seconds 1   # the same code path here

One process (the CUDA layout of training/layout.py: every seed stacked in one process), per
architecture and K: aggregate run-steps/s (K x steps per second, ``torch.cuda.synchronize`` before
every clock reading on CUDA), the FLOPs per step and the achieved TFLOP/s, and the peak device
memory; on bench/train.py's synthetic data (0-25 vehicles, 3-5 lanes), batch 64, the paper's
networks. The device, its name and the load average are printed with the figures. On a machine
without a GPU ``--device cuda`` is a one-line error (exit 2).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import flops_per_step, synthetic_dataset  # noqa: E402


def measure(dataset: str, arch: str, k: int, seconds: float, device: str) -> dict:
    import torch

    from scene_decider.dataset import load_dataset
    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, Trainer

    tr = Trainer(load_dataset(dataset), TrainConfig(model=ModelConfig.paper(arch), threads=1),
                 seeds=list(range(k)), device=device)
    cuda = torch.device(device).type == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    for i in range(20):  # warm-up: allocator, kernels, the first chunk
        tr.update(*tr.batch(i))
    sync()
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        tr.update(*tr.batch(20 + n))
        n += 1
        if n % 50 == 0:
            sync()
    sync()
    dt = time.perf_counter() - t0
    return {"run_steps_per_s": k * n / dt, "steps": n,
            "peak_mb": torch.cuda.max_memory_allocated() / 2 ** 20 if cuda else float("nan")}


def main(argv=None) -> int:
    import torch

    from scene_decider.training.cli import check_device

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--archs", nargs="+", default=["deepsets", "gcn", "scene_sets", "scene_graphs"],
                    choices=["deepsets", "gcn", "scene_sets", "scene_graphs", "vbin", "social_cnn"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 10, 32, 64], help="seeds stacked in the process")
    ap.add_argument("--seconds", type=float, default=10.0, help="timed seconds per measurement")
    args = ap.parse_args(argv)
    try:
        check_device(args.device)
    except (ValueError, RuntimeError) as exc:
        print(f"train_device: {exc}", file=sys.stderr)
        return 2
    if min(args.seeds) < 1 or not args.seconds > 0:
        print("train_device: --seeds and --seconds must be positive", file=sys.stderr)
        return 2
    dev = torch.device(args.device)
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "CPU"
    t_start = time.time()
    print(f"device {args.device} ({name}); torch {torch.__version__}; load average {os.getloadavg()[0]:.2f}",
          flush=True)
    print("| arch | seeds stacked | run-steps/s | MFLOP per run-step | TFLOP/s | peak device memory [MB] |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        ds = str(synthetic_dataset(Path(tmp) / "synthetic"))
        for arch in args.archs:
            flops = flops_per_step(ds, arch)  # one seed's step (the 2 nets and their targets)
            for k in args.seeds:
                m = measure(ds, arch, k, args.seconds, args.device)
                print(f"| {arch} | {k} | {m['run_steps_per_s']:,.0f} | {flops / 1e6:.0f} | "
                      f"{m['run_steps_per_s'] * flops / 1e12:.2f} | {m['peak_mb']:.0f} |", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.2f}; {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
