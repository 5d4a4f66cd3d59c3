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
can overflow its queue, so add ``--await TOPIC``: messages are grouped by their header stamp (not
by the order the recorder received them: a recorder that lags may log one scene's EgoState after
the next scene's other inputs), the groups are published in stamp order, and before the next group
the replay waits for a LaneChangeCommand with the previous group's stamp on TOPIC (or
``--await-timeout``). Replaying the same bag this way gives the same decisions as the live run,
every time. Messages without a header ride with the group of the stamped message before them.
Without ``--await`` and ``--clock stamps`` messages are replayed in recorded (log-time) order.

Exit status: 0; 1 when nobody subscribed to any replayed topic, or when ``--await`` got no answer
at all; 2 for a bag that cannot be read; 130 on Ctrl-C.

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


def header_stamp(data: bytes, cls) -> int | None:
    """The header stamp [ns] of a CDR message of class ``cls``; None for a type without a header."""
    from rclpy.serialization import deserialize_message

    from scene_decider.nodes.convert import stamp_to_ns

    msg = deserialize_message(data, cls)
    return stamp_to_ns(msg.header.stamp) if hasattr(msg, "header") else None


def group_by_stamp(messages: list[tuple], stamps: list[int | None]) -> list[tuple[int | None, list[tuple]]]:
    """(stamp, messages) groups in stamp order; each group keeps its messages' recorded order.

    ``messages`` are in log-time order, ``stamps[i]`` is message i's header stamp [ns] or None (no
    header: it joins the group of the stamped message logged before it, or the first group).
    """
    keyed, last = [], None
    for i, stamp in enumerate(stamps):
        if stamp is not None:
            last = stamp
        keyed.append((last, i))
    first = next((k for k, _ in keyed if k is not None), None)
    keyed = [(first if k is None else k, i) for k, i in keyed]
    groups: dict[int | None, list[tuple]] = {}
    for key, i in sorted(keyed, key=lambda x: (x[0] is not None, x[0] or 0, x[1])):
        groups.setdefault(key, []).append(messages[i])
    return list(groups.items())


def parse_args(argv):
    p = argparse.ArgumentParser(prog="bag_replay", description=__doc__.split("\n\n")[0],
                                epilog="topics: publishes each recorded topic (or its --remap name) with the "
                                       "recorded type, reliable, depth 100; /clock (rosgraph_msgs/Clock) with "
                                       "--clock; subscribes to the --await topic (LaneChangeCommand). Exit status 0; "
                                       "1 when nobody listened or --await got no answer; 2 for an unreadable bag. "
                                       "ROS arguments after --ros-args.")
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
    from rosgraph_msgs.msg import Clock
    from scene_decider_msgs.msg import LaneChangeCommand

    from scene_decider.nodes.bag_record import import_type
    from scene_decider.nodes.common import command_qos, own_args, ros_argv
    from scene_decider.nodes.convert import ns_to_stamp, stamp_to_ns

    argv = sys.argv if argv is None else argv
    args = parse_args(own_args(argv))
    try:
        messages = list(read_bag(args.bag, args.topics))
        classes = {topic: import_type(type_name) for topic, type_name, _, _ in messages}
    except (OSError, ValueError, ImportError, AttributeError) as exc:
        print(f"bag_replay: {exc}", file=sys.stderr)
        return 2
    if args.await_topic in classes:  # our own publications must not count as answers
        print(f"bag_replay: not replaying {args.await_topic}, the --await topic", flush=True)
        messages = [m for m in messages if m[0] != args.await_topic]
    grouped = bool(args.await_topic) or args.clock == "stamps"
    if grouped:
        try:
            stamps = [header_stamp(m[3], classes[m[0]]) for m in messages]
        except Exception as exc:  # rclpy raises its RMWError for bytes that do not match the type
            print(f"bag_replay: {args.bag}: a message does not deserialize as its recorded type (recorded with "
                  f"another definition of the message?): {str(exc).splitlines()[0]}", file=sys.stderr)
            return 2
        units = group_by_stamp(messages, stamps)
    else:
        units = [(None, [m]) for m in messages]
    remap = dict(r.split(":=", 1) for r in args.remap)
    rclpy.init(args=ros_argv(argv))
    node = rclpy.create_node("bag_replay")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spin = lambda t: executor.spin_once(timeout_sec=t)  # noqa: E731
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs = {topic: node.create_publisher(cls, remap.get(topic, topic), qos) for topic, cls in classes.items()
            if topic != args.await_topic}
    clock_pub = node.create_publisher(Clock, "/clock", 10) if args.clock else None
    answered: set[int] = set()
    if args.await_topic:
        node.create_subscription(LaneChangeCommand, args.await_topic,
                                 lambda m: answered.add(stamp_to_ns(m.header.stamp)), command_qos(depth=100))
    listeners = {topic: 0 for topic in pubs}  # most subscribers seen while publishing
    published, awaited, unanswered = 0, 0, 0
    rc = 0
    try:
        _wait_for_peers(node, spin, pubs, args)

        def await_answer(stamp_ns: int) -> bool:
            end = time.monotonic() + args.await_timeout
            while stamp_ns not in answered and time.monotonic() < end:
                spin(0.005)
            if stamp_ns not in answered:
                node.get_logger().warning(f"no answer on {args.await_topic} for stamp {stamp_ns / 1e9:.9f} s "
                                          f"within {args.await_timeout} s")
            return stamp_ns in answered

        wall0 = time.monotonic()
        t0 = messages[0][2] if messages else 0
        clock_ns = 0
        due_ns = t0
        for stamp, group in units:
            if not rclpy.ok():
                break
            due_ns = max(due_ns, max(m[2] for m in group))  # a group is due when its last message was logged
            if not args.fast:
                target = wall0 + (due_ns - t0) / 1e9 / args.rate
                while time.monotonic() < target:
                    spin(min(0.01, max(0.0, target - time.monotonic())))
            if clock_pub is not None and args.clock == "stamps" and stamp is not None and stamp > clock_ns:
                clock_ns = stamp
                clock_pub.publish(Clock(clock=ns_to_stamp(clock_ns)))
            for topic, _, log_time, data in group:
                if clock_pub is not None and args.clock == "log":
                    clock_pub.publish(Clock(clock=ns_to_stamp(log_time)))
                listeners[topic] = max(listeners[topic], pubs[topic].get_subscription_count())
                pubs[topic].publish(data)
                published += 1
            if args.await_topic and stamp is not None:
                awaited += 1
                unanswered += not await_answer(stamp)
        if not args.await_topic:  # give reliable writers a moment to deliver the tail
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                spin(0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 130
    finally:
        summary = f"bag_replay: published {published} of {len(messages)} messages"
        if args.await_topic:
            summary += f"; {awaited - unanswered} of {awaited} stamps answered on {args.await_topic}"
        print(summary, flush=True)
        deaf = [remap.get(t, t) for t, n in listeners.items() if n == 0]
        if published and deaf:
            print(f"bag_replay: nobody listened on {', '.join(deaf)}", file=sys.stderr, flush=True)
        failed = bool(published and len(deaf) == len(listeners))
        if args.await_topic and awaited and unanswered == awaited:
            print(f"bag_replay: no answer on {args.await_topic} for any of {awaited} stamps", file=sys.stderr,
                  flush=True)
            failed = True
        if rc == 0 and failed:
            rc = 1
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _wait_for_peers(node, spin, pubs: dict, args) -> None:
    """Wait (at most ``--wait-timeout``) for subscribers on every output and a publisher on ``--await``."""
    deadline = time.monotonic() + args.wait_timeout
    said = False

    def missing() -> list[str]:
        out = [p.topic_name for p in pubs.values() if p.get_subscription_count() < args.wait_for_subscribers]
        if args.await_topic and node.count_publishers(args.await_topic) == 0:
            out.append(f"a publisher of {args.await_topic}")
        return out

    t0 = time.monotonic()
    while time.monotonic() < deadline and missing():
        if not said and time.monotonic() - t0 > 2.0:
            said = True
            print(f"bag_replay: waiting up to {args.wait_timeout:g} s for {', '.join(missing())}", flush=True)
        spin(0.05)
    if missing():
        print(f"bag_replay: after {args.wait_timeout:g} s still no {', '.join(missing())}; replaying anyway",
              file=sys.stderr, flush=True)
    end = time.monotonic() + args.delay
    while time.monotonic() < end:
        spin(0.02)


if __name__ == "__main__":
    raise SystemExit(main())
