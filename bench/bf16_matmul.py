"""fp32 against bf16 (the CPU's AMX units) for the training step's batched matmul shapes, one thread
(docs/learning.md, "Against the goals").

    .venv/bin/python bench/bf16_matmul.py
"""
import time

import torch


def timed(f, n: int = 2000) -> float:
    for _ in range(50):
        f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    torch.set_num_threads(1)
    for b, m, k, n in [(2, 1056, 80, 80), (2, 1056, 20, 80), (8, 4224, 80, 80), (2, 64, 83, 100)]:
        a, w, bias = torch.randn(b, m, k), torch.randn(b, k, n), torch.randn(b, 1, n)
        ab, wb, bb = a.bfloat16(), w.bfloat16(), bias.bfloat16()
        f32 = timed(lambda x=(bias, a, w): torch.baddbmm(*x))
        bf = timed(lambda x=(bb, ab, wb): torch.baddbmm(*x))
        flop = 2 * b * m * k * n
        print(f"{b}x{m}x{k}x{n}: fp32 {f32:.1f} us ({flop / f32 / 1e3:.1f} GFLOP/s), "
              f"bf16 {bf:.1f} us ({flop / bf / 1e3:.1f} GFLOP/s)")


if __name__ == "__main__":
    main()
