"""Learning curves (issue #13, step 1): seeds per architecture, a policy snapshot every 50k steps,
each snapshot evaluated on a reduced *validation* protocol whose seeds are disjoint from the full
evaluation protocol's (docs/evaluation.md: 900000 + 100 n + k) and from the training data's.

    nice -n 19 .venv/bin/python docs/results/learning_curves/run.py --curve deepscene_q
    nice -n 19 .venv/bin/python docs/results/learning_curves/run.py --curve graph_q
    .venv/bin/python docs/results/learning_curves/run.py --plot      # table + figure from the CSVs

Each curve is one `scene-decider train --snapshot-every 50000` process (its seeds stacked in it,
the K-seed trainer) plus this script's evaluator, which polls for new snapshots and evaluates each
once on 2 worker processes. Resumable: a rerun continues every seed from its checkpoint (the trainer
resumes exactly) and evaluates only snapshots that have no rows yet. Output:

- runs/learning_curves/<curve>/seed-<k>/      the training runs (checkpoint.pt, metrics.json with
  the cumulative training wall time, policy/, snapshots/step_<S>/)
- runs/learning_curves/<curve>/train.log      the trainer's log
- docs/results/learning_curves/<curve>.csv    one row per (seed, step, validation episode)
- docs/results/learning_curves/checkpoints/<curve>/seed-<k>/  the trainer checkpoints kept in the
  repository between sessions (runs/ is not committed): `--stash` copies them there from runs/
  (stop the trainer with Ctrl-C first: it checkpoints on SIGINT); a run without a checkpoint in
  runs/ starts from the stashed one.

Recipe: the shipped policies' (batch 64, Adam 1e-4, gamma 0.99, lane-change penalty 0.05, tau 1e-3;
docs/learning.md). Validation protocol: n = 30, 60, 90, 4 scenarios each, 150 decisions (300 s),
seeds VALIDATION_SEED_BASE + 100 n + k, the offline gate in shadow mode (the paper's setting).
"""
from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from scene_decider.evaluation.protocol import VALIDATION_SEED_BASE  # 700000 + 100 n + k

REPO = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent
RUNS = REPO / "runs" / "learning_curves"
N_LEVELS = (30, 60, 90)
SCENARIOS_PER_LEVEL = 4
EPISODE_STEPS = 150
SNAPSHOT_EVERY = 50_000
RECIPE = ["--tau", "1e-3", "--gamma", "0.99", "--lane-change-penalty", "0.05", "--batch-size", "64",
          "--lr", "1e-4", "--checkpoint-every", "10000", "--log-every", "2000"]
CURVES = {
    "deepscene_q": {"dataset": "data/fast_lanes", "scenario": "fast_lanes", "group": "deep_scene_sets",
                    "args": ["--arch", "scene_sets", "--vehicle-features", "4"]},
    "graph_q": {"dataset": "data/highway", "scenario": "highway", "group": "graph_q_all",
                "args": ["--arch", "gcn", "--vehicle-features", "3", "--edges", "all_close"]},
}
COLUMNS = ["curve", "training_seed", "step", "n_vehicles", "scenario_index", "seed", "mean_speed",
           "lane_change_requests", "lane_changes", "refused_lane_changes", "gate_rejections", "collisions",
           "fast_lane_share"]


def log(msg: str) -> None:
    print(f"[learning_curves {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def done_rows(path: Path) -> set[tuple[int, int]]:
    if not path.is_file():
        return set()
    with path.open() as f:
        return {(int(r["training_seed"]), int(r["step"])) for r in csv.DictReader(f)}


def _episode(args) -> dict:
    policy_dir, scenario, n, k, group = args
    from scene_decider.evaluation.protocol import EvaluationScenario
    from scene_decider.evaluation.runner import AgentSpec, run_episode

    spec = EvaluationScenario(scenario, n, k, VALIDATION_SEED_BASE + 100 * n + k)
    return run_episode(AgentSpec.policy(str(policy_dir), group=group), spec, EPISODE_STEPS, gate="shadow")


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def evaluate_snapshot(curve: str, seed: int, step: int, policy_dir: Path, pool) -> None:
    c = CURVES[curve]
    tasks = [(policy_dir, c["scenario"], n, k, c["group"]) for n in N_LEVELS for k in range(SCENARIOS_PER_LEVEL)]
    t0 = time.perf_counter()
    rows = pool.map(_episode, tasks)
    out = HERE / f"{curve}.csv"
    new = not out.is_file()
    with out.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({"curve": curve, "training_seed": seed, "step": step, "n_vehicles": r["n_vehicles"],
                        "scenario_index": r["scenario_index"], "seed": r["seed"],
                        **{k: r[k] for k in COLUMNS[6:]}})
    speeds = [r["mean_speed"] for r in rows]
    log(f"{curve} seed {seed} step {step}: validation mean speed {sum(speeds) / len(speeds):.3f} m/s "
        f"({len(rows)} episodes, {time.perf_counter() - t0:.0f} s)")


def start_training(curve: str, seeds: list[int], until: int, log_path: Path) -> subprocess.Popen:
    c = CURVES[curve]
    cmd = [str(REPO / ".venv" / "bin" / "scene-decider"), "train", "--dataset", str(REPO / c["dataset"]), *c["args"],
           *RECIPE, "--steps", str(until), "--seeds", ",".join(map(str, seeds)),
           "--seeds-per-process", str(len(seeds)), "--processes", "1", "--snapshot-every", str(SNAPSHOT_EVERY),
           "--out", str(RUNS / curve), "--no-progress"]
    log(f"{curve}: {' '.join(cmd)}")  # the trainer sets the malloc tunables for its workers (training/parallel.py)
    return subprocess.Popen(cmd, cwd=REPO, stdout=log_path.open("a"), stderr=subprocess.STDOUT)


STASH = HERE / "checkpoints"
STASHED_FILES = ("checkpoint.pt", "metrics.json")


def stash(curve: str, seeds: list[int]) -> None:
    """Copy each seed's checkpoint (and metrics with the cumulative training time) from runs/ into the repository."""
    for s in seeds:
        src, dst = RUNS / curve / f"seed-{s}", STASH / curve / f"seed-{s}"
        if not (src / "checkpoint.pt").is_file():
            raise SystemExit(f"run.py --stash: {src / 'checkpoint.pt'} does not exist")
        dst.mkdir(parents=True, exist_ok=True)
        for name in STASHED_FILES:
            shutil.copy2(src / name, dst / name)
        log(f"{curve} seed {s}: stashed {src} -> {dst}")


def unstash(curve: str, seeds: list[int]) -> None:
    """Start a seed that has no checkpoint in runs/ from its stashed one (a fresh checkout)."""
    for s in seeds:
        src, dst = STASH / curve / f"seed-{s}", RUNS / curve / f"seed-{s}"
        if (src / "checkpoint.pt").is_file() and not (dst / "checkpoint.pt").exists():
            dst.mkdir(parents=True, exist_ok=True)
            for name in STASHED_FILES:
                shutil.copy2(src / name, dst / name)
            log(f"{curve} seed {s}: resuming from the stashed checkpoint {src}")


def run_curve(curve: str, seeds: list[int], until: int, poll_s: float = 60.0) -> None:
    c = CURVES[curve]
    while not _complete(REPO / c["dataset"]):
        log(f"waiting for dataset {c['dataset']}")
        time.sleep(60)
    (RUNS / curve).mkdir(parents=True, exist_ok=True)
    unstash(curve, seeds)
    trainer = start_training(curve, seeds, until, RUNS / curve / "train.log")
    ctx = mp.get_context("spawn")
    with ctx.Pool(2, initializer=_init_worker) as pool:
        while True:
            finished = trainer.poll() is not None
            have = done_rows(HERE / f"{curve}.csv")
            for s in seeds:
                snaps = sorted((RUNS / curve / f"seed-{s}" / "snapshots").glob("step_*"),
                               key=lambda p: int(p.name.split("_")[1]))
                for snap in snaps:
                    step = int(snap.name.split("_")[1])
                    if (s, step) not in have and (snap / "policy.json").is_file():
                        evaluate_snapshot(curve, s, step, snap, pool)
            if finished:
                log(f"{curve}: trainer exited with {trainer.returncode}")
                return
            time.sleep(poll_s)


def _complete(dataset: Path) -> bool:
    """The dataset's manifest says its collection finished."""
    try:
        m = json.loads((dataset / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return bool(m.get("complete", m.get("transitions", 0) >= 500_000))


def _share(x: float) -> str:
    """A share as a percentage; '-' where the scenario has no fast lanes (NaN)."""
    return "-" if x != x else f"{x:.1%}"


def plateau_step(means) -> int | None:
    """The first step after which the mean never improves by 1 % or more (None: still improving).

    ``means``: mean speed over seeds by step (ascending). The last step does not count: nothing
    after it is measured.
    """
    steps, values = list(means.index), list(means.values)
    for i in range(len(steps) - 1):
        if max(values[i + 1:]) < 1.01 * values[i]:
            return int(steps[i])
    return None


def plateau_text(means) -> str:
    s = plateau_step(means)
    if s is None:
        return (f"1 % rule: not reached: the mean over seeds still improved by 1 % or more up to the last "
                f"snapshot ({int(means.index[-1]):,} steps).")
    return f"1 % rule: {s:,} steps (no later snapshot up to {int(means.index[-1]):,} is 1 % better)."


def plot() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    lines = []
    for curve in CURVES:
        path = HERE / f"{curve}.csv"
        if not path.is_file():
            continue
        df = pd.read_csv(path)
        df["refused_share"] = df.refused_lane_changes / df.lane_change_requests.where(df.lane_change_requests > 0)
        per_seed = df.groupby(["step", "training_seed"]).agg(
            mean_speed=("mean_speed", "mean"), refused=("refused_share", "mean"),
            fast=("fast_lane_share", "mean")).reset_index()
        agg = per_seed.groupby("step").agg(["mean", "std", "count"])
        for ax, col, label in zip(axes, ("mean_speed", "refused", "fast"),
                                  ("mean speed [m/s]", "refused share of requests", "fast-lane share")):
            if agg[col]["mean"].notna().any():
                ax.errorbar(agg.index, agg[col]["mean"], yerr=agg[col]["std"].fillna(0), label=curve, capsize=2)
            ax.set_xlabel("training steps")
            ax.set_title(label)
        lines.append(f"\n### {curve}\n\n| step | seeds | mean speed [m/s] (mean ± std over seeds) | refused share | fast-lane share |\n|---|---|---|---|---|")
        for step, r in agg.iterrows():
            lines.append(f"| {step:,} | {int(r['mean_speed']['count'])} | {r['mean_speed']['mean']:.3f} ± "
                         f"{(r['mean_speed']['std'] if r['mean_speed']['count'] > 1 else float('nan')):.3f} | "
                         f"{r['refused']['mean']:.1%} | {_share(r['fast']['mean'])} |")
        lines.append("\n" + plateau_text(agg["mean_speed"]["mean"][agg["mean_speed"]["count"] == agg["mean_speed"]["count"].max()]))
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(REPO / "docs" / "figures" / "learning_curves.png", dpi=110)
    head = ("## Learning curves (validation protocol)\n\n"
            "<!-- generated by docs/results/learning_curves/run.py --plot -->\n"
            f"Validation protocol: n = {', '.join(map(str, N_LEVELS))}, {SCENARIOS_PER_LEVEL} scenarios each, "
            f"{EPISODE_STEPS} decisions, seeds {VALIDATION_SEED_BASE} + 100 n + k; per training seed the mean over "
            "its episodes, then mean ± std over the training seeds. The 1 % rule (issue #13): the first snapshot "
            "after which the mean over seeds never improves by 1 % or more.\n\n"
            "![Learning curves](figures/learning_curves.png)\n")
    (HERE / "table.md").write_text(head + "\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--curve", choices=sorted(CURVES))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--until-steps", type=int, default=1_250_000)
    p.add_argument("--plot", action="store_true", help="write table.md and docs/figures/learning_curves.png")
    p.add_argument("--stash", action="store_true",
                   help="copy the curve's checkpoints from runs/ into docs/results/learning_curves/checkpoints/")
    ns = p.parse_args(argv)
    if ns.plot:
        plot()
        return 0
    if ns.stash:
        if ns.curve is None:
            p.error("--stash needs --curve")
        stash(ns.curve, ns.seeds)
        return 0
    if ns.curve is None:
        p.error("--curve or --plot is required")
    run_curve(ns.curve, ns.seeds, ns.until_steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
