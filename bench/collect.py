"""Data-collection throughput: libsumo vs TraCI over TCP, same code, same invocation.

    .venv/bin/python bench/collect.py                      # defaults below, about 2-4 minutes
    .venv/bin/python bench/collect.py --episodes 2 --pipeline-transitions 10000 --json bench.json

1. Single process, fixed n = 30, 60, 90: ``sumo_bridge.collect.collect_episode`` (reset with warm-up,
   200 decisions of the data-collection agent, Scene extraction, ``scene_features``) with the
   libsumo backend and with the TraCI backend; transitions per second of wall time and of CPU time
   (CPU time includes the ``sumo`` server process for TraCI).
2. The full pipeline: ``scene-decider collect`` (``sumo_bridge.collect.collect``) on Highway
   (n drawn from 30..60) with ``--workers`` processes into a temporary directory, libsumo and TraCI.

Prints a table with the libsumo / TraCI ratios. The machine may be shared: the load average before
and after each part is printed so a reader can judge the figures.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import tempfile
import time
from dataclasses import replace

from scene_decider.machine import cpu_model
from sumo_bridge import collect as col


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its waited-for children (the TraCI sumo server)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def single_process(backend: str, n: int, episodes: int, episode_length: int, scenario: str) -> dict:
    """Transitions/s of the collection loop in this process at a fixed traffic level."""
    from sumo_bridge.agents import RandomLaneChangeAgent
    from sumo_bridge.env import SceneDeciderEnv
    from sumo_bridge.sim import SimConfig

    env = SceneDeciderEnv(scenario, n_vehicles=n, sim=SimConfig(backend=backend))
    agent = RandomLaneChangeAgent()
    try:
        col.collect_episode(env, agent, 0, 0, 2, )  # start SUMO (and the TraCI server) outside the timing
        wall0, cpu0 = time.perf_counter(), _cpu_seconds()
        transitions = 0
        for e in range(episodes):
            ep, _ = col.collect_episode(env, agent, e, 10_000 + e, episode_length)
            transitions += len(ep.actions)
        wall, cpu = time.perf_counter() - wall0, _cpu_seconds() - cpu0
    finally:
        env.close()
    if backend == "traci":  # the sumo server's CPU time is counted once it has been waited for
        cpu = _cpu_seconds() - cpu0
    return {"backend": backend, "n": n, "transitions": transitions, "wall_s": wall, "cpu_s": cpu,
            "per_s_wall": transitions / wall, "per_s_cpu": transitions / cpu if cpu > 0 else float("nan")}


def pipeline(backend: str, transitions: int, workers: int, scenario: str) -> dict:
    """The whole ``collect`` command (spawned workers, shard writing, manifest) from scratch."""
    out = tempfile.mkdtemp(prefix=f"bench-collect-{backend}-")
    try:
        config = replace(col.CollectConfig(scenario=scenario, base_seed=20_000), backend=backend)
        t0 = time.perf_counter()
        manifest = col.collect(out, transitions, config, workers=workers, progress=False)
        wall = time.perf_counter() - t0
        size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    got = manifest["totals"]["transitions"]
    return {"backend": backend, "workers": workers, "transitions": got, "wall_s": wall, "per_s_wall": got / wall,
            "bytes_per_transition": size / got}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", default="30,60,90", help="traffic levels of the single-process part")
    p.add_argument("--episodes", type=int, default=3, help="episodes per n and backend")
    p.add_argument("--episode-length", type=int, default=col.DEFAULT_EPISODE_LENGTH)
    p.add_argument("--scenario", default="highway", choices=("highway", "fast_lanes"))
    p.add_argument("--pipeline-transitions", type=int, default=20_000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="also write the figures to this file")
    args = p.parse_args(argv)

    info = {"cpu": cpu_model("unknown"), "cores": os.cpu_count(), "python": platform.python_version(),
            "versions": col.package_versions(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    print(f"machine: {info['cpu']}, {info['cores']} cores; load average {os.getloadavg()[0]:.2f} at start")
    t_start = time.perf_counter()
    rows = []
    print(f"\nsingle process, {args.scenario}, {args.episodes} episodes x {args.episode_length} decisions per cell")
    print(f"{'n':>4} {'libsumo tr/s':>13} {'(cpu)':>8} {'TraCI tr/s':>11} {'(cpu)':>8} {'ratio':>6} {'load':>5}")
    for n in (int(x) for x in args.n.split(",")):
        a = single_process("libsumo", n, args.episodes, args.episode_length, args.scenario)
        b = single_process("traci", n, args.episodes, args.episode_length, args.scenario)
        rows.append({"part": "single", "n": n, "libsumo": a, "traci": b, "ratio_wall": a["per_s_wall"] / b["per_s_wall"],
                     "load": os.getloadavg()[0]})
        print(f"{n:4d} {a['per_s_wall']:13.0f} {a['per_s_cpu']:8.0f} {b['per_s_wall']:11.0f} {b['per_s_cpu']:8.0f} "
              f"{a['per_s_wall'] / b['per_s_wall']:6.2f} {os.getloadavg()[0]:5.2f}")
    print(f"\nfull pipeline: scene-decider collect, {args.scenario}, {args.workers} workers, "
          f"{args.pipeline_transitions} transitions")
    a = pipeline("libsumo", args.pipeline_transitions, args.workers, args.scenario)
    load_a = os.getloadavg()[0]
    b = pipeline("traci", args.pipeline_transitions, args.workers, args.scenario)
    load_b = os.getloadavg()[0]
    rows.append({"part": "pipeline", "libsumo": a, "traci": b, "ratio_wall": a["per_s_wall"] / b["per_s_wall"],
                 "load": [load_a, load_b]})
    print(f"  libsumo: {a['per_s_wall']:7.0f} transitions/s ({a['wall_s']:.1f} s, {a['bytes_per_transition']:.0f} "
          f"bytes/transition on disk; load {load_a:.2f})")
    print(f"  TraCI:   {b['per_s_wall']:7.0f} transitions/s ({b['wall_s']:.1f} s; load {load_b:.2f})")
    print(f"  ratio libsumo / TraCI: {a['per_s_wall'] / b['per_s_wall']:.2f}")
    total = time.perf_counter() - t_start
    print(f"\nbench duration {total:.0f} s; load average {os.getloadavg()[0]:.2f} at the end")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "rows": rows, "duration_s": total}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
