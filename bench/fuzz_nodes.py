"""Fuzz the real decider and safety_gate processes over DDS with thousands of input sets.

    .venv/bin/python bench/fuzz_nodes.py [--rounds 1600] [--seed 0]

The rounds of test/fuzz_nodes.py (the default suite runs 150 in test/test_nodes_fuzz.py): half
add one malformed input set or proposal to a valid probe scene. Prints progress every 100 rounds
and a JSON summary: input sets, malformed ones, failures (a probe not decided normally within
10 s) and probes over the 1 s recovery goal, approved changes for malformed input (must be 0), memory growth of each process, the
delay until the gate reports the silence after the last input (one command for the last scene, none after). Exit 1 if any check fails.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "test"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=1600, help="rounds (default 1600: ~2,400 input sets)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain-id", type=int, default=None)
    args = ap.parse_args(argv)
    import rclpy

    from scene_decider.ros_domains import lease_domain
    from scene_decider.ros_env import ros_environment
    from test_nodes_fuzz import DIAGNOSTICS_PERIOD, INPUT_TIMEOUT, run_fuzz

    lease = None if args.domain_id is not None else lease_domain(start=os.getpid())  # held until exit
    domain = args.domain_id if lease is None else lease.domain
    env = ros_environment(domain)
    os.environ.update({k: v for k, v in env.items() if k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                                                             "FASTRTPS_DEFAULT_PROFILES_FILE")})
    tmp = Path(tempfile.mkdtemp(prefix="fuzz_nodes-"))
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    t0 = time.monotonic()

    def progress(i, fz):
        print(f"[fuzz] {i}/{args.rounds} rounds, {fz.sets} input sets ({fz.malformed_sets} malformed, "
              f"{fz.bad_proposals} malformed proposals), {len(fz.failures)} failures, {len(fz.slow)} over 1 s, "
              f"{time.monotonic() - t0:.0f} s", flush=True)
    try:
        r = run_fuzz(env, ctx, tmp, args.rounds, seed=args.seed, progress=progress)
    finally:
        rclpy.try_shutdown(context=ctx)
    r["wall_s"] = round(time.monotonic() - t0, 1)
    r["failures_first"] = r.pop("failures")[:20]
    r["over_recovery_goal_count"] = len(r["over_recovery_goal"])
    r["over_recovery_goal"] = r["over_recovery_goal"][:20]
    print(json.dumps(r, indent=1, default=str))
    ok = (not r["failures_first"] and not r["approved_for_malformed"] and not r["decider_changes_for_malformed"]
          and not r["over_recovery_goal_count"] and INPUT_TIMEOUT <= r["silence_reported_s"] <= INPUT_TIMEOUT + DIAGNOSTICS_PERIOD + 0.3
          and all(g < 50 for g in r["memory_growth_mb"].values()))
    print(f"[fuzz] {'PASS' if ok else 'FAIL'}; node logs in {tmp}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
