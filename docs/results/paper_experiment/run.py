"""The paper's experiment over training runs (issue #13, item 2): every variant of both figures, the
paper's network sizes, several training seeds each, every run evaluated on the full protocol.

    nice -n 19 .venv/bin/python docs/results/paper_experiment/run.py            # run / resume all five
    .venv/bin/python docs/results/paper_experiment/run.py --status              # how far it got
    .venv/bin/python docs/results/paper_experiment/run.py --print-commands      # the commands it runs
    .venv/bin/python docs/results/paper_experiment/run.py --stash --report      # results so far -> the repo
    nice -n 19 .venv/bin/python docs/results/paper_experiment/run.py --ahead highway-paper-10seeds:deepsets:1

Five `scene-decider experiment` commands, one after the other (each resumes where it stopped: rerun
this script after an interruption, Ctrl-C or a killed session; finished trials are not run again,
a running one restarts from its trainer checkpoint, every 10,000 steps):

- highway-paper-10seeds: Graph-Q (all-close edges) and Deep Sets, seeds 0..9;
- fast_lanes-paper-10seeds: Deep Scene-Sets (shared), Deep Scene-Graphs and Deep Sets (vehicles only), seeds 0..9;
- fast_lanes-deepsets-all-lanes-10seeds: the paper's Fast Lanes Deep Sets (the vehicles + every lane's features
  in fixed slots, relative lane -3..3, zeros where no lane), seeds 0..9;
- highway-paper-5seeds: Graph-Q (agent-only edges), VBIN and Social-CNN, seeds 0..4;
- fast_lanes-paper-5seeds: Deep Scene-Sets separate and multiple rho, Deep Sets (closest lanes), seeds 0..4.

Recipe: the learning curves' (docs/results/learning_curves/run.py: batch 64, Adam 1e-4, gamma 0.99,
lane-change penalty 0.05, tau 1e-3) and STEPS steps per run, the budget chosen from the learning
curves (docs/results.md, "Learning curves (validation protocol)"). Evaluation: the full protocol (n = 30..90 in steps of 5,
20 scenarios each, 150 decisions, seeds 900000 + 100 n + k), the paper's setting (plain argmax, the
offline gate in shadow mode). Output: runs/experiments/<name>/ (experiment.json, runs/<trial>/ with
checkpoint, policy/, eval/, trial.json; trials.csv, results_all.csv and results.csv when an experiment
finishes). `scene-decider report runs/experiments/<name> ...` turns the results into tables.

`--stash` copies every finished evaluation of a run (eval/results.csv, eval/manifest.json; the run's
trial.json once the experiment has finished it; a manifest written before the evaluation recorded
seeds_in_process gets it from the run's policy metadata) into docs/results/paper_experiment/<name>/<run>/ (runs/ is not committed);
an evaluation the repository already holds (same start and finish) is kept as it is there, since
docs/results/restate_stopped_at_lane_end.py recounts the repository's copies (run it after a stash of
runs evaluated before 2026-12-15 21:30 UTC: the report reads their stopped time at lane ends as not measured), `--report`
writes the rule-based baselines (lc2013, keep, random rows of the committed full-protocol tables
docs/results/<scenario>/, same seeds) into baselines/ and the runs' training outcomes into runs.md, then
rebuilds docs/results.md from the stashed runs and the baselines (`bash docs/results/run.sh report`):
mean ± std over training runs per n and Welch t-tests over training runs, for the runs finished so far.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
STORAGE = REPO / "runs" / "experiments"
STEPS = 200_000
RECIPE = ["--configs", "paper", "--steps", str(STEPS), "--tau", "1e-3", "--gamma", "0.99",
          "--lane-change-penalty", "0.05", "--batch-size", "64", "--lr", "1e-4", "--checkpoint-every", "10000"]
EXPERIMENTS = [
    ("highway-paper-10seeds", "data/highway", ("graph_q_all_close", "deepsets"), "0..9"),
    ("fast_lanes-paper-10seeds", "data/fast_lanes", ("deep_scene_sets", "deep_scene_graphs", "deepsets"), "0..9"),
    # the paper's Fast Lanes Deep Sets (fixed representation of all lanes' features); fast_lanes-paper-10seeds'
    # deepsets sees no lanes (added 2026-12-15 when an audit found it; those runs stay, labelled as such)
    ("fast_lanes-deepsets-all-lanes-10seeds", "data/fast_lanes", ("deepsets_all_lanes",), "0..9"),
    ("highway-paper-5seeds", "data/highway", ("graph_q_agent_only", "vbin", "social_cnn"), "0..4"),
    ("fast_lanes-paper-5seeds", "data/fast_lanes",
     ("deep_scene_sets_separate", "deep_scene_sets_multi_rho", "deepsets_closest_lanes"), "0..4"),
]


def log(msg: str) -> None:
    print(f"[paper_experiment {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def command(name: str, dataset: str, variants, seeds: str, num_cpus: int) -> list[str]:
    return [str(REPO / ".venv" / "bin" / "scene-decider"), "experiment", "--dataset", str(REPO / dataset),
            "--variants", ",".join(variants), "--seeds", seeds, *RECIPE, "--name", name,
            "--storage", str(STORAGE), "--num-cpus", str(num_cpus)]


HERE = Path(__file__).resolve().parent
BASELINES = ("lc2013", "keep", "random")


def stash() -> int:
    """Copy each finished run's evaluation and trial record into the repository."""
    import shutil

    n = 0
    for name, *_ in EXPERIMENTS:
        for results in sorted((STORAGE / name / "runs").glob("*/eval/results.csv")):
            run = results.parent.parent
            manifest = json.loads((run / "eval" / "manifest.json").read_text())
            if "finished" not in manifest:  # an evaluation still running
                continue
            dst = HERE / name / run.name
            dst.mkdir(parents=True, exist_ok=True)
            if (run / "trial.json").is_file():  # runs evaluated by --ahead get theirs when the experiment takes over
                shutil.copy2(run / "trial.json", dst / "trial.json")
            if _same_evaluation(dst / "manifest.json", manifest):  # kept: the repository's copy may be restated
                n += 1
                continue
            shutil.copy2(run / "eval" / "results.csv", dst / "results.csv")
            pol = run / "policy" / "policy.json"
            meta = json.loads(pol.read_text()).get("metadata", {}) if pol.is_file() else {}
            for agent in manifest.get("agents", []):  # evaluations written before the field existed
                tr = agent.get("training") or {}
                if "seeds_in_process" not in tr and "seeds_in_process" in meta:
                    tr["seeds_in_process"] = meta["seeds_in_process"]
            (dst / "manifest.json").write_text(json.dumps(manifest, indent=2))
            n += 1
        if (STORAGE / name / "experiment.json").is_file():  # also for an experiment without a finished run yet
            (HERE / name).mkdir(parents=True, exist_ok=True)
            shutil.copy2(STORAGE / name / "experiment.json", HERE / name / "experiment.json")
    log(f"stashed {n} finished runs into {HERE}")
    return 0


def _same_evaluation(stashed_manifest: Path, manifest: dict) -> bool:
    """The repository already holds this evaluation (same start and finish): its copy is kept, since
    docs/results/restate_stopped_at_lane_end.py may have recounted it there (and not in runs/)."""
    if not stashed_manifest.is_file():
        return False
    try:
        have = json.loads(stashed_manifest.read_text())
    except (OSError, ValueError):
        return False
    return all(have.get(k) == manifest.get(k) and manifest.get(k) for k in ("started", "finished"))


def stashed_runs() -> list[Path]:
    """The stashed run directories (docs/results/paper_experiment/<experiment>/<run>/), not the baselines."""
    return sorted(d for d in HERE.glob("*/*") if (d / "results.csv").is_file() and d.parent.name != "baselines")


def q_bounds(train: dict) -> tuple[float, float]:
    """The range of discounted returns the rewards allow: a speed reward in [0, 1] minus the lane-change
    penalty, i.e. [-p_lc / (1 - gamma), 1 / (1 - gamma)]; a final mean Q outside it diverged."""
    gamma = train.get("gamma") or 0.99
    penalty = train.get("lane_change_penalty")
    penalty = 0.05 if penalty is None else penalty
    return -penalty / (1.0 - gamma), 1.0 / (1.0 - gamma)


def runs_table() -> str:
    """Markdown: every stashed run with its training outcome; a final mean Q outside the range of returns
    the rewards allow (:func:`q_bounds`) marks a run whose Q-values diverged."""
    import pandas as pd

    lines = ["## Training runs", "", "<!-- generated by docs/results/paper_experiment/run.py --report -->",
             "Every stashed run: its final training loss and mean Q (the trainer's last log record: one "
             "minibatch), whether the mean Q lies outside [-p_lc / (1 - gamma), 1 / (1 - gamma)] = [-5, 100], the "
             "discounted returns that rewards in [-p_lc, 1] allow (then its Q-values diverged), its training wall "
             "time and its full-protocol mean speed (all n, and at the largest n).",
             "", "| experiment | run | seed | steps | final loss | final mean Q | diverged | training [min] | "
             "mean speed [m/s] | at n = 90 [m/s] |", "|---|---|---|---|---|---|---|---|---|---|"]
    per_variant: dict[tuple[str, str], list[tuple[float, bool]]] = {}  # (experiment, variant) -> (top-n speed, diverged)
    for d in stashed_runs():
        m = json.loads((d / "manifest.json").read_text())
        tr = (m.get("agents") or [{}])[0].get("training", {})
        trial = json.loads((d / "trial.json").read_text()).get("metrics", {}) if (d / "trial.json").is_file() else {}
        df = pd.read_csv(d / "results.csv")
        lo, hi = q_bounds(tr)
        q, loss = trial.get("mean_q"), trial.get("loss")
        diverged = "-" if q is None else ("**yes**" if not lo <= q <= hi else "no")
        top = df[df["n_vehicles"] == df["n_vehicles"].max()]["mean_speed"].mean()
        lines.append(f"| {d.parent.name} | {d.name} | {tr.get('seed', '?')} | {tr.get('steps', '?'):,} | "
                     f"{'-' if loss is None else f'{loss:.3f}'} | {'-' if q is None else f'{q:.1f}'} | {diverged} | "
                     f"{(tr.get('wall_s') or 0) / 60:.1f} | {df['mean_speed'].mean():.3f} | {top:.3f} |")
        variant = (m.get("agents") or [{}])[0].get("group") or d.name  # the trial's variant (evaluate's group)
        per_variant.setdefault((d.parent.name, variant), []).append((float(top), diverged == "**yes**"))
    lines.append("")
    lines.append("(\"-\": a run evaluated by --ahead whose trial the experiment has not taken over yet; its loss and "
                 "mean Q are in its checkpoint.)")
    lines += ["", *posthoc_without_diverged(per_variant), "", *experiment_state()]
    return "\n".join(lines) + "\n"


def experiment_state() -> list[str]:
    """Markdown: how far each experiment got when the page was written (from the experiments' storage)."""
    out = ["### State of the experiment when this page was written", "",
           f"From `run.py --status` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; a run missing from the "
           "tables above has not finished yet (none is left out for its outcome):", ""]
    if not STORAGE.is_dir():
        return out + [f"- storage {STORAGE} not found: only the stashed runs above are known"]
    return out + [f"- {line}" for line in status_lines()]


def posthoc_without_diverged(per_variant: dict[tuple[str, str], list[tuple[float, bool]]]) -> list[str]:
    """Markdown: per variant the mean speed at the largest n over all its runs and over the runs that did not
    diverge, and Welch's t-test between the variants of one experiment on the latter. POST HOC: leaving out
    runs by their training outcome is not the paper's protocol; it shows how much the divergence decides."""
    from scipy.stats import ttest_ind

    out = ["### Post hoc: without the diverged runs", "",
           "Not the paper's protocol (runs are left out by their training outcome): mean speed at the largest n over "
           "all runs and over the runs whose Q-values did not diverge, and Welch's t-test between variants on the "
           "latter.", "", "| experiment | variant | runs | diverged | at the largest n, all runs [m/s] | "
           "without the diverged [m/s] |", "|---|---|---|---|---|---|"]
    def mean(xs: list[float]) -> str:
        return f"{sum(xs) / len(xs):.3f}" if xs else "-"

    for (exp, variant), rows in sorted(per_variant.items()):
        stable = [t for t, div in rows if not div]
        out.append(f"| {exp} | {variant} | {len(rows)} | {len(rows) - len(stable)} | {mean([t for t, _ in rows])} | "
                   f"{mean(stable)} |")
    out.append("")
    by_exp: dict[str, list[str]] = {}
    for exp, variant in per_variant:
        by_exp.setdefault(exp, []).append(variant)
    for exp, variants in sorted(by_exp.items()):
        for i, a in enumerate(sorted(variants)):
            for b in sorted(variants)[i + 1:]:
                xa = [t for t, div in per_variant[(exp, a)] if not div]
                xb = [t for t, div in per_variant[(exp, b)] if not div]
                if len(xa) >= 2 and len(xb) >= 2:
                    res = ttest_ind(xa, xb, equal_var=False)
                    out.append(f"- {exp}: {a} vs {b} without the diverged runs: {mean(xa)} vs {mean(xb)} m/s "
                               f"({len(xa)} vs {len(xb)} runs), Welch p = {res.pvalue:.2g}")
    return out


def report() -> int:
    """The rule-based baselines' tables and runs.md, then both results pages (docs/results/run.sh report):
    docs/results.md is the report over the stashed runs and the baselines."""
    import pandas as pd

    if not stashed_runs():
        raise SystemExit("run.py --report: nothing stashed yet (run.py --stash)")
    for scenario in ("highway", "fast_lanes"):
        src = REPO / "docs" / "results" / scenario
        df = pd.read_csv(src / "results.csv")
        manifest = json.loads((src / "manifest.json").read_text())
        manifest["agents"] = [a for a in manifest["agents"] if a.get("group") in BASELINES]
        manifest["derived_from"] = f"docs/results/{scenario} (the rows of {', '.join(BASELINES)} only)"
        out = HERE / "baselines" / scenario
        out.mkdir(parents=True, exist_ok=True)
        df[df["group"].isin(BASELINES)].to_csv(out / "results.csv", index=False)
        (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    (HERE / "runs.md").write_text(runs_table())
    log("docs/results/run.sh report (docs/results.md: the stashed runs and the baselines)")
    return subprocess.call(["bash", str(REPO / "docs" / "results" / "run.sh"), "report"], cwd=REPO)


def run_ahead(spec: str) -> int:
    """Train and evaluate one variant's runs of an experiment now, outside Ray, into their run
    directories (the experiment's own Trainer call, configuration, seeds, grouping and evaluation), so
    that results for a comparison exist before the experiment's queue reaches them; when it does,
    its trial resumes at the budget (nothing left to train) and finds the evaluation done (same
    protocol, same weights: evaluate() resumes). Groups the experiment has started (trial_state.json)
    or finished are skipped. ``spec``: NAME:VARIANT, optionally :N for the first N groups only."""
    from scene_decider.dataset import load_dataset
    from scene_decider.evaluation.experiment import group_trials, save_and_evaluate_run
    from scene_decider.training.config import TrainConfig
    from scene_decider.training.trainer import Trainer

    parts = spec.split(":")
    if len(parts) not in (2, 3) or (len(parts) == 3 and not parts[2].isdigit()):
        raise SystemExit(f"run.py --ahead: expected NAME:VARIANT or NAME:VARIANT:N, got {spec!r}")
    name, variant, *limit = parts
    spec_path = STORAGE / name / "experiment.json"
    if not spec_path.is_file():
        raise SystemExit(f"run.py --ahead: {spec_path} does not exist (start the experiment, or its --dry-run, first)")
    exp = json.loads(spec_path.read_text())
    groups = group_trials([t for t in exp["trials"] if t["variant"] == variant])
    if not groups:
        raise SystemExit(f"run.py --ahead: experiment {name} has no runs of variant {variant!r}")
    ds = None
    for g in groups[:int(limit[0]) if limit else None]:
        runs = g.get("runs", [g])
        outs = [STORAGE / name / "runs" / r["name"] for r in runs]
        if any((o / "trial_state.json").exists() or (o / "trial.json").exists() for o in outs):
            log(f"{g['name']}: started or finished by the experiment, skipped")
            continue
        ds = ds or load_dataset(exp["config"]["dataset"])
        tc = TrainConfig.from_dict(runs[0]["train_config"])
        trainer = Trainer(ds, tc, seeds=[r["seed"] for r in runs], out_dirs=outs, resume=True)
        log(f"{g['name']}: training {len(runs)} seed(s) from step {trainer.step:,} to {tc.steps:,}")
        trainer.train(progress=False)
        if trainer.step < tc.steps:  # Ctrl-C / SIGINT: the checkpoint is written; no policy, no evaluation
            log(f"{g['name']}: interrupted at step {trainer.step:,}; rerun --ahead to continue")
            return 130
        for k, (r, o) in enumerate(zip(runs, outs)):
            save_and_evaluate_run(trainer, k, r, o, exp["config"])
            log(f"{r['name']}: trained and evaluated (the experiment's trial will find both done)")
    return 0


def status_lines() -> list[str]:
    """Per experiment: finished runs / all runs, the step of every run that has a checkpoint, the rest pending."""
    from scene_decider.training.trainer import read_checkpoint_step

    lines = []
    for name, _, variants, seeds in EXPERIMENTS:
        exp = STORAGE / name / "experiment.json"
        if not exp.is_file():
            lines.append(f"{name}: not started ({', '.join(variants)}; seeds {seeds})")
            continue
        trials = json.loads(exp.read_text()).get("trials", [])
        done, partial, pending = 0, [], []
        for t in trials:
            d = STORAGE / name / "runs" / t["name"]
            if (d / "trial.json").is_file():
                done += 1
            elif (d / "checkpoint.pt").is_file():
                partial.append(f"{t['name']} {read_checkpoint_step(d):,}")
            else:
                pending.append(t["name"])
        lines.append(f"{name}: {done}/{len(trials)} runs finished"
                     + (f"; in progress: {', '.join(partial)}" if partial else "")
                     + (f"; pending: {', '.join(pending)}" if pending else ""))
    return lines


def status() -> int:
    """Print :func:`status_lines`."""
    print("\n".join(status_lines()))
    return 0


def _with_malloc_tunables() -> dict:
    """This environment plus the trainer's glibc malloc tunables (training/parallel.py; read by glibc at
    process start, so they must be in the environment of the training processes: Ray's workers inherit
    the experiment driver's)."""
    from scene_decider.training.parallel import MALLOC_TUNABLES

    return dict(os.environ, GLIBC_TUNABLES=MALLOC_TUNABLES)


def main(argv=None) -> int:
    global STORAGE
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--status", action="store_true", help="print how far every experiment got")
    p.add_argument("--print-commands", action="store_true", help="print the five commands and exit")
    p.add_argument("--only", choices=[e[0] for e in EXPERIMENTS], action="append",
                   help="run only this experiment (repeatable)")
    p.add_argument("--num-cpus", type=int, default=2, help="trials at a time (one CPU each)")
    p.add_argument("--storage", type=Path, default=STORAGE,
                   help="experiments root (default: runs/experiments of this checkout)")
    p.add_argument("--ahead", metavar="NAME:VARIANT[:N]",
                   help="train + evaluate that variant's runs now, outside Ray, ahead of the experiment's queue")
    p.add_argument("--stash", action="store_true", help="copy finished runs' evaluations into the repository")
    p.add_argument("--report", action="store_true", help="rebuild docs/results.md from the stashed runs")
    ns = p.parse_args(argv)
    STORAGE = ns.storage.resolve()
    if ns.status:
        return status()
    if ns.ahead:
        env = _with_malloc_tunables()
        if os.environ.get("GLIBC_TUNABLES") != env["GLIBC_TUNABLES"]:  # this process trains: restart with them
            os.execve(sys.executable, [sys.executable, *sys.argv], env)
        return run_ahead(ns.ahead)
    if ns.stash or ns.report:
        return (stash() if ns.stash else 0) or (report() if ns.report else 0)
    for name, dataset, variants, seeds in EXPERIMENTS:
        if ns.only and name not in ns.only:
            continue
        cmd = command(name, dataset, variants, seeds, ns.num_cpus)
        if ns.print_commands:
            print(" ".join(cmd))
            continue
        log(f"{name}: {' '.join(cmd)}")
        rc = subprocess.call(cmd, cwd=REPO, env=_with_malloc_tunables())
        log(f"{name}: exit {rc}")
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
