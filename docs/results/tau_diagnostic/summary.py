"""Mean Q every 10k steps: the tau 1e-4 reruns (TensorBoard scalars of `scene-decider train`) beside the
paper experiment's tau 1e-3 runs of the same seeds and its stable seed 0 (Ray Tune's result.json); then
the same at equal tau x steps (the target network's time constants: tau 1e-4 at 10x the steps).

    .venv/bin/python docs/results/tau_diagnostic/summary.py RUNS_DIR EXPERIMENT_DIR
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def tb_mean_q(seed_dir: Path) -> dict[int, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[int, float] = {}
    for f in sorted((seed_dir / "tb").glob("events.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        if "train/mean_q" in acc.Tags().get("scalars", []):
            out.update({e.step: e.value for e in acc.Scalars("train/mean_q")})
    return out


def ray_mean_q(trial_dir: Path) -> dict[int, float]:
    path = trial_dir / "result.json"
    if not path.is_file():
        return {}
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return {int(r["step"]): float(r["mean_q"]) for r in rows if "step" in r and "mean_q" in r}


def nearest(series: dict[int, float], step: int) -> str:
    if not series:
        return "-"
    best = min(series, key=lambda s: abs(s - step))
    return f"{series[best]:.4g}" if abs(best - step) <= 5000 else "-"


def main() -> None:
    runs, exp = Path(sys.argv[1]), Path(sys.argv[2])
    seeds = (3, 6)
    new = {s: tb_mean_q(runs / f"seed-{s}") for s in seeds}
    old = {s: ray_mean_q(exp / f"graph_q_all_close-c00-seed{s}") for s in seeds}
    stable = ray_mean_q(exp / "graph_q_all_close-c00-seed0")  # a run that did not diverge, for scale
    last = max([max(v) for v in new.values() if v] + [0])
    print(f"mean Q of graph_q_all_close (Highway), tau 1e-4 ({runs}) vs tau 1e-3 ({exp}); 1 / (1 - gamma) = 100")
    print("| step | " + " | ".join(f"seed {s} tau 1e-4 | seed {s} tau 1e-3" for s in seeds)
          + " | seed 0 tau 1e-3 (stable) |")
    print("|---|" + "---|---|" * len(seeds) + "---|")
    for step in range(10_000, last + 1, 10_000):
        print(f"| {step:,} | " + " | ".join(f"{nearest(new[s], step)} | {nearest(old[s], step)}" for s in seeds)
              + f" | {nearest(stable, step)} |")
    # the target network's time constant is 1 / tau steps: compare at the same number of them (tau x steps)
    print()
    print("at the same tau x steps (target-network time constants): tau 1e-4 at 10x the steps of tau 1e-3")
    print("| tau x steps | " + " | ".join(f"seed {s} tau 1e-4 | seed {s} tau 1e-3" for s in seeds)
          + " | seed 0 tau 1e-3 (stable) |")
    print("|---|" + "---|---|" * len(seeds) + "---|")
    for k in range(5, last // 10_000 + 1, 5):
        print(f"| {k} | " + " | ".join(f"{nearest(new[s], k * 10_000)} | {nearest(old[s], k * 1_000)}" for s in seeds)
              + f" | {nearest(stable, k * 1_000)} |")
    for s in seeds:
        metrics = runs / f"seed-{s}" / "metrics.json"
        if metrics.is_file():
            m = json.loads(metrics.read_text())
            print(f"seed {s}: {m.get('steps', '?')} steps, training wall {m.get('train_wall_s', float('nan')):.0f} s")


if __name__ == "__main__":
    main()
