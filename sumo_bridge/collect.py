"""``scene-decider collect``: the offline dataset of method.md (Learning), resumable and parallel.

    scene-decider collect --scenario highway --transitions 500000 --out data/highway --workers 2

The paper's data-collection agent (:class:`sumo_bridge.agents.RandomLaneChangeAgent`: random lane
changes left or right whenever SUMO says they are possible) drives episodes of
``--episode-length`` decisions; n (traffic vehicles) is drawn per episode from the scenario's
training range, (30, 60) for Highway and (30, 90) for Fast Lanes.

Determinism and resume: episode ``e`` uses scenario seed ``base_seed + e``; shard ``k`` holds the
episodes ``[k * E, (k + 1) * E)`` (``E = --episodes-per-shard``), so every shard's content is a
function of its number alone, whichever worker computes it. Shards are written atomically; a rerun
of the same command skips the shards present and computes only the missing ones, so nothing is lost
or duplicated. ``--transitions N`` is rounded up to whole shards; shards are added while fewer than
N transitions exist (only an episode ending early, in a collision, makes that necessary).

Seeds: the base seed is an integer >= 0, and a collection whose episodes would use a scenario seed
of the evaluation or validation protocols (:data:`RESERVED_SEEDS`) is refused before anything is
written, so training data never shares a traffic scenario with the episodes that judge or select
the policies trained on it.

Each worker process holds one libsumo. The format (flat arrays plus offsets, compressed) and the
loader are :mod:`scene_decider.dataset`; ``manifest.json`` records scenario, seeds, settings,
package versions, per-shard and total counts.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing as mp
import multiprocessing.util  # noqa: F401  (Finalize)
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scene_decider import machine
from scene_decider.evaluation.protocol import EVAL_SEED_BASE, VALIDATION_SEED_BASE
from scene_decider.dataset import (FORMAT_VERSION, DatasetError, Episode, read_manifest, write_manifest,
                                   write_shard)
from scene_decider.features import (LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES, FeatureConfig,
                                    scene_features)

DEFAULT_BASE_SEED = 1_000_000  # far from the small evaluation seeds
DEFAULT_EPISODE_LENGTH = 200  # decisions (400 s)
DEFAULT_EPISODES_PER_SHARD = 10
AGENT_NAME = "random_lane_change"
#: scenario seeds kept clear of training data: the evaluation and validation protocols use seed_base + 100 n + k
#: (scene_decider.evaluation.protocol; k < 100), and these blocks hold every such seed for n < 1000, far more
#: vehicles than a scenario has room for
RESERVED_SEEDS: dict[str, range] = {"evaluation": range(EVAL_SEED_BASE, EVAL_SEED_BASE + 100_000),
                                    "validation": range(VALIDATION_SEED_BASE, VALIDATION_SEED_BASE + 100_000)}
#: manifest fields that must match for a resume
RESUME_KEYS = ("format_version", "scenario", "base_seed", "episode_length", "episodes_per_shard", "agent",
               "sim_config", "feature_config")


@dataclass(frozen=True)
class CollectConfig:
    """What defines a collection (everything but N and the number of workers)."""

    scenario: str = "highway"
    base_seed: int = DEFAULT_BASE_SEED
    episode_length: int = DEFAULT_EPISODE_LENGTH
    episodes_per_shard: int = DEFAULT_EPISODES_PER_SHARD
    warmup: float = 20.0  # [s]
    cache_dir: str | None = None
    backend: str = "libsumo"  # "traci" only for the benchmark's baseline

    def __post_init__(self) -> None:
        if isinstance(self.base_seed, bool) or not isinstance(self.base_seed, int) or self.base_seed < 0:
            raise ValueError(f"base seed (--seed) must be an integer >= 0, got {self.base_seed!r}")

    def check_episode_seeds(self, episodes: int) -> None:
        """ValueError unless the scenario seeds of episodes 0 .. episodes - 1 avoid :data:`RESERVED_SEEDS`."""
        used = range(self.base_seed, self.base_seed + episodes)
        for name, reserved in RESERVED_SEEDS.items():
            if used and used.start < reserved.stop and reserved.start < used.stop:
                clear = " and ".join(f"[{r.start:,}, {r.stop:,})" for r in RESERVED_SEEDS.values())
                raise ValueError(
                    f"base seed (--seed) {self.base_seed}: episodes 0..{episodes - 1} would use scenario seeds "
                    f"{used.start:,}..{used.stop - 1:,} (base seed + episode), which meet the {name} seeds, kept "
                    f"clear in [{reserved.start:,}, {reserved.stop:,}); choose a base seed whose episodes stay "
                    f"outside {clear}, such as the default {DEFAULT_BASE_SEED:,}")

    def episode_seed(self, episode: int) -> int:
        return self.base_seed + episode

    def shard_episodes(self, shard: int) -> list[int]:
        e = self.episodes_per_shard
        return list(range(shard * e, (shard + 1) * e))


def shard_name(shard: int) -> str:
    return f"shard-{shard:05d}.npz"


# ------------------------------------------------------------------------------------------------
# episodes (run inside a worker process)


def collect_episode(env: Any, agent: Any, episode: int, seed: int, episode_length: int,
                    feature_config: FeatureConfig = FeatureConfig()) -> tuple[Episode, dict]:
    """Run one episode of ``agent`` in ``env`` (a SceneDeciderEnv) and return it with its summary."""
    agent.reset(seed)
    scene, info = env.reset(seed=seed, options={"episode_length": episode_length, "ego_lane_changes": "agent"})
    states = [scene_features(scene, feature_config)]
    actions, speed_rewards, executed = [], [], []
    refused = 0
    terminated = False
    for _ in range(episode_length):
        action = agent.act(scene, info)
        scene, _, terminated, truncated, info = env.step(action)
        states.append(scene_features(scene, feature_config))
        actions.append(action)
        speed_rewards.append(info["speed_reward"])
        executed.append(info["executed"])
        refused += info["refused"]
        if terminated or truncated:
            break
    ep = Episode(episode, states, actions, speed_rewards, executed, terminated=terminated)
    return ep, {"episode": episode, "seed": seed, "n_vehicles": info["n_vehicles"], "transitions": len(actions),
                "terminated": bool(terminated), "refused": int(refused)}


_WORKER: dict[str, Any] = {}


def _init_worker(config: CollectConfig, parent_pid: int | None = None) -> None:
    if parent_pid is not None:  # a pool worker: dies with a killed collect (no headless writer goes on)
        from scene_decider.parent_death import die_with_parent

        die_with_parent(parent_pid)
    from sumo_bridge.agents import RandomLaneChangeAgent
    from sumo_bridge.env import SceneDeciderEnv
    from sumo_bridge.sim import SimConfig

    sim_config = SimConfig(warmup=config.warmup, cache_dir=config.cache_dir, backend=config.backend)
    _WORKER["env"] = SceneDeciderEnv(config.scenario, sim=sim_config)
    _WORKER["agent"] = RandomLaneChangeAgent()
    _WORKER["config"] = config
    if mp.current_process().name != "MainProcess":  # close SUMO (a TraCI server) when the worker exits
        mp.util.Finalize(None, _WORKER["env"].close, exitpriority=10)


def _collect_shard(args: tuple[int, str]) -> dict:
    shard, out = args
    config: CollectConfig = _WORKER["config"]
    t0 = time.perf_counter()
    episodes, summaries = [], []
    for e in config.shard_episodes(shard):
        ep, summary = collect_episode(_WORKER["env"], _WORKER["agent"], e, config.episode_seed(e),
                                      config.episode_length)
        episodes.append(ep)
        summaries.append(summary)
    write_shard(Path(out) / shard_name(shard), episodes)
    return _shard_summary(shard, episodes, summaries, time.perf_counter() - t0)


def _shard_summary(shard: int, episodes: Sequence[Episode], summaries: Sequence[dict], seconds: float) -> dict:
    actions = np.concatenate([np.asarray(ep.actions, np.int64) for ep in episodes]) if episodes else np.zeros(0)
    return {
        "shard": shard,
        "file": shard_name(shard),
        "episodes": [s["episode"] for s in summaries],
        "n_vehicles": [s["n_vehicles"] for s in summaries],
        "transitions": int(sum(s["transitions"] for s in summaries)),
        "states": int(sum(len(ep.states) for ep in episodes)),
        "actions": [int(np.count_nonzero(actions == a)) for a in range(3)],
        "executed": int(sum(int(np.count_nonzero(ep.executed)) for ep in episodes)),
        "refused": int(sum(s["refused"] for s in summaries)),
        "terminated_episodes": int(sum(s["terminated"] for s in summaries)),
        "seconds": round(seconds, 3),
    }


def _summary_from_file(path: Path, shard: int) -> dict:
    """Counts of a shard written by an interrupted run that did not reach the manifest."""
    try:
        with np.load(path, allow_pickle=False) as z:
            action, executed, episode, terminal = z["action"], z["executed"], z["episode"], z["terminal"]
            states = len(z["static"])
    except Exception as exc:
        raise DatasetError(f"{path}: cannot read shard for resume: {exc}") from exc
    return {"shard": shard, "file": path.name, "episodes": sorted(set(int(e) for e in episode)), "n_vehicles": None,
            "transitions": int(len(action)), "states": int(states),
            "actions": [int(np.count_nonzero(action == a)) for a in range(3)],
            "executed": int(np.count_nonzero(executed)), "refused": None,
            "terminated_episodes": int(np.count_nonzero(terminal)), "seconds": None}


# ------------------------------------------------------------------------------------------------
# manifest


def package_versions() -> dict[str, str]:
    """Python and the collection's packages, for the dataset manifest ("not installed" where absent)."""
    return {"python": platform.python_version(),
            **machine.package_versions(("scene_decider", "eclipse-sumo", "libsumo", "traci", "numpy", "gymnasium"),
                                       missing="not installed")}


def _base_manifest(config: CollectConfig) -> dict:
    from sumo_bridge.scenarios import get_scenario
    from sumo_bridge.sim import SimConfig

    spec = get_scenario(config.scenario)
    sim = dataclasses.asdict(SimConfig(warmup=config.warmup, backend=config.backend))
    sim.pop("cache_dir")
    return {
        "format_version": FORMAT_VERSION,
        "scenario": spec.name,
        "agent": AGENT_NAME,
        "base_seed": config.base_seed,
        "episode_seed_rule": "scenario seed of episode e = base_seed + e",
        "episode_length": config.episode_length,
        "episodes_per_shard": config.episodes_per_shard,
        "n_range": list(spec.n_range),
        "sim_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in sim.items()},
        "feature_config": dataclasses.asdict(FeatureConfig()),
        "feature_names": {"vehicle": list(VEHICLE_FEATURES), "lane": list(LANE_FEATURES),
                          "static": list(STATIC_FEATURES)},
        "versions": package_versions(),
        "shards": {},
        "runs": [],
    }


def _totals(shards: dict) -> dict:
    s = list(shards.values())
    return {
        "shards": len(s),
        "episodes": sum(len(x["episodes"]) for x in s),
        "transitions": sum(x["transitions"] for x in s),
        "states": sum(x["states"] for x in s),
        "actions": [sum(x["actions"][a] for x in s) for a in range(3)],
        "executed": sum(x["executed"] for x in s),
        "terminated_episodes": sum(x["terminated_episodes"] for x in s),
    }


def _check_resume(old: dict, new: dict, out: Path) -> None:
    for key in RESUME_KEYS:
        if old.get(key) != new.get(key):
            raise DatasetError(f"{out / 'manifest.json'} belongs to a different collection "
                             f"({key}: {old.get(key)!r} there, {new.get(key)!r} now); use another --out "
                             f"or the options of that collection")


# ------------------------------------------------------------------------------------------------
# driver


def _prepare_output(out: Path, config: CollectConfig, transitions: int) -> dict:
    """The manifest to continue from: a new one, or the one in ``out`` (checked to be the same
    collection), with the shards actually on disk (half-written ``*.tmp.npz`` removed, shards the
    manifest misses summarized from their files); written back with ``complete`` false."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = _base_manifest(config)
    if (out / "manifest.json").exists():
        old = read_manifest(out)
        _check_resume(old, manifest, out)
        manifest["shards"] = old.get("shards", {})
        manifest["runs"] = old.get("runs", [])
    for stale in out.glob("*.tmp.npz"):  # a shard being written when the last run stopped
        stale.unlink()
    present = {int(p.name[6:11]): p for p in out.glob("shard-[0-9][0-9][0-9][0-9][0-9].npz")}
    shards = {name: s for name, s in manifest["shards"].items() if int(name[6:11]) in present}
    for k, path in sorted(present.items()):
        if path.name not in shards:
            shards[path.name] = _summary_from_file(path, k)
    manifest["shards"] = dict(sorted(shards.items()))
    manifest.update(transitions_requested=transitions, complete=False, totals=_totals(manifest["shards"]))
    write_manifest(out, manifest)
    return manifest


def _missing_shards(manifest: dict, start: int, need: int) -> tuple[list[int], int]:
    """The next ``need`` shard numbers from ``start`` on that the manifest does not hold, and where to go on."""
    todo = []
    while len(todo) < need:
        if shard_name(start) not in manifest["shards"]:
            todo.append(start)
        start += 1
    return todo, start


def _shard_summaries(todo: list[int], out: Path, config: CollectConfig, workers: int, pool):
    """(iterator over the summaries of the shards ``todo``, the worker pool or None): in this process
    when ``workers`` <= 1, else on a spawned pool created on first use."""
    if workers <= 1:
        if _WORKER.get("config") != config:
            if "env" in _WORKER:
                _WORKER["env"].close()
            _init_worker(config)
        return (_collect_shard((k, str(out))) for k in todo), pool
    if pool is None:
        pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(config, os.getpid()))
    return pool.imap_unordered(_collect_shard, [(k, str(out)) for k in todo]), pool


def _record_shard(manifest: dict, run: dict, summary: dict, out: Path, t0: float) -> None:
    """Add one written shard to the manifest and this run's record, and write the manifest."""
    manifest["shards"][summary["file"]] = summary
    manifest["shards"] = dict(sorted(manifest["shards"].items()))
    manifest["totals"] = _totals(manifest["shards"])
    run["shards_written"] += 1
    run["transitions_written"] += summary["transitions"]
    run["wall_s"] = round(time.perf_counter() - t0, 2)
    write_manifest(out, manifest)


def collect(out: str | Path, transitions: int, config: CollectConfig = CollectConfig(), workers: int = 2,
            progress: bool = True, max_shards: int | None = None) -> dict:
    """Collect (or resume) a dataset in ``out`` until it holds at least ``transitions``; returns the manifest.

    ``max_shards`` stops after writing that many new shards (for tests of the resume).
    """
    from tqdm import tqdm

    if transitions < 1:
        raise ValueError("transitions must be >= 1")
    out = Path(out)
    per_shard = config.episode_length * config.episodes_per_shard
    config.check_episode_seeds(math.ceil(transitions / per_shard) * config.episodes_per_shard)  # before any file
    manifest = _prepare_output(out, config, transitions)
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "workers": workers, "shards_written": 0,
           "transitions_written": 0, "wall_s": None, "host_cpus": os.cpu_count()}
    manifest["runs"].append(run)
    t0 = time.perf_counter()
    done = manifest["totals"]["transitions"]
    bar = tqdm(total=transitions, initial=min(done, transitions), unit="tr", disable=not progress,
               desc=f"collect {config.scenario}", mininterval=0.5 if sys.stderr.isatty() else 10.0, smoothing=0.1)
    pool = None
    try:
        next_shard = 0
        while done < transitions and (max_shards is None or run["shards_written"] < max_shards):
            need = math.ceil((transitions - done) / per_shard)  # the fewest shards that reach the target
            if max_shards is not None:
                need = min(need, max_shards - run["shards_written"])
            todo, next_shard = _missing_shards(manifest, next_shard, need)
            if todo:  # shards beyond the first estimate (episodes ended early) use later seeds
                config.check_episode_seeds((max(todo) + 1) * config.episodes_per_shard)
            results, pool = _shard_summaries(todo, out, config, workers, pool)
            for summary in results:
                _record_shard(manifest, run, summary, out, t0)
                bar.update(min(summary["transitions"], max(0, transitions - done)))
                done += summary["transitions"]
    except KeyboardInterrupt:
        if pool is not None:
            pool.terminate()
            pool = None
        bar.close()
        print(f"\ninterrupted after {run['shards_written']} new shards; rerun the same command to resume",
              file=sys.stderr)
        raise
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        bar.close()
    run["wall_s"] = round(time.perf_counter() - t0, 2)
    manifest["complete"] = done >= transitions
    write_manifest(out, manifest)
    return manifest


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scene-decider collect", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scenario", required=True, choices=["highway", "fast_lanes"],
                   help="SUMO scenario (n drawn per episode from its training range)")
    p.add_argument("--transitions", type=int, required=True, help="at least this many transitions (whole shards)")
    p.add_argument("--out", required=True, help="dataset directory (created; an existing one is resumed)")
    p.add_argument("--workers", type=int, default=2, help="worker processes, one libsumo each (1: in-process)")
    p.add_argument("--seed", type=int, default=DEFAULT_BASE_SEED,
                   help="base seed (>= 0): episode e uses scenario seed seed + e; episodes on the evaluation or "
                        "validation seeds (" + ", ".join(f"[{r.start:,}, {r.stop:,})" for r in RESERVED_SEEDS.values())
                        + ") are refused")
    p.add_argument("--episode-length", type=int, default=DEFAULT_EPISODE_LENGTH, help="decisions (2 s) per episode")
    p.add_argument("--episodes-per-shard", type=int, default=DEFAULT_EPISODES_PER_SHARD,
                   help="episodes per shard file (shard k holds episodes k*E .. k*E + E - 1); part of what "
                        "defines the collection: a resume must use the same value")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    t0 = time.perf_counter()
    try:
        if args.workers < 1 or args.episode_length < 1 or args.episodes_per_shard < 1 or args.transitions < 1:
            raise ValueError("--workers, --episode-length, --episodes-per-shard and --transitions must be >= 1")
        config = CollectConfig(scenario=args.scenario, base_seed=args.seed, episode_length=args.episode_length,
                               episodes_per_shard=args.episodes_per_shard)
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {args.out}: a file, not a dataset directory")
        manifest = collect(args.out, args.transitions, config, workers=args.workers, progress=not args.no_progress)
    except (DatasetError, ValueError) as exc:  # one line and exit status 2, like the other subcommands
        print(f"scene-decider collect: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. a path under a file, no permission
        print(f"scene-decider collect: cannot write the dataset {args.out}: {exc.strerror or exc}"
              f"{f' ({exc.filename})' if exc.filename else ''}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    run = manifest["runs"][-1]
    tot = manifest["totals"]
    rate = run["transitions_written"] / wall if wall > 0 else float("nan")
    print(f"{args.out}: {tot['transitions']} transitions in {tot['shards']} shards ({tot['episodes']} episodes); "
          f"this run wrote {run['transitions_written']} in {wall:.1f} s ({rate:.0f} transitions/s, "
          f"{args.workers} workers)")
    return 0 if manifest["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
