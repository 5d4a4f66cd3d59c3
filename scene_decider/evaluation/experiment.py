"""`scene-decider experiment`: network variants x seeds x hyperparameter configurations on Ray Tune.

Every trial trains one network offline with the clipped double-Q trainer
(:func:`scene_decider.training.Trainer`), saves its policy, and (unless ``--no-eval``) evaluates it on
the evaluation protocol with :mod:`scene_decider.evaluation.runner`. Trials run on a local Ray
(``ray.init(num_cpus=...)``) by default, or on an existing cluster with ``--address`` (then
``--storage`` must be a filesystem all nodes share).

Configurations (``--configs``):

- ``search`` (default): random search, ``--samples`` (20, method.md) draws per variant from method.md's
  space (:func:`scene_decider.models.config.sample_config`, with the variant's defining fields forced,
  see :mod:`.groups`), each trained with every seed of ``--seeds``; draws are seeded by
  ``--search-seed`` and the variant name, so the trial list is the same every time the command runs.
- ``paper``: the paper's sizes (method.md, Networks) only.
- ``best:<experiment dir>``: the best configuration per variant of a finished search (highest mean
  evaluation speed, averaged over its seeds), e.g. trained with ten seeds for the paper's
  mean/std over 10 training runs.

On disk, under ``<storage>/<name>/``::

    experiment.json      the command's configuration and the full trial list
    (Ray Tune state)     experiment_state-*.json, tuner.pkl, one folder per trial
    runs/<trial>/        checkpoint.pt (the trainer's resumable checkpoint), policy/, eval/ (results
                         table + manifest of the trial's evaluation), trial.json (done marker)
    trials.csv           one row per finished trial: variant, sample, seed, config, loss, wall time,
                         evaluation mean speed
    results_all.csv      the evaluation rows of every finished trial (results table format)
    results.csv + manifest.json   the rows of each variant's best configuration (all its seeds):
                         the input of ``scene-decider report``

Resuming: running the same command again restores the Tune experiment
(``Tuner.restore(..., resume_errored=True)``): finished trials are not run again, trials that were
running when the experiment was interrupted (Ctrl-C, a lost node) restart from their trainer
checkpoint, errored trials are retried. A command whose trial list differs from the stored one is
refused (choose a new ``--name``).

Exit status: 0 when every trial finished, 130 when interrupted before (rerun to resume), 2 for a bad
option, dataset, stored experiment or ``--storage`` path (one line), 3 when trials errored: one line
per errored trial on stderr (its name and error), after the finished trials' tables are written.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

log = logging.getLogger(__name__)

#: the variants of the paper's figures, per scenario
PAPER_VARIANTS: dict[str, tuple[str, ...]] = {
    "highway": ("graph_q_all_close", "graph_q_agent_only", "deepsets", "vbin", "social_cnn"),
    "fast_lanes": ("deep_scene_sets", "deep_scene_sets_separate", "deep_scene_sets_multi_rho",
                   "deep_scene_graphs", "deepsets_all_lanes", "deepsets_closest_lanes"),
}
EXPERIMENT_FILE = "experiment.json"
#: TrainConfig fields the experiment sets itself (Ray gives every trial one CPU thread)
TRAIN_NOT_OPTIONS = ("threads",)
TRIAL_DONE = "trial.json"
#: exit status of ``scene-decider experiment`` when trials errored (the finished ones' tables are written)
EXIT_TRIALS_ERRORED = 3


class ExperimentError(ValueError):
    """The experiment's configuration is invalid or clashes with what is stored on disk."""


class TrialError(RuntimeError):
    """A trial failed for a reason stated in one line (the run directory and why)."""


@dataclass(frozen=True)
class ExperimentConfig:
    """What ``scene-decider experiment`` runs; see the module docstring."""

    dataset: str  # offline dataset directory (scene_decider.dataset)
    scenario: str  # "highway" or "fast_lanes" (evaluation environment, default features)
    variants: tuple[str, ...]  # groups of scene_decider.evaluation.groups.VARIANTS
    seeds: tuple[int, ...] = (0,)  # training seeds of every configuration
    configs: str = "search"  # "search", "paper" or "best:<experiment dir>"
    samples: int = 20  # random-search draws per variant
    search_seed: int = 0
    vehicle_features: int | None = None  # 3 (Highway) or 4 (Fast Lanes); None: by scenario
    train: dict = field(default_factory=dict)  # TrainConfig fields other than model and seed
    evaluation: dict | None = None  # EvaluationProtocol.to_dict() of each trial's evaluation; None: none
    name: str = "experiment"
    storage: str = "experiments"  # Tune storage_path (absolute after resolve())
    report_every: int = 5_000  # [steps] between progress reports to Tune

    def resolve(self) -> "ExperimentConfig":
        return dataclasses.replace(self, dataset=str(Path(self.dataset).resolve()),
                                   storage=str(Path(self.storage).resolve()))

    @property
    def path(self) -> Path:
        return Path(self.storage) / self.name


def _variant_rng(search_seed: int, variant: str):
    import numpy as np

    digest = int.from_bytes(hashlib.sha256(variant.encode()).digest()[:8], "little")
    return np.random.default_rng([search_seed, digest])


def model_configs(cfg: ExperimentConfig, variant: str) -> list[dict]:
    """The model configurations (ModelConfig.to_dict()) of one variant under ``cfg.configs``."""
    from scene_decider.evaluation.groups import VARIANTS, apply_variant
    from scene_decider.models.config import ModelConfig, sample_config

    if variant not in VARIANTS:
        raise ExperimentError(f"unknown variant {variant!r}; choose from {sorted(VARIANTS)}")
    arch = VARIANTS[variant][0]
    vf = cfg.vehicle_features or (3 if cfg.scenario == "highway" else 4)
    if cfg.configs == "paper":
        return [apply_variant(variant, ModelConfig.paper(arch, vehicle_features=vf)).to_dict()]
    if cfg.configs == "search":
        rng = _variant_rng(cfg.search_seed, variant)
        out = []
        for _ in range(cfg.samples):
            out.append(apply_variant(variant, sample_config(arch, rng, vehicle_features=vf)).to_dict())
        return out
    if cfg.configs.startswith("best:"):
        best = best_configs(Path(cfg.configs[5:]))
        if variant not in best:
            raise ExperimentError(f"{Path(cfg.configs[5:]) / 'trials.csv'}: no evaluated trial of variant {variant!r} "
                                  f"(it has {sorted(best)})")
        return [best[variant]]
    raise ExperimentError(f"--configs must be 'search', 'paper' or 'best:<dir>', got {cfg.configs!r}")


def trial_list(cfg: ExperimentConfig) -> list[dict]:
    """Every trial of the experiment, in a fixed order (one dict per trial, JSON-serializable)."""
    from scene_decider.models.config import ModelConfig
    from scene_decider.training.config import TrainConfig

    trials = []
    for variant in cfg.variants:
        for c, model in enumerate(model_configs(cfg, variant)):
            for seed in cfg.seeds:
                tc = TrainConfig(model=ModelConfig.from_dict(model), seed=seed, **cfg.train)
                trials.append({"name": f"{variant}-c{c:02d}-seed{seed}", "variant": variant, "sample": c,
                               "seed": seed, "train_config": tc.to_dict()})
    names = [t["name"] for t in trials]
    if len(set(names)) != len(names):
        raise ExperimentError("duplicate trials: a variant or seed is listed twice")
    return trials


def best_configs(experiment_dir: Path) -> dict[str, dict]:
    """variant -> model config of its best sample in a finished experiment (mean eval speed over seeds)."""
    import pandas as pd

    path = Path(experiment_dir) / "trials.csv"
    if not path.exists():
        raise ExperimentError(f"{path}: no trials table (has the search experiment finished?)")
    try:
        df = pd.read_csv(path)
    except Exception as exc:  # pandas' EmptyDataError / ParserError, UnicodeDecodeError, OSError
        raise ExperimentError(f"{path}: cannot read the trials table: {exc}") from None
    if "eval_mean_speed" not in df or df["eval_mean_speed"].isna().all():
        raise ExperimentError(f"{path}: the trials were not evaluated (column eval_mean_speed), "
                              "so no best configuration can be chosen")
    missing = [c for c in ("variant", "sample", "model_config") if c not in df]
    if missing:
        raise ExperimentError(f"{path}: not a trials table of scene-decider experiment (missing columns {missing})")
    out = {}
    for variant, part in df.groupby("variant"):
        score = part.groupby("sample")["eval_mean_speed"].mean()
        if score.isna().all():
            continue  # a variant none of whose trials was evaluated: not chosen from
        best = int(score.idxmax())
        try:
            config = json.loads(part[part["sample"] == best]["model_config"].iloc[0])
        except (TypeError, json.JSONDecodeError) as exc:
            raise ExperimentError(f"{path}: model_config of {variant} sample {best} is not JSON: {exc}") from None
        if not isinstance(config, dict):
            raise ExperimentError(f"{path}: model_config of {variant} sample {best} is not a JSON object")
        out[str(variant)] = config
    return out


# -------------------------------------------------------------------------------------- the trial


def run_trial(config: dict) -> None:
    """Ray Tune trainable: train one network's seeds (resuming their checkpoints), save, evaluate, report.

    ``config["trial"]`` is one run of :func:`trial_list` or a group ``{"name", "runs": [run, ...]}`` of
    runs that differ only in their seed, trained stacked in one process (:func:`group_trials`).
    """
    from ray import tune

    from scene_decider.dataset import load_dataset
    from scene_decider.training.config import TrainConfig
    from scene_decider.training.trainer import Trainer

    t, exp = config["trial"], config["experiment"]
    runs = t.get("runs", [t])
    outs = [Path(exp["storage"]) / exp["name"] / "runs" / r["name"] for r in runs]
    states = []
    for out in outs:
        out.mkdir(parents=True, exist_ok=True)
        state_path = out / "trial_state.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {"attempts": 0}
        state["attempts"] += 1
        state_path.write_text(json.dumps(state))
        states.append(state)
    tc = TrainConfig.from_dict(runs[0]["train_config"])
    dataset = load_dataset(exp["dataset"])
    with failed_writes_named(outs):
        trainer = Trainer(dataset, tc, seeds=[r["seed"] for r in runs], out_dirs=outs,
                          resume=True, device=exp.get("device", "cpu"))
    report_every = max(1, int(exp.get("report_every", 5000)))
    while trainer.step < tc.steps:
        with failed_writes_named(outs):
            m = trainer.train(steps=min(tc.steps, (trainer.step // report_every + 1) * report_every),
                              progress=False, catch_sigint=False)
        if trainer.step < tc.steps:
            tune.report({"step": trainer.step, "loss": m["final_loss"], "mean_q": m["final_mean_q"]})
    with failed_writes_named(outs):
        metrics = [_finish_run(trainer, k, r, out, st["attempts"], exp) for k, (r, out, st) in
                   enumerate(zip(runs, outs, states))]
    tune.report({**metrics[0], "done": True})


@contextlib.contextmanager
def failed_writes_named(outs: Sequence[Path]):
    """Turn an OSError or RuntimeError of the trainer (a checkpoint or policy write on a full disk or a
    read-only storage; torch.save's own error) into a TrialError whose one line says where and why."""
    try:
        yield
    except (OSError, RuntimeError) as exc:
        raise TrialError(write_failure(exc, outs)) from exc


def write_failure(exc: BaseException, outs: Sequence[Path]) -> str:
    """One line for an OSError or RuntimeError raised while a trial trained or saved: the file (or the run
    directories) and the reason, with the free space of their file system when it is nearly full (torch.save
    reports a full disk as ``RuntimeError: ... unexpected pos``, naming neither the file nor the reason)."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ", ".join(map(str, outs))
        why = exc.strerror
    else:  # torch.save names no file: the checkpoint it was writing is the temporary file it left
        tmps = [str(p) for out in outs for p in Path(out).glob("checkpoint.pt.tmp")]
        where = ", ".join(tmps or map(str, outs))
        why = one_line(f"{type(exc).__name__}: {exc}")
    sizes = [p.stat().st_size for out in outs for p in Path(out).glob("checkpoint.pt*") if p.is_file()]
    return f"{where}: {why}{free_space_note(outs[0], max([0] + sizes))}"


def free_space_note(path: Path, needed: int = 0) -> str:
    """' (the file system holds N bytes free: ...)' when ``path``'s file system has less than 1 MiB or twice
    ``needed`` bytes free; '' otherwise (or when that cannot be read)."""
    try:
        free = shutil.disk_usage(path).free
    except OSError:
        return ""
    if free < max(1 << 20, 2 * needed):
        return f" (the file system holds {free} bytes free: no space left on the device?)"
    return ""


def one_line(text: str, limit: int = 400) -> str:
    """``text`` on one line (whitespace runs collapsed), cut to ``limit`` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _finish_run(trainer, k: int, run: dict, out: Path, attempts: int, exp: dict) -> dict:
    """Save run k's policy, evaluate it, write its done marker; returns its metrics."""
    metrics = {**save_and_evaluate_run(trainer, k, run, out, exp), "attempts": attempts}
    (out / TRIAL_DONE).write_text(json.dumps({**run, "metrics": metrics}, indent=2, default=str))
    return metrics


def save_and_evaluate_run(trainer, k: int, run: dict, out: Path, exp: dict) -> dict:
    """Save run k's policy into ``out/policy`` and evaluate it on ``exp["evaluation"]`` into ``out/eval``
    (resumes); returns its metrics. No done marker: a caller outside the experiment (e.g.
    docs/results/paper_experiment/run.py --ahead) leaves the run to the experiment's trial, which
    then finds both done. ``exp``: the experiment's config (name, dataset, evaluation)."""
    wall = trainer.train_wall_s[k]
    policy_dir = trainer.save_policy(out / "policy", {
        "group": run["variant"], "experiment": exp["name"], "trial": run["name"], "sample": run["sample"],
        "train_wall_s": wall,  # the machine: save_policy records it
        "dataset_path": exp["dataset"]}, k)
    last = trainer.histories[k][-1] if trainer.histories[k] else (trainer._last_log[k] or {})
    metrics = {"step": trainer.step, "loss": last.get("loss"), "mean_q": last.get("mean_q"),
               "train_wall_s": wall, "seeds_in_process": trainer.k}
    if exp.get("evaluation"):
        from scene_decider.evaluation.protocol import EvaluationProtocol
        from scene_decider.evaluation.runner import AgentSpec, evaluate

        proto = EvaluationProtocol.from_dict(exp["evaluation"])
        agent = AgentSpec.policy(str(policy_dir), group=run["variant"], training_run=run["name"])
        df = evaluate([agent], proto, out / "eval", workers=1, progress=False)
        metrics["eval_mean_speed"] = float(df["mean_speed"].mean())
        top = df[df["n_vehicles"] == df["n_vehicles"].max()]
        metrics["eval_mean_speed_top_n"] = float(top["mean_speed"].mean())
    return metrics


def group_trials(trials: Sequence[dict], device: str = "cpu") -> list[dict]:
    """The Ray trials: runs of one (variant, sample) grouped by the layout's seeds per process.

    The layout (training/layout.py) decides how many of a configuration's seeds train stacked in one
    trial ``{"name", "runs"}``: on the CPU one per trial for the graph networks, up to 4 for DeepSets
    and Deep Scene-Sets; on a GPU all of them.
    """
    from scene_decider.training.layout import plan_layout

    by_config: dict[tuple, list[dict]] = {}
    for t in trials:
        by_config.setdefault((t["variant"], t["sample"]), []).append(t)
    out = []
    for runs in by_config.values():
        arch = runs[0]["train_config"]["model"]["arch"]
        layout = plan_layout(len(runs), arch, device)
        for part in layout.groups(runs):
            if len(part) == 1:
                out.append(part[0])
            else:
                seeds = "-".join(str(r["seed"]) for r in (part[0], part[-1]))
                out.append({"name": f"{part[0]['variant']}-c{part[0]['sample']:02d}-seeds{seeds}", "runs": list(part)})
    return out


# ------------------------------------------------------------------------------------- the driver


def _init_ray(address: str | None, num_cpus: int | None) -> None:
    import ray

    from scene_decider.training.parallel import MALLOC_TUNABLES

    if ray.is_initialized():
        return
    # workers keep freed memory instead of returning it after every step (~20 %, training-performance.md)
    runtime_env = {"env_vars": {"GLIBC_TUNABLES": MALLOC_TUNABLES, "OMP_NUM_THREADS": "1"}}
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env)
    else:
        # "local": always start a private Ray for this command, never join one found on the machine
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 log_to_driver=False, runtime_env=runtime_env)


def _with_added_fields(trials) -> object:
    """The stored trial list with the config fields added since it was written (training.config.ADDED_FIELDS,
    only those), so that they do not make the same experiment look different; anything else still does."""
    from scene_decider.training.config import with_added_fields

    if not isinstance(trials, list):
        return trials
    return [{**t, "train_config": with_added_fields(t["train_config"])}
            if isinstance(t, dict) and isinstance(t.get("train_config"), dict) else t for t in trials]


def write_spec(cfg: ExperimentConfig) -> list[dict]:
    """Check the dataset and write ``<storage>/<name>/experiment.json`` (configuration + trial list), or
    check that the stored one is this experiment; returns the trial list as stored."""
    cfg = cfg.resolve()
    if not Path(cfg.dataset).is_dir():
        raise ExperimentError(f"--dataset {cfg.dataset}: not a directory")
    trials = json.loads(json.dumps(trial_list(cfg)))  # tuples -> lists, as stored on disk
    spec_path = cfg.path / EXPERIMENT_FILE
    if spec_path.exists():
        try:
            stored = json.loads(spec_path.read_text())
            stored_trials, stored_eval = stored["trials"], stored["config"]["evaluation"]
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
            why = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ExperimentError(f"{spec_path}: not the spec of an experiment ({why}); choose another --name "
                                  "or remove the file") from None
        if _with_added_fields(stored_trials) != trials or not same_evaluation(stored_eval, cfg.evaluation):
            raise ExperimentError(
                f"{spec_path}: an experiment named {cfg.name!r} with a different trial list or evaluation "
                "exists; rerun the same command to resume it, or choose another --name")
    else:
        try:
            cfg.path.mkdir(parents=True, exist_ok=True)
            spec_path.write_text(json.dumps({"config": dataclasses.asdict(cfg), "trials": trials}, indent=2))
        except OSError as exc:
            raise ExperimentError(f"--storage {cfg.storage}: cannot write {exc.filename or spec_path}: "
                                  f"{exc.strerror or exc}") from None
    check_writable(cfg.path)
    return trials


def check_writable(path: Path) -> None:
    """Refuse (ExperimentError naming the path and the reason) an experiment directory that cannot take a
    new file, before Ray starts: a read-only or immutable directory, a full file system."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-") as f:
            f.write(b"x")
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise ExperimentError(f"--storage: cannot write into {path}: {exc.strerror or exc}") from None


def run_experiment(cfg: ExperimentConfig, address: str | None = None, num_cpus: int | None = None,
                   cpus_per_trial: float = 1.0, max_concurrent: int | None = None, verbose: int = 1,
                   device: str = "cpu"):
    """Run (or resume) the experiment; returns its :class:`Outcome` (results or trials table, errors).

    ``device`` (cpu, cuda) is where every trial trains; the seeds of a configuration are grouped into
    Ray trials by the device's layout (:func:`group_trials`)."""
    from ray import tune

    cfg = cfg.resolve()
    trials = write_spec(cfg)
    path = cfg.path
    t0 = time.time()
    _init_ray(address, num_cpus)
    exp = {"dataset": cfg.dataset, "storage": cfg.storage, "name": cfg.name, "evaluation": cfg.evaluation,
           "report_every": cfg.report_every, "device": device}
    ray_trials = group_trials(trials, device)
    resources = {"cpu": cpus_per_trial} | ({"gpu": 1} if device.startswith("cuda") else {})
    trainable = tune.with_resources(run_trial, resources)
    if tune.Tuner.can_restore(str(path)):
        log.info("resuming experiment %s", path)
        tuner = tune.Tuner.restore(str(path), trainable, resume_errored=True)
    else:
        tuner = tune.Tuner(
            trainable,
            param_space={"trial": tune.grid_search(ray_trials), "experiment": exp},
            tune_config=tune.TuneConfig(trial_name_creator=_trial_name, trial_dirname_creator=_trial_name,
                                        max_concurrent_trials=max_concurrent),
            run_config=tune.RunConfig(storage_path=cfg.storage, name=cfg.name, verbose=verbose,
                                      failure_config=tune.FailureConfig(max_failures=1)))
    try:
        grid = tuner.fit()
    except (OSError, EOFError) as exc:  # Tune's own state files: a full or read-only storage (error.pkl left empty)
        raise ExperimentError(f"--storage {cfg.storage}: Ray Tune cannot write or read its state in {path}: "
                              f"{one_line(f'{type(exc).__name__}: {exc}')}{free_space_note(path)}") from None
    wall = time.time() - t0
    errors = trial_errors(grid)
    out = collect(cfg, trials, wall, [f"{name}: {why}" for name, why in errors.items()])
    unfinished = [t["name"] for t in trials if not (path / "runs" / t["name"] / TRIAL_DONE).exists()]
    return Outcome(out, errors, unfinished)


@dataclass(frozen=True)
class Outcome:
    """What :func:`run_experiment` leaves: the results (or trials) table, the errored Ray trials, the unfinished runs."""

    table: Path
    errors: dict[str, str]  # Ray trial name -> its error in one line (trial_errors)
    unfinished: list[str]  # runs (trial_list names) without a done marker: errored or interrupted


def trial_errors(grid) -> dict[str, str]:
    """Ray trial name -> its error in one line, for every errored trial of a Tune ResultGrid.

    Ray wraps what the trial raised in a RayTaskError whose text is the whole traceback; its ``cause``
    is the exception itself (e.g. a DatasetError naming the shard), given as ``Type: message``."""
    out = {}
    for k, result in enumerate(grid):
        err = result.error
        if err is None:
            continue
        config = result.config or {}
        name = config.get("trial", {}).get("name") if isinstance(config.get("trial"), dict) else None
        cause = getattr(err, "cause", None)
        exc = cause if isinstance(cause, BaseException) else err
        lines = str(exc).strip().splitlines()
        message = " ".join(lines) if exc is cause else (lines[-1] if lines else "")  # a traceback: its last line
        out[name or f"trial {k}"] = one_line(f"{type(exc).__name__}: {message}" if message else type(exc).__name__)
    return out


def same_evaluation(stored: dict | None, wanted: dict | None) -> bool:
    """The stored and the requested evaluation protocol are the same protocol (compared as
    EvaluationProtocol, so a manifest written before a field existed still matches its default)."""
    if stored is None or wanted is None:
        return stored is wanted
    from scene_decider.evaluation.protocol import EvaluationProtocol

    return EvaluationProtocol.from_dict(stored) == EvaluationProtocol.from_dict(wanted)


def _trial_name(trial) -> str:
    return trial.config["trial"]["name"]


def collect(cfg: ExperimentConfig, trials: Sequence[dict], wall_s: float, errors: Sequence[str] = ()) -> Path:
    """Write trials.csv, results_all.csv and (best configuration per variant) results.csv + manifest."""
    import pandas as pd

    from scene_decider.evaluation.results import (METRIC_DEFINITIONS, RESULTS_FILE, git_commit,
                                                  machine_description, package_versions, read_manifest_if_any,
                                                  read_table, with_stale_counts_unmeasured, write_manifest,
                                                  write_table)

    path = cfg.path
    rows, evals = [], []
    for t in trials:
        done = path / "runs" / t["name"] / TRIAL_DONE
        if not done.exists():
            continue
        info = json.loads(done.read_text())
        m = info["metrics"]
        rows.append({"trial": t["name"], "variant": t["variant"], "sample": t["sample"], "seed": t["seed"],
                     "steps": m.get("step"), "loss": m.get("loss"), "mean_q": m.get("mean_q"),
                     "train_wall_s": m.get("train_wall_s"), "attempts": m.get("attempts"),
                     "eval_mean_speed": m.get("eval_mean_speed"),
                     "eval_mean_speed_top_n": m.get("eval_mean_speed_top_n"),
                     "model_config": json.dumps(t["train_config"]["model"], sort_keys=True)})
        ev = path / "runs" / t["name"] / "eval" / RESULTS_FILE
        if ev.exists():
            # a trial evaluated before a metric's definition changed: its rows of that metric are not measured
            evals.append(with_stale_counts_unmeasured(read_table(ev), read_manifest_if_any(ev.parent)))
    table = pd.DataFrame(rows)
    table.to_csv(path / "trials.csv", index=False)
    manifest = {"kind": "experiment", "experiment": dataclasses.asdict(cfg), "wall_s": wall_s,
                "trials_total": len(trials), "trials_finished": len(rows), "errors": list(errors),
                "machine": machine_description(), "git_commit": git_commit(), "versions": package_versions(),
                "metric_definitions": dict(METRIC_DEFINITIONS),
                "command": "scene-decider experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:])
                if sys.argv[1:2] == ["experiment"] else "run_experiment(...)"}
    if cfg.evaluation:
        from scene_decider.evaluation.protocol import EvaluationProtocol

        manifest["protocol"] = EvaluationProtocol.from_dict(cfg.evaluation).to_dict()
    if not evals:
        write_manifest(path, manifest)
        return path / "trials.csv"
    all_rows = pd.concat(evals, ignore_index=True)
    write_table(all_rows, path / "results_all.csv")
    best = {}
    for variant, part in table.dropna(subset=["eval_mean_speed"]).groupby("variant"):
        best[variant] = int(part.groupby("sample")["eval_mean_speed"].mean().idxmax())
    keep = table[[best.get(v) == s for v, s in zip(table["variant"], table["sample"])]]["trial"]
    chosen = all_rows[all_rows["training_run"].isin(set(keep))]
    write_table(chosen, path / RESULTS_FILE)
    manifest["best_sample"] = best
    from scene_decider.evaluation.groups import GROUP_LABELS

    tcs = {t["name"]: t["train_config"] for t in trials}

    manifest["agents"] = [
        {"agent": GROUP_LABELS.get(r.variant, r.variant), "group": r.variant, "agent_kind": "policy", "training_run": r.trial,
         "spec": f"{r.variant}={path / 'runs' / r.trial / 'policy'}",
         "training": {"steps": int(r.steps), "seed": int(r.seed), "wall_s": r.train_wall_s,
                      "dataset": cfg.dataset, "machine": machine_description()["cpu"],
                      **{k: tcs[r.trial].get(k) for k in ("lr", "batch_size", "tau", "gamma", "lane_change_penalty")}}}
        for r in table[table["trial"].isin(set(keep))].itertuples()]
    write_manifest(path, manifest)
    return path / RESULTS_FILE


# ------------------------------------------------------------------------------------------ CLI


def build_parser() -> argparse.ArgumentParser:
    from scene_decider.evaluation.cli import add_protocol_arguments
    from scene_decider.training.cli import add_device_argument
    from scene_decider.training.config import add_train_config_arguments

    p = argparse.ArgumentParser(prog="scene-decider experiment", description=__doc__.split("\n\n")[0],
                                epilog="Exit status: 0 every trial finished; 130 interrupted (rerun to resume); "
                                       "2 bad option, dataset, stored experiment or --storage path (one line); "
                                       f"{EXIT_TRIALS_ERRORED} trials errored (one line each on stderr: trial and "
                                       "error; the finished trials' tables are written). See docs/evaluation.md "
                                       "for the paper-size experiment commands.",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--dataset", required=True, help="offline dataset directory (scene-decider collect)")
    p.add_argument("--scenario", choices=("highway", "fast_lanes"),
                   help="evaluation scenario (default: the dataset manifest's scenario)")
    p.add_argument("--variants", default=None,
                   help="comma-separated network variants (default: the paper's for the scenario); "
                        "see scene_decider/evaluation/groups.py")
    p.add_argument("--seeds", default="0", help="training seeds, e.g. 0..9 or 0,1,2 (default: %(default)s)")
    p.add_argument("--configs", default="search", help="search | paper | best:<experiment dir> (default: %(default)s)")
    p.add_argument("--samples", type=int, default=20, help="random-search draws per variant (default: %(default)s)")
    p.add_argument("--search-seed", type=int, default=0)
    add_train_config_arguments(p, exclude=TRAIN_NOT_OPTIONS)  # the trainer's fields and defaults
    add_device_argument(p)
    p.add_argument("--no-eval", action="store_true", help="train only (no evaluation of each trial)")
    add_protocol_arguments(p)
    p.add_argument("--name", default=None, help="experiment name (default: <scenario>-<configs>)")
    p.add_argument("--storage", default="experiments", help="results root, shared by all nodes (default: %(default)s)")
    p.add_argument("--address", default=None, help="existing Ray cluster (e.g. ray://head:10001 or auto); "
                                                   "default: start a local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    p.add_argument("--cpus-per-trial", type=float, default=1.0)
    p.add_argument("--max-concurrent", type=int, default=None)
    p.add_argument("--dry-run", action="store_true",
                   help="write (or check) experiment.json and list the Ray trials; train nothing")
    return p


def main(argv: list[str] | None = None) -> int:
    from scene_decider.dataset import DatasetError, check_dataset, read_manifest
    from scene_decider.evaluation.cli import protocol_from_args
    from scene_decider.training.cli import check_device
    from scene_decider.training.config import parse_int_list, train_config_kwargs

    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        scenario = args.scenario or read_manifest(args.dataset).get("scenario")
        if scenario not in PAPER_VARIANTS:
            raise ExperimentError(f"--scenario is needed (the dataset manifest says {scenario!r})")
        variants = tuple(v.strip() for v in args.variants.split(",")) if args.variants else PAPER_VARIANTS[scenario]
        evaluation = None if args.no_eval else protocol_from_args(args, scenario).to_dict()
        cfg = ExperimentConfig(
            dataset=args.dataset, scenario=scenario, variants=variants, seeds=parse_int_list(args.seeds),
            configs=args.configs, samples=args.samples, search_seed=args.search_seed,
            train=train_config_kwargs(args, exclude=TRAIN_NOT_OPTIONS),
            evaluation=evaluation, name=args.name or f"{scenario}-{args.configs.split(':')[0]}",
            storage=args.storage)
        check_device(args.device)
        check_dataset(cfg.dataset)  # manifest vs shard files, as train does (the shards are read by the trials)
        if not cfg.seeds:
            raise ExperimentError("--seeds: no seed given")
        if cfg.configs == "search" and cfg.samples < 1:
            raise ExperimentError(f"--samples must be >= 1 with --configs search, got {cfg.samples}")
        for name, value in (("--num-cpus", args.num_cpus), ("--max-concurrent", args.max_concurrent)):
            if value is not None and value < 1:
                raise ExperimentError(f"{name} must be >= 1, got {value}")
        if not (args.cpus_per_trial > 0 and math.isfinite(args.cpus_per_trial)):
            raise ExperimentError(f"--cpus-per-trial must be a finite number > 0, got {args.cpus_per_trial}")
        if args.dry_run:
            trials = write_spec(cfg)
            for t in group_trials(trials, args.device):
                print(t["name"])
            print(f"{len(trials)} runs in {len(group_trials(trials, args.device))} Ray trials; "
                  f"{cfg.resolve().path / EXPERIMENT_FILE}")
            return 0
        outcome = run_experiment(cfg, address=args.address, num_cpus=args.num_cpus,
                                 cpus_per_trial=args.cpus_per_trial, max_concurrent=args.max_concurrent,
                                 device=args.device)
    except (ExperimentError, DatasetError, ValueError) as exc:
        print(f"scene-decider experiment: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # what the storage checks cannot foresee (e.g. Ray Tune writing its state)
        print(f"scene-decider experiment: {exc.filename or args.storage}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"experiment results: {outcome.table}")
    if outcome.errors:
        for name, why in outcome.errors.items():
            print(f"scene-decider experiment: trial {name} errored: {why}", file=sys.stderr)
        print(f"scene-decider experiment: {len(outcome.errors)} trial(s) errored (exit {EXIT_TRIALS_ERRORED}); the "
              "finished trials' results are written; rerun the same command to retry the errored ones", file=sys.stderr)
        return EXIT_TRIALS_ERRORED
    if outcome.unfinished:
        print(f"scene-decider experiment: interrupted, {len(outcome.unfinished)} run(s) not finished; rerun the same "
              "command to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
