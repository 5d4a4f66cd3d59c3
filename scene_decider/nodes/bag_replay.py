"""``bag_replay``: publish a recorded bag (see ``bag_record``) again, at recorded speed or as fast as possible.

    bag_replay bags/run1                                  # recorded speed, the bag's topics and names
    bag_replay bags/run1 --rate 4                         # four times faster
    bag_replay bags/run1 --fast --await /decider/output/proposal   # lossless as fast as the decider goes
    bag_replay bags/run1 --clock --remap /sumo_bridge/output/ego:=/perception/ego
    bag_replay bags/run1 --fast --clock stamps --await /decider/output/proposal   # a simulation bag

The exact recorded CDR bytes are published (no re-serialization), on the recorded topic names
(``--remap old:=new`` renames, ``--topics`` selects). ``--clock`` publishes ``/clock`` from the
recorded log times so nodes run with ``use_sim_time:=true`` see the recorded time, stamps and
staleness checks included. Log times are the recorder's reception times; when the bag comes from a
simulation that ran faster than real time, a few milliseconds of recorder lag are seconds of
simulated time, so ``--clock stamps`` sets the clock from the messages' header stamps instead
(what the SUMO bridge's own /clock did live): the replay is then independent of the recorder's
timing.

``--fast`` drops the pacing; because the decider subscribes with best-effort sensor QoS, bursts
can overflow its queue, so add ``--await TOPIC``: messages are grouped by their header stamp, and
before the next group is published the replay waits for a LaneChangeCommand with the previous
group's stamp on TOPIC (or ``--await-timeout``). Replaying the same bag this way gives the same
decisions every time.

Accepts a bag directory (``metadata.yaml`` + MCAP) or a single ``.mcap`` file.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml


def mcap_file(path: str | Path) -> Path:
    """The MCAP file of a bag directory (from metadata.yaml) or the file itself."""
    path = Path(path)
    if path.is_dir():
        meta = path / "metadata.yaml"
        if meta.is_file():
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / Path(p).name for p in info["relative_file_paths"]]
            if info.get("storage_identifier") != "mcap":
                raise ValueError(f"{meta}: storage {info.get('storage_identifier')!r} is not mcap")
            if len(files) != 1:
                raise ValueError(f"{meta}: {len(files)} storage files; this tool reads bags with one")
            return files[0]
        found = sorted(path.glob("*.mcap"))
        if len(found) == 1:
            return found[0]
        raise ValueError(f"{path}: no metadata.yaml and {len(found)} .mcap files")
    if path.suffix == ".mcap" and path.is_file():
        return path
    raise FileNotFoundError(f"{path}: not a bag directory or .mcap file")


def read_bag(path: str | Path, topics: list[str] | None = None):
    """(topic, type name, log time [ns], CDR bytes) of every message, in log-time order."""
    from mcap.reader import make_reader

    f = mcap_file(path)
    with open(f, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            if channel.message_encoding != "cdr":
                raise ValueError(f"{f}: channel {channel.topic} has encoding {channel.message_encoding!r}, not cdr")
            yield channel.topic, schema.name, message.log_time, message.data


def parse_args(argv):
    p = argparse.ArgumentParser(prog="bag_replay", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="bag directory or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1: recorded speed)")
    p.add_argument("--fast", action="store_true", help="no pacing: as fast as possible")
    p.add_argument("--topics", nargs="+", default=None, help="replay only these recorded topics")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW", help="publish OLD on NEW")
    p.add_argument("--clock", nargs="?", const="log", default=None, choices=("log", "stamps"),
                   help="publish /clock: from the recorded log times ('log', the default of --clock), or from the "
                        "header stamps ('stamps': before each stamped message, the clock is set to its stamp)")
    p.add_argument("--await", dest="await_topic", default=None, metavar="TOPIC",
                   help="after each group of messages with one header stamp, wait for a LaneChangeCommand "
                        "with that stamp on TOPIC")
    p.add_argument("--await-timeout", type=float, default=5.0, help="[s] longest wait per group (default 5)")
    p.add_argument("--wait-for-subscribers", type=int, default=1,
                   help="before starting, wait until every output topic has this many subscribers (default 1)")
    p.add_argument("--wait-timeout", type=float, default=60.0, help="[s] longest such wait (default 60)")
    p.add_argument("--delay", type=float, default=0.5,
                   help="[s] pause after the subscribers are found, before the first message (default 0.5): "
                        "discovery completes at both ends at slightly different times")
    args = p.parse_args(argv)
    if args.rate <= 0:
        p.error("--rate must be > 0")
    for r in args.remap:
        if ":=" not in r:
            p.error(f"--remap {r!r}: expected OLD:=NEW")
    return args


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from rclpy.utilities import remove_ros_args
    from rosgraph_msgs.msg import Clock
    from scene_decider_msgs.msg import LaneChangeCommand

    from scene_decider.nodes.bag_record import import_type
    from scene_decider.nodes.common import command_qos
    from scene_decider.nodes.convert import ns_to_stamp, stamp_to_ns

    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(argv)[1:])
    try:
        messages = list(read_bag(args.bag, args.topics))
    except (OSError, ValueError) as exc:
        print(f"bag_replay: {exc}", file=sys.stderr)
        return 2
    remap = dict(r.split(":=", 1) for r in args.remap)
    rclpy.init(args=argv)
    node = rclpy.create_node("bag_replay")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs, classes = {}, {}
    for topic, type_name, _, _ in messages:
        if topic not in pubs:
            classes[topic] = import_type(type_name)
            pubs[topic] = node.create_publisher(classes[topic], remap.get(topic, topic), qos)
    clock_pub = node.create_publisher(Clock, "/clock", 10) if args.clock else None
    answered: set[int] = set()
    if args.await_topic:
        node.create_subscription(LaneChangeCommand, args.await_topic,
                                 lambda m: answered.add(stamp_to_ns(m.header.stamp)), command_qos(depth=100))
    published = 0
    rc = 0
    try:
        deadline = time.monotonic() + args.wait_timeout
        while time.monotonic() < deadline and any(p.get_subscription_count() < args.wait_for_subscribers
                                                  for p in pubs.values()):
            executor.spin_once(timeout_sec=0.05)
        if args.await_topic:
            while time.monotonic() < deadline and node.count_publishers(args.await_topic) == 0:
                executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + args.delay
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        group_stamp: int | None = None

        def await_answer(stamp_ns: int) -> None:
            end = time.monotonic() + args.await_timeout
            while stamp_ns not in answered and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.005)
            if stamp_ns not in answered:
                node.get_logger().warning(f"no answer on {args.await_topic} for stamp {stamp_ns / 1e9:.9f} s "
                                          f"within {args.await_timeout} s")

        wall0 = time.monotonic()
        t0 = messages[0][2] if messages else 0
        clock_ns = 0
        for topic, _, log_time, data in messages:
            if not rclpy.ok():
                break
            stamp = None
            if args.await_topic or args.clock == "stamps":
                msg = deserialize_message(data, classes[topic])
                stamp = stamp_to_ns(msg.header.stamp) if hasattr(msg, "header") else None
            if args.await_topic:
                if stamp is not None and group_stamp is not None and stamp != group_stamp:
                    await_answer(group_stamp)
                if stamp is not None:
                    group_stamp = stamp
            if not args.fast:
                target = wall0 + (log_time - t0) / 1e9 / args.rate
                while time.monotonic() < target:
                    executor.spin_once(timeout_sec=min(0.01, max(0.0, target - time.monotonic())))
            if clock_pub is not None:
                new_clock = log_time if args.clock == "log" else (stamp if stamp is not None else clock_ns)
                if new_clock > clock_ns or args.clock == "log":
                    clock_ns = new_clock
                    clock_pub.publish(Clock(clock=ns_to_stamp(clock_ns)))
            pubs[topic].publish(data)
            published += 1
        if args.await_topic and group_stamp is not None:
            await_answer(group_stamp)
        else:  # give reliable writers a moment to deliver the tail
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 130
    finally:
        print(f"bag_replay: published {published} of {len(messages)} messages", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
