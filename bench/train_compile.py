"""torch.compile against eager for one training step (docs/learning.md, "Against the goals").

    .venv/bin/python bench/train_compile.py scene_sets 1 eager         # eager step
    .venv/bin/python bench/train_compile.py scene_sets 1 compile       # Trainer.update compiled whole
    .venv/bin/python bench/train_compile.py scene_sets 1 compile_fwd   # only the modules' forward (AOT autograd)

ARCH, SEEDS (stacked in the trainer), MODE. The bench's synthetic data (bench/train.py), one thread,
30 warm-up steps (compilation), then 3 x 400 timed steps; prints ms per step and run-steps/s.
"""
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import synthetic_dataset  # noqa: E402

from scene_decider.dataset import load_dataset  # noqa: E402
from scene_decider.models.config import ModelConfig  # noqa: E402
from scene_decider.training.config import TrainConfig  # noqa: E402
from scene_decider.training.trainer import Trainer  # noqa: E402


def main(arch: str, k: int, mode: str) -> None:
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        ds = load_dataset(synthetic_dataset(Path(tmp) / "synthetic"))
        tr = Trainer(ds, TrainConfig(model=ModelConfig.paper(arch), steps=10 ** 6, threads=1), seeds=list(range(k)))
        update = tr.update
        if mode == "compile":
            update = torch.compile(tr.update, dynamic=True)
        elif mode == "compile_fwd":
            tr.online.forward = torch.compile(tr.online.forward, dynamic=True)
            tr.target.forward = torch.compile(tr.target.forward, dynamic=True)
        elif mode != "eager":
            raise SystemExit(f"mode must be eager, compile or compile_fwd, got {mode!r}")
        t0 = time.perf_counter()
        for i in range(30):
            update(*tr.batch(i))
        print(f"warm-up (incl. compilation) {time.perf_counter() - t0:.1f} s", flush=True)
        for rep in range(3):
            n, t0 = 400, time.perf_counter()
            for i in range(n):
                update(*tr.batch(100 + rep * n + i))
            dt = time.perf_counter() - t0
            print(f"{arch} K={k} {mode}: {n * k / dt:.0f} run-steps/s ({dt / n * 1e3:.2f} ms/step)", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
