"""Decision latency: the policy's own forward time, and object lists in -> command out over DDS.

    .venv/bin/python bench/latency.py                       # shipped DeepScene-Q policy, 500 DDS round trips
    .venv/bin/python bench/latency.py --policy PATH --n 2000 --rate 50

Part 1 (one process): scenes from a real Fast Lanes run in libsumo (60 vehicles), timed per call,
back to back (hot caches) and, for the two forward paths, one call every 50 ms as in the node:
    model forward    the network alone on prepared inputs (policy.model(x))
    q_values         input preparation + forward (Policy.q_values of one SceneFeatures)
    policy(scene)    features + preparation + forward (what the decider calls: validated=True, the scene
                     was validated in the message conversion, timed under msgs -> Scene)
    msgs -> Scene    scene_decider.nodes.convert.scene_from_messages (validation included)
    onnxruntime      the same network exported by scene_decider.export, in ONNX Runtime (1 thread)
Part 2 (three processes over DDS, localhost, a domain of its own): this script publishes the four
input messages of a scene stamped now, the ``decider`` and ``safety_gate`` processes answer; timed
from before the first publish to the arrival of the decider's proposal and of the gate's command
(measured in this process, so its own executor latency is included).

Goals (issue 6): forward <= 50 us p50, end-to-end <= 2 ms p99. Prints p50/p99/max, the machine and
the duration of the run.
"""
from __future__ import annotations

import argparse
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from scene_decider.machine import cpu_model

REPO = Path(__file__).resolve().parent.parent


def machine() -> str:
    model = cpu_model("unknown CPU")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{model}, {os.cpu_count()} cores, load {load:.2f}, Python {platform.python_version()}"


def stats(name: str, seconds: list[float], unit: str = "us") -> str:
    scale = {"us": 1e6, "ms": 1e3}[unit]
    a = np.array(seconds) * scale
    return (f"  {name:<22} p50 {np.percentile(a, 50):9.1f} {unit}   p99 {np.percentile(a, 99):9.1f} {unit}   "
            f"max {a.max():9.1f} {unit}   (n={len(a)})")


def sumo_scenes(n_scenes: int, seed: int):
    from sumo_bridge.sim import SumoSimulation

    sim = SumoSimulation("fast_lanes")
    sim.reset(seed=seed, n_vehicles=60)
    scenes = []
    for _ in range(n_scenes):
        scenes.append(sim.scene())
        sim.step(0)
    sim.close()
    return scenes


def bench_policy(policy_path: str, scenes, repeat: int, paced_n: int = 100) -> None:
    import torch

    from scene_decider.models import prepare_features
    from scene_decider.nodes.convert import scene_from_messages, scene_to_messages
    from scene_decider.deployed_policy import load_checked_policy

    torch.set_num_threads(1)
    pol = load_checked_policy(policy_path)
    feats = [pol.features(s) for s in scenes]
    msgs = [scene_to_messages(s) for s in scenes]
    prepared = [prepare_features([f], pol.model_config, pol.feature_config) for f in feats]
    k = len(scenes)
    for i in range(50):  # warm-up
        pol(scenes[i % k], validated=True)
    times = {"model forward": [], "q_values": [], "policy(scene)": [], "msgs -> Scene": []}
    with torch.inference_mode():
        for i in range(repeat):
            x = prepared[i % k]
            t0 = time.perf_counter()
            pol.model(x)
            times["model forward"].append(time.perf_counter() - t0)
    for i in range(repeat):
        f = feats[i % k]
        t0 = time.perf_counter()
        pol.q_values([f])
        times["q_values"].append(time.perf_counter() - t0)
    for i in range(repeat):
        s = scenes[i % k]
        t0 = time.perf_counter()
        pol(s, validated=True)
        times["policy(scene)"].append(time.perf_counter() - t0)
    for i in range(repeat):
        m = msgs[i % k]
        t0 = time.perf_counter()
        scene_from_messages(*m)
        times["msgs -> Scene"].append(time.perf_counter() - t0)
    try:  # the same network in ONNX Runtime (scene_decider.export), for comparison
        import tempfile

        import onnxruntime as ort

        from scene_decider.export import INPUT_NAMES, export_onnx, onnx_inputs

        with tempfile.TemporaryDirectory() as tmp:
            path = export_onnx(pol, Path(tmp) / "policy.onnx")
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = opts.inter_op_num_threads = 1
            sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        names = [i.name for i in sess.get_inputs()]
        feeds = [{k: v.numpy() for k, v in zip(INPUT_NAMES, onnx_inputs(pol, [f])) if k in names}
                 for f in feats]
        for i in range(50):
            sess.run(None, feeds[i % k])
        times["onnxruntime forward"] = []
        for i in range(repeat):
            t0 = time.perf_counter()
            sess.run(None, feeds[i % k])
            times["onnxruntime forward"].append(time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - optional comparison
        print(f"  (onnxruntime comparison skipped: {exc})")
    # the same calls one every 1/rate seconds, as in the node: caches and branch predictors go cold
    paced = {"policy(scene) @20 Hz": []}
    for i in range(paced_n):
        time.sleep(0.05)
        t0 = time.perf_counter()
        pol(scenes[i % k], validated=True)
        paced["policy(scene) @20 Hz"].append(time.perf_counter() - t0)
    if "onnxruntime forward" in times:
        paced["onnxruntime fwd @20 Hz"] = []
        for i in range(paced_n):
            time.sleep(0.05)
            t0 = time.perf_counter()
            sess.run(None, feeds[i % k])
            paced["onnxruntime fwd @20 Hz"].append(time.perf_counter() - t0)
    times.update(paced)
    n_veh = np.mean([len(s.vehicles) for s in scenes])
    print(f"policy {pol!r}, torch {torch.__version__}, 1 thread; scenes with {n_veh:.1f} vehicles on average")
    for name, values in times.items():
        print(stats(name, values))


def bench_dds(policy_path: str, scenes, n: int, rate: float, domain: int, backend: str = "torch") -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from scene_decider_msgs.msg import LaneChangeCommand

    from scene_decider.nodes import common
    from scene_decider.nodes.closed_loop import config_file
    from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages, seconds_to_stamp, stamp_to_ns
    from scene_decider.ros_env import ros_environment

    env = ros_environment(domain)
    os.environ.update({k: v for k, v in env.items() if k.startswith(("ROS_", "RMW_", "FASTRTPS_"))})
    topics = {t: f"/bench/{t}" for t in INPUT_TYPES}
    remap = lambda node: sum((["-r", f"{node}:~/input/{t}:={topic}"] for t, topic in topics.items()), [])  # noqa
    procs = [
        subprocess.Popen([sys.executable, "-m", "scene_decider.nodes.decider", "--ros-args", "--params-file",
                          str(config_file("decider.param.yaml")), "-p", f"policy_path:={policy_path}",
                          "-p", f"backend:={backend}",
                          *remap("decider")], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                         start_new_session=True),
        subprocess.Popen([sys.executable, "-m", "scene_decider.nodes.safety_gate", "--ros-args", "--params-file",
                          str(config_file("safety_gate.param.yaml")), *remap("safety_gate"), "-r",
                          "safety_gate:~/input/proposal:=/decider/output/proposal"], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True),
    ]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("latency_bench", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pubs = {t: node.create_publisher(INPUT_TYPES[t], topic, common.INPUT_PUB_QOS) for t, topic in topics.items()}
    sent: dict[int, int] = {}
    to_proposal: dict[int, int] = {}
    to_command: dict[int, int] = {}
    node.create_subscription(LaneChangeCommand, "/decider/output/proposal",
                             lambda m: to_proposal.setdefault(stamp_to_ns(m.header.stamp), time.perf_counter_ns()),
                             common.command_qos(depth=100))
    node.create_subscription(LaneChangeCommand, "/safety_gate/output/command",
                             lambda m: to_command.setdefault(stamp_to_ns(m.header.stamp), time.perf_counter_ns()),
                             common.command_qos(depth=100))
    from diagnostic_msgs.msg import DiagnosticArray

    diags: dict[str, dict[str, str]] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda a: diags.update(
        {st.name: {kv.key: kv.value for kv in st.values} for st in a.status}), 10)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (all(p.get_subscription_count() >= 2 for p in pubs.values())
                                                   and node.count_publishers("/safety_gate/output/command") > 0):
            ex.spin_once(timeout_sec=0.05)
        period = 1.0 / rate
        warmup = 20
        for i in range(n + warmup):
            scene = scenes[i % len(scenes)]
            stamp = node.get_clock().now().nanoseconds
            msgs = scene_to_messages(scene, stamp=seconds_to_stamp(stamp / 1e9))
            t0 = time.perf_counter_ns()
            for t in INPUT_TYPES:
                pubs[t].publish(getattr(msgs, t))
            if i >= warmup:
                sent[stamp_to_ns(msgs.ego.header.stamp)] = t0
            end = time.monotonic() + period
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=max(0.0, min(0.002, end - time.monotonic())))
        end = time.monotonic() + 1.5  # the last answers and one more /diagnostics period
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGINT)
                p.wait(timeout=10)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                p.kill()
    lat_p = [(to_proposal[s] - t0) / 1e9 for s, t0 in sent.items() if s in to_proposal]
    lat_c = [(to_command[s] - t0) / 1e9 for s, t0 in sent.items() if s in to_command]
    print(f"decider backend {backend}; {len(sent)} input sets at {rate:g} Hz; answered: {len(lat_p)} proposals, "
          f"{len(lat_c)} commands")
    if lat_p:
        print(stats("inputs -> proposal", lat_p, "ms"))
    if lat_c:
        print(stats("inputs -> command", lat_c, "ms"))
    for name, values in sorted(diags.items()):  # the nodes' own view (last 1000 decisions)
        own = {k: v for k, v in values.items() if "latency" in k}
        print(f"  {name}: " + ", ".join(f"{k} {v}" for k, v in own.items()))


def main(argv=None) -> int:
    from scene_decider.deployed_policy import shipped_policy

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", default=str(shipped_policy()), help="policy directory (default: the shipped one)")
    p.add_argument("--repeat", type=int, default=3000, help="calls per in-process measurement")
    p.add_argument("--n", type=int, default=500, help="DDS round trips")
    p.add_argument("--rate", type=float, default=20.0, help="[Hz] input sets per second over DDS")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--skip-dds", action="store_true")
    p.add_argument("--backend", nargs="+", default=["torch", "onnxruntime"], choices=("torch", "onnxruntime"),
                   help="decider backends to measure over DDS (default: both)")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    print(f"machine: {machine()}")
    scenes = sumo_scenes(100, args.seed)
    print("== policy, in process")
    bench_policy(args.policy, scenes, args.repeat)
    if not args.skip_dds:
        print("== object lists -> decider -> gate, over DDS (3 processes)")
        from scene_decider.ros_domains import lease_domain

        for i, backend in enumerate(args.backend):  # each backend on a domain of its own, held until exit
            domain = args.domain_id + i if args.domain_id is not None else \
                lease_domain(start=os.getpid() + i).domain
            bench_dds(args.policy, scenes, args.n, args.rate, domain, backend)
    print(f"duration {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
