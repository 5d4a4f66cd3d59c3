"""``closed_loop``: the whole product in one command: SUMO bridge -> decider -> safety gate -> SUMO.

Starts ``sumo_bridge``, ``decider`` (on the scenario's shipped policy by default: DeepScene-Q for
Fast Lanes, Graph-Q for Highway) and
``safety_gate`` as three processes talking over DDS (localhost only, a domain of their own), runs a
Fast Lanes scenario for ``--duration`` simulated seconds in synchronous mode and prints the metrics:
mean speed, lane changes, time on the fast lanes, gate rejections, decision latency. Then it runs
the same scenario (same seed, same traffic) with SUMO's rule-based LC2013 controller driving the
ego, and prints both side by side.

    closed_loop                                     # defaults: fast_lanes, 60 vehicles, seed 0, 1000 s
    closed_loop --n-vehicles 90 --seed 3 --duration 300 --policy path/to/policy
    closed_loop --domain-id 42 --keep-logs logs/    # watch it: ROS_DOMAIN_ID=42, topics /sumo_bridge/output/*
    closed_loop --record bags/run1 --no-baseline    # also record inputs, proposals and commands (bag_record)
    closed_loop --foxglove --mode realtime          # watch it live in Foxglove: ws://localhost:8765 (live_view)

The bridge starts the simulation only once the decider and the gate (and, with ``--record``, the
recorder) subscribe to its outputs (``wait_for_nodes``), so recording does not change the run.

Exit status 0 when both runs finished, 1 when a node failed (its log is printed), 2 on bad options.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from scene_decider.nodes import node_processes
from scene_decider.nodes.input_topics import INPUT_TOPICS
from scene_decider.output_paths import path_problem
from scene_decider.ros_env import ros_environment
from scene_decider.safety.action_mask import DEFAULT_MASK, MASK_MODES
from sumo_bridge.drive_metrics import (
    DURATION_MAX,
    N_VEHICLES_RANGE,
    REALTIME_FACTOR_RANGE,
    SEED_RANGE,
    SYNC_TIMEOUT_RANGE,
    WAIT_TIMEOUT_MAX,
)

DOMAIN_ID_RANGE = (0, 101)  # scene_decider.ros_env.ros_environment's

REPO_CONFIG = Path(__file__).resolve().parent.parent.parent / "config"
BRIDGE = "/sumo_bridge"
#: remappings wiring the three nodes together (also used by launch/scene_decider.launch.py)
PROPOSAL = "/decider/output/proposal"
COMMAND = "/safety_gate/output/command"
#: what ``--record`` records: the bridge's four outputs, the decider's proposals, the gate's commands
RECORDED_TOPICS = (*(f"{BRIDGE}/output/{t}" for t in INPUT_TOPICS), PROPOSAL, COMMAND)


def config_file(name: str) -> Path:
    """config/<name> from the source tree, or from the package's share directory in a colcon install."""
    cand = REPO_CONFIG / name
    if cand.is_file():
        return cand
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("scene_decider")) / "config" / name


def input_remaps(node: str) -> list[str]:
    args = []
    for t in INPUT_TOPICS:
        args += ["-r", f"{node}:~/input/{t}:={BRIDGE}/output/{t}"]
    return args


def node_cmd(module: str, node: str, params_file: Path | None, params: dict, remaps: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    return cmd + remaps


def _tail(path: Path | None, n: int = 40) -> str:
    if path is None or not path.exists():
        return ""
    return "\n".join(path.read_text(errors="replace").splitlines()[-n:])


class NodeFailed(RuntimeError):
    pass


def run_bridge(args, env: dict, logs: Path, controller: str, metrics_file: Path, peers: list) -> dict:
    """Run the bridge until it finishes ``args.duration``; returns its metrics.

    ``peers``: (node name, process) of the nodes the bridge waits for before it starts (each must
    subscribe to all its outputs) and that must stay alive during the run.
    """
    params = {"scenario": args.scenario, "n_vehicles": args.n_vehicles, "seed": args.seed, "mode": args.mode,
              "controller": controller, "duration": float(args.duration), "metrics_file": str(metrics_file),
              "wait_for_nodes": ",".join(name for name, _ in peers) or "''", "wait_timeout": args.startup_timeout,
              "markers": "true", "realtime_factor": float(args.realtime_factor)}
    if args.sync_timeout is not None:
        params["sync_timeout"] = float(args.sync_timeout)
    remaps = [] if controller == "rule_based" else ["-r", f"sumo_bridge:~/input/command:={COMMAND}"]
    log = logs / f"sumo_bridge_{controller}.log"
    bridge = node_processes.start(node_cmd("sumo_bridge.node", "sumo_bridge", config_file("sumo_bridge.param.yaml"),
                                           params, remaps), env, log)
    try:
        deadline = time.monotonic() + args.timeout
        last_report = time.monotonic()
        while bridge.poll() is None:
            if time.monotonic() > deadline:
                raise NodeFailed(f"sumo_bridge did not finish within {args.timeout} s\n{_tail(log)}")
            for name, proc in peers:
                if proc.poll() is not None:
                    raise NodeFailed(f"{name} exited with {proc.returncode}\n{_tail(proc.log_path)}")
            if time.monotonic() - last_report > 10.0:
                last_report = time.monotonic()
                print(f"[closed_loop]   ... {controller} run still going ({_progress(log)})", flush=True)
            time.sleep(0.1)
        if bridge.returncode != 0 or not metrics_file.exists():
            raise NodeFailed(f"sumo_bridge exited with {bridge.returncode}\n{_tail(log)}")
        return json.loads(metrics_file.read_text())
    finally:
        node_processes.stop_all(bridge)


def viewer_port(log: Path, proc: subprocess.Popen, timeout: float) -> int | None:
    """The WebSocket port live_view states in its log (with ``--foxglove 0``, the one the system chose)."""
    import re

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        found = re.search(r"Foxglove WebSocket server on port (\d+)", log.read_text(errors="replace")
                          if log.exists() else "")
        if found:
            return int(found.group(1))
        time.sleep(0.1)
    return None


def _progress(log: Path) -> str:
    lines = [ln for ln in log.read_text(errors="replace").splitlines() if "progress" in ln] if log.exists() else []
    return lines[-1].split("]: ")[-1] if lines else "starting"


def _fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def print_table(learned: dict, rule: dict, policy: str, name: str = "learned policy") -> None:
    """Both runs side by side; without a rule-based run (``--no-baseline``, ``rule`` empty) the learned one alone."""
    rows = [
        ("mean speed [m/s]", "mean_speed_mps", ".3f"),
        ("time on fast lanes [%]", "fast_lane_share", ".1%"),
        ("lane changes", "lane_changes", "d"),
        ("proposed lane changes", "proposed_changes", "d"),
        ("approved by the gate", "approved_changes", "d"),
        ("gate rejections", "gate_rejections", "d"),
        ("refused by SUMO after approval", "sumo_refused", "d"),
        ("watchdog / fallback KEEPs", None, ""),
        ("sync timeouts (no command in time)", "sync_timeouts", "d"),
        ("decisions", "decisions", "d"),
        ("decision latency p50 [ms]", "latency_p50_ms", ".2f"),
        ("decision latency p99 [ms]", "latency_p99_ms", ".2f"),
        ("ego collisions", "ego_collisions", "d"),
    ]
    print()
    print(f"{'':34}{name + ' + gate':>22}" + (f"{'rule-based (LC2013)':>22}" if rule else ""))
    for label, key, spec in rows:
        if key is None:
            a = f"{learned['watchdog_keeps']} / {learned['fallback_keeps']}"
            b = "-"
        else:
            a = _fmt(learned.get(key), spec)
            b = _fmt(rule.get(key), spec) if key not in ("proposed_changes", "approved_changes", "gate_rejections",
                                                         "sumo_refused", "sync_timeouts", "latency_p50_ms",
                                                         "latency_p99_ms") else "-"
        print(f"{label:34}{a:>22}" + (f"{b:>22}" if rule else ""))
    if learned.get("gate_rejections_by_reason"):
        print(f"{'  rejections by reason':34}{json.dumps(learned['gate_rejections_by_reason'])}")
    print(f"\nscenario {learned['scenario']}, {learned['n_vehicles']} vehicles, seed {learned['seed']}, "
          f"{learned['sim_time_s']:.0f} s simulated per run; policy {policy}"
          + (f", action mask {learned['action_mask']}" if learned.get("action_mask") else ""))
    print("decision latency: wall time from the bridge publishing the object lists to the gate's command "
          "arriving (3 processes over DDS)")


def _bag_message_count(bag: Path) -> int:
    """The message count a finalized bag's metadata.yaml states."""
    import yaml

    return int(yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["message_count"])


def parse_args(argv):
    from scene_decider.deployed_policy import SCENARIO_POLICIES, shipped_policy

    p = argparse.ArgumentParser(prog="closed_loop", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="topics on the run's ROS_DOMAIN_ID (printed at start): "
                                       f"{BRIDGE}/output/{{vehicles,lanes,signs,ego,markers}}, {PROPOSAL}, {COMMAND}, "
                                       "/clock, /diagnostics")
    p.add_argument("--scenario", default="fast_lanes", choices=("fast_lanes", "highway"))
    p.add_argument("--n-vehicles", type=int, default=60,
                   help=f"traffic vehicles, {N_VEHICLES_RANGE[0]}..{N_VEHICLES_RANGE[1]} (default 60)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--duration", type=float, default=1000.0, help="simulated seconds per run (default 1000)")
    p.add_argument("--policy", default=None,
                   help="policy directory (default: the scenario's shipped policy, "
                        + ", ".join(f"{k}: {v}" for k, v in SCENARIO_POLICIES.items()) + ")")
    p.add_argument("--action-mask", default=DEFAULT_MASK, choices=MASK_MODES,
                   help="the decider's gate-check action mask (default %(default)s: the gate's check with the "
                        "mask's floors, leaving and never entering a lane that ends soon; gate: without the "
                        "lane-end rule; none: the paper's plain argmax)")
    p.add_argument("--mode", default="sync", choices=("sync", "realtime"),
                   help="sync: as fast as the nodes answer (default); realtime: wall-clock pacing")
    p.add_argument("--realtime-factor", type=float, default=1.0,
                   help="realtime mode: simulated seconds per wall second (default 1)")
    p.add_argument("--no-baseline", action="store_true", help="skip the rule-based comparison run")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: one that no other closed_loop or test run on "
                        "this machine holds, scene_decider/ros_domains.py)")
    p.add_argument("--keep-logs", type=Path, default=None, help="write node logs here (default: a temp dir)")
    p.add_argument("--json", type=Path, default=None, help="also write both runs' metrics to this JSON file")
    p.add_argument("--record", type=Path, default=None, metavar="DIR",
                   help="record the learned run (bridge outputs, proposals, commands) into the bag directory DIR "
                        "(bag_record; replay with bag_replay)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve a live Foxglove view of the learned run on this WebSocket port (default 8765; "
                        "live_view, layout config/foxglove_layout.json); with --mode realtime to watch at real speed")
    p.add_argument("--startup-timeout", type=float, default=120.0, help="[s] for the nodes to come up")
    p.add_argument("--sync-timeout", type=float, default=None,
                   help="[s] sync mode: wall time the bridge waits for each period's command before it applies KEEP "
                        "and counts a sync timeout (default: config/sumo_bridge.param.yaml's, 1 s; raise it on a "
                        "loaded machine so that every period is answered)")
    p.add_argument("--timeout", type=float, default=900.0, help="[s] wall-time limit of one run")
    args = p.parse_args(argv)
    if args.policy is None:
        args.policy = str(shipped_policy(SCENARIO_POLICIES[args.scenario]))
    problem = option_problem(args)
    if problem is not None:
        p.error(problem)
    return args


def _in(value, lo, hi) -> bool:
    """lo <= value <= hi for a finite value (NaN and inf are in no range)."""
    return math.isfinite(value) and lo <= value <= hi


def option_problem(args) -> str | None:
    """The first option value the bridge or the tools would refuse once started (one line), or None."""
    lo, hi = N_VEHICLES_RANGE
    if not lo <= args.n_vehicles <= hi:
        return f"--n-vehicles must be in [{lo}, {hi}] (the start slots of the ring), got {args.n_vehicles}"
    if not SEED_RANGE[0] <= args.seed <= SEED_RANGE[1]:
        return f"--seed must be in [{SEED_RANGE[0]}, {SEED_RANGE[1]}], got {args.seed}"
    if not (_in(args.duration, 0.0, DURATION_MAX) and args.duration > 0):
        return f"--duration must be > 0 and <= {DURATION_MAX:g} simulated seconds, got {args.duration:g}"
    if not _in(args.realtime_factor, *REALTIME_FACTOR_RANGE):
        return (f"--realtime-factor must be in [{REALTIME_FACTOR_RANGE[0]:g}, {REALTIME_FACTOR_RANGE[1]:g}], "
                f"got {args.realtime_factor:g}")
    if args.sync_timeout is not None and not _in(args.sync_timeout, *SYNC_TIMEOUT_RANGE):
        return (f"--sync-timeout must be in [{SYNC_TIMEOUT_RANGE[0]:g}, {SYNC_TIMEOUT_RANGE[1]:g}] s, "
                f"got {args.sync_timeout:g}")
    if not _in(args.startup_timeout, 0.0, WAIT_TIMEOUT_MAX):
        return f"--startup-timeout must be in [0, {WAIT_TIMEOUT_MAX:g}] s, got {args.startup_timeout:g}"
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return f"--timeout must be a finite number of seconds > 0, got {args.timeout:g}"
    if args.domain_id is not None and not DOMAIN_ID_RANGE[0] <= args.domain_id <= DOMAIN_ID_RANGE[1]:
        return f"--domain-id must be in [{DOMAIN_ID_RANGE[0]}, {DOMAIN_ID_RANGE[1]}] (ROS_DOMAIN_ID), got {args.domain_id}"
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        return f"--foxglove port must be in [0, 65535] (0: any free port), got {args.foxglove}"
    for opt, path, what in (("--record", args.record, "directory"), ("--keep-logs", args.keep_logs, "directory"),
                            ("--json", args.json, "file")):
        if path is None:
            continue
        problem = path_problem(path, what)
        if problem is not None:
            return f"{opt} {path}: {problem}"
    if args.record is not None and args.record.is_dir() and any(args.record.iterdir()):
        return f"--record {args.record}: exists and is not empty"
    return None


def main(argv=None) -> int:
    """The nodes run in sessions of their own (a terminal's Ctrl-C or a group kill reaches only us), so
    every way closed_loop ends stops them: Ctrl-C, SIGTERM (timeout, CI, docker stop, systemd), SIGHUP;
    also when one of these arrives while the nodes are being stopped (``node_processes.stop_all``)."""
    node_processes.STARTED.clear()
    previous = {sig: signal.signal(sig, node_processes.on_termination)
                for sig in node_processes.TERMINATION_SIGNALS}
    # SIGINT is Ctrl-C (KeyboardInterrupt) also when closed_loop was started ignoring it: `closed_loop &` from a
    # non-interactive shell sets SIGINT to SIG_IGN, and Python then installs no handler of its own. Installed
    # before the nodes start, so they do not inherit the SIG_IGN either (exec resets a handled signal, not an
    # ignored one).
    previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return _main(argv)
    except KeyboardInterrupt:  # the nodes were stopped in the finally blocks
        print(f"[closed_loop] interrupted; {node_processes.stopped_state()}", file=sys.stderr)
        return 130
    except node_processes.Terminated as exc:
        print(f"[closed_loop] terminated by {signal.Signals(exc.signum).name}; {node_processes.stopped_state()}",
              file=sys.stderr)
        return 128 + exc.signum
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def start_nodes(args, env: dict, logs: Path, nodes: dict) -> None:
    """Starts live_view (``--foxglove``), bag_record (``--record``), decider and safety_gate, in that order.

    Each goes into ``nodes`` (name -> process) as soon as it runs, so that the caller stops every one
    that started, also when a later start fails or a signal comes in between.
    """
    start = node_processes.start
    if args.foxglove is not None:
        nodes["live_view"] = start([sys.executable, "-m", "scene_decider.nodes.live_view", "--port", str(args.foxglove),
                                    "--ros-args", "-p", "use_sim_time:=true"], env, logs / "live_view.log")
    if args.record is not None:  # --all-at-once: once the bridge sees it subscribed, it records all topics
        nodes["bag_record"] = start([sys.executable, "-m", "scene_decider.nodes.bag_record", "-o", str(args.record),
                                     "--topics", *RECORDED_TOPICS, "--all-at-once", "--ros-args", "-p",
                                     "use_sim_time:=true"], env, logs / "bag_record.log")
    nodes["decider"] = start(node_cmd("scene_decider.nodes.decider", "decider", config_file("decider.param.yaml"),
                                      {"policy_path": args.policy, "use_sim_time": "true", "autostart": "true",
                                       "action_mask": args.action_mask},
                                      input_remaps("decider")), env, logs / "decider.log")
    nodes["safety_gate"] = start(node_cmd("scene_decider.nodes.safety_gate", "safety_gate",
                                          config_file("safety_gate.param.yaml"), {"use_sim_time": "true"},
                                          input_remaps("safety_gate") + ["-r", f"safety_gate:~/input/proposal:={PROPOSAL}"]),
                                 env, logs / "safety_gate.log")
    if "live_view" in nodes:
        port = viewer_port(logs / "live_view.log", nodes["live_view"], 30.0)
        print(f"[closed_loop] live view: ws://localhost:{port} (Foxglove: Open connection -> Foxglove WebSocket; "
              "layout config/foxglove_layout.json)" if port is not None else
              f"[closed_loop] live view: port not known yet, see {logs / 'live_view.log'}", flush=True)


def _main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from scene_decider.deployed_policy import load_checked_policy

    t0 = time.monotonic()
    try:
        pol = load_checked_policy(args.policy)
    except ValueError as exc:
        print(f"closed_loop: {exc}", file=sys.stderr)
        return 2
    lease = None  # without --domain-id: a domain no other closed loop or test run on this machine holds
    if args.domain_id is None:
        from scene_decider.ros_domains import lease_domain

        try:
            lease = lease_domain(start=os.getpid())
        except (RuntimeError, OSError) as exc:
            print(f"closed_loop: {exc}; give one with --domain-id", file=sys.stderr)
            return 2
    try:
        return _run(args, args.domain_id if lease is None else lease.domain, pol, t0)
    finally:
        if lease is not None:
            lease.release()


def _run(args, domain: int, pol, t0: float) -> int:
    """The learned run (nodes + bridge) and the rule-based one on ROS_DOMAIN_ID ``domain``; the exit status."""
    temp_logs = args.keep_logs is None  # removed after a successful run, kept (and named) after a failure
    logs = args.keep_logs or Path(tempfile.mkdtemp(prefix="closed_loop-"))
    logs.mkdir(parents=True, exist_ok=True)
    env = ros_environment(domain)
    env.setdefault("ROS_LOG_DIR", str(logs / "ros"))
    print(f"[closed_loop] ROS_DOMAIN_ID={domain}, logs in {logs}"
          + (" (removed after a successful run; --keep-logs DIR keeps them)" if temp_logs else ""), flush=True)
    print(f"[closed_loop] policy {args.policy} ({pol!r})", flush=True)
    from scene_decider.evaluation.groups import policy_name

    name = policy_name(pol.model_config)
    del pol
    nodes: dict[str, subprocess.Popen] = {}
    try:
        start_nodes(args, env, logs, nodes)
        runs = 1 if args.no_baseline else 2
        print(f"[closed_loop] run 1/{runs}: {args.scenario}, {args.n_vehicles} vehicles, seed {args.seed}, "
              f"{args.duration:.0f} s simulated, learned policy through the safety gate ({args.mode} mode)", flush=True)
        peers = [(n, nodes[n]) for n in ("decider", "safety_gate", "bag_record", "live_view") if n in nodes]
        learned = run_bridge(args, env, logs, "external", logs / "metrics_learned.json", peers)
    except NodeFailed as exc:
        print(f"[closed_loop] error: {exc}", file=sys.stderr)
        return 1
    finally:  # bag_record first: on SIGINT it finalizes the bag
        node_processes.stop_all(*(nodes.get(n) for n in ("bag_record", "live_view", "decider", "safety_gate")))
    recorder = nodes.get("bag_record")
    if recorder is not None:
        if recorder.returncode != 0:
            print(f"[closed_loop] error: bag_record exited with {recorder.returncode}\n{_tail(recorder.log_path)}",
                  file=sys.stderr)
            return 1
        print(f"[closed_loop] recorded {_bag_message_count(args.record)} messages to {args.record}", flush=True)
    rule: dict = {}
    if not args.no_baseline:
        print("[closed_loop] run 2/2: the same scenario, SUMO's rule-based controller (LC2013) drives the ego",
              flush=True)
        try:
            rule = run_bridge(args, env, logs, "rule_based", logs / "metrics_rule_based.json", [])
        except NodeFailed as exc:
            print(f"[closed_loop] error: {exc}", file=sys.stderr)
            return 1
    learned["policy"], learned["policy_arch"] = args.policy, name
    learned["action_mask"] = args.action_mask
    print_table(learned, rule, args.policy, name)
    print(f"[closed_loop] done in {time.monotonic() - t0:.1f} s wall time")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"learned": learned, "rule_based": rule}, indent=2))
    if temp_logs:
        shutil.rmtree(logs, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
