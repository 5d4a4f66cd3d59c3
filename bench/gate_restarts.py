"""Restart the decider next to a running safety_gate with CPU hogs beside them: spurious watchdog KEEPs?

    .venv/bin/python bench/gate_restarts.py [--starts 20] [--kills 5] [--hogs 2] [--steady 3]

One gate runs throughout; ``--hogs`` processes spin a CPU each. ``--starts`` times: a decider
(always-LEFT test policy) is started, scenes are published at 10 Hz; once the decider answers,
``--steady`` seconds more; then it is stopped with SIGINT. Counted per start, between the
decider's first answered scene and its stop: liveliness-lost KEEPs (must be 0: the decider is
alive) and per-scene watchdog KEEPs (a proposal later than watchdog_timeout on the loaded machine).
Then ``--kills`` times: a decider is started, answers, and is killed with SIGKILL; reported is the
delay from the kill to the gate's liveliness KEEP (by the command's stamp; goal <= 200 ms).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "test"))

PROPOSAL = "/decider/output/proposal"
COMMANDS = "/safety_gate/output/command"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--hogs", type=int, default=2, help="CPU-spinning processes beside the nodes")
    ap.add_argument("--steady", type=float, default=3.0, help="[s] of scenes after the decider answers")
    ap.add_argument("--fresh-gate", action="store_true", help="start a new gate together with each decider")
    ap.add_argument("--gate-source", type=Path, default=None,
                    help="run the gate from this source tree instead (e.g. a worktree of an older commit, to compare)")
    args = ap.parse_args(argv)
    import rclpy
    from scene_decider_msgs.msg import LaneChangeCommand as Cmd

    from node_harness import (STARTUP_TIMEOUT, RosPeer, make_policy, node_command, remaps, simple_scene, start,
                              stamp_of, stop)
    from scene_decider.nodes.closed_loop import config_file
    from scene_decider.ros_domains import lease_domain
    from scene_decider.ros_env import ros_environment

    domain = lease_domain(start=os.getpid()).domain  # held (flock) until this process exits
    env = ros_environment(domain)
    os.environ.update({k: v for k, v in env.items() if k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                                                             "FASTRTPS_DEFAULT_PROFILES_FILE")})
    tmp = Path(tempfile.mkdtemp(prefix="gate_restarts-"))
    env["ROS_LOG_DIR"] = str(tmp / "ros_log")
    policy = make_policy(tmp / "left_policy", action=Cmd.LEFT)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    gate_env = dict(env)
    gate_cmd = node_command("scene_decider.nodes.safety_gate", "--params-file",
                            str(config_file("safety_gate.param.yaml")), *remaps("safety_gate", proposal=PROPOSAL),
                            "-p", "min_time_between_changes:=0.0")
    if args.gate_source is not None:  # -P: not the working directory's package, PYTHONPATH's
        gate_env["PYTHONPATH"] = f"{args.gate_source.resolve()}{os.pathsep}{env.get('PYTHONPATH', '')}"
        gate_cmd.insert(1, "-P")
    gate = start(gate_cmd, gate_env, tmp / "gate_0.log")
    t = RosPeer(ctx)
    commands = t.listen(COMMANDS)
    t0 = time.monotonic()
    results = {"starts": [], "kill_to_keep_ms": []}

    def run_decider(i: int):
        nonlocal gate
        if args.fresh_gate and i > 0:
            stop(gate)
            gate = start(gate_cmd, gate_env, tmp / f"gate_{i}.log")
        decider = start(node_command("scene_decider.nodes.decider", *remaps("decider"),
                                     params={"autostart": "true", "policy_path": str(policy)}),
                        env, tmp / f"decider_{i}.log")
        deadline = time.monotonic() + STARTUP_TIMEOUT
        first = None
        while first is None:
            if time.monotonic() > deadline or decider.poll() is not None:
                raise SystemExit(f"decider {i} did not answer (log {tmp / f'decider_{i}.log'})")
            scene = simple_scene(t.now())
            t.publish_scene(scene)
            t.spin(0.1)
            first = next((c for c in reversed(commands) if c.approved and stamp_of(c) >= scene.stamp - 1.0), None)
        return decider, stamp_of(first)

    try:
        t.wait_matched((gate,), outputs=(COMMANDS,))
        for i in range(args.starts):
            decider, t_first = run_decider(i)
            end = time.monotonic() + args.steady
            while time.monotonic() < end:
                t.publish_scene(simple_scene(t.now()))
                t.spin(0.1)
            t_stop = t.now()
            window = [c for c in commands if t_first <= stamp_of(c) < t_stop and c.reason == Cmd.REASON_WATCHDOG]
            lost = [c.reason_text for c in window if "liveliness" in c.reason_text]
            results["starts"].append({"liveliness_keeps": len(lost), "scene_watchdog_keeps": len(window) - len(lost),
                                      "texts": lost[:3]})
            stop(decider)
            t.spin(0.5)
            print(f"[restarts] start {i + 1}/{args.starts}: {len(lost)} liveliness KEEPs, "
                  f"{len(window) - len(lost)} per-scene watchdog KEEPs while alive, {time.monotonic() - t0:.0f} s",
                  flush=True)
        for k in range(args.kills):
            decider, _ = run_decider(args.starts + k)
            t.spin(1.0)
            n = len(commands)
            t_kill = time.time()
            os.killpg(decider.pid, signal.SIGKILL)
            decider.wait(timeout=10)
            t.wait_for("the liveliness KEEP", lambda n=n: any("liveliness" in c.reason_text for c in commands[n:]), 30.0)
            keep = next(c for c in commands[n:] if "liveliness" in c.reason_text)
            results["kill_to_keep_ms"].append(round((stamp_of(keep) - t_kill) * 1e3, 1))
            stop(decider)
            print(f"[restarts] kill {k + 1}/{args.kills}: KEEP {results['kill_to_keep_ms'][-1]} ms after SIGKILL",
                  flush=True)
        assert gate.poll() is None, "the gate died"
    finally:
        t.close()
        stop(gate)
        rclpy.try_shutdown(context=ctx)
        for h in hogs:
            h.kill()
    spurious = sum(s["liveliness_keeps"] for s in results["starts"])
    summary = {"starts": args.starts, "hogs": args.hogs, "spurious_liveliness_keeps": spurious,
               "per_scene_watchdog_keeps": sum(s["scene_watchdog_keeps"] for s in results["starts"]),
               "kill_to_keep_ms": results["kill_to_keep_ms"], "wall_s": round(time.monotonic() - t0, 1),
               "examples": [s["texts"] for s in results["starts"] if s["texts"]][:3], "logs": str(tmp)}
    print(json.dumps(summary, indent=1))
    ok = spurious == 0 and all(ms <= 200 for ms in results["kill_to_keep_ms"])
    print(f"[restarts] {'PASS' if ok else 'FAIL'}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
