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

QoS: every topic is published reliable with a history of 100; the map topics (``LaneArray``,
``TrafficSignArray``) also transient-local, as the SUMO bridge publishes them, so a decider or gate
with ``sync_policy:=latest_map`` (whose map subscriptions are transient-local and match no volatile
publisher) gets them, and so does a node that subscribes after the map was published. Volatile
subscribers (``sync_policy:=exact``) match both.

Exit status: 0; 1 when nobody subscribed to any replayed topic, or when ``--await`` got no answer
at all; 2 for a bag that cannot be read (missing, truncated or corrupted MCAP (also one the
reader stops in early: fewer messages than its summary statistics state), malformed
metadata.yaml, a type not installed here or recorded with another definition of it: the RIHS01
hash of the stored definition differs from the installed type's) or an option that cannot work
(a ``--topics`` or ``--remap`` topic the bag lacks, nothing to replay, a non-finite or non-positive ``--rate``), with
one line naming the path or option; 130 on Ctrl-C.

Accepts a bag directory (``metadata.yaml`` + MCAP) or a single ``.mcap`` file.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from scene_decider.bag_reading import BagError, mcap_file  # BagError: the one bag_replay raises and reports

#: message types published transient-local (the map topics of the "latest_map" sync policy)
MAP_TYPES = ("LaneArray", "TrafficSignArray")


def bag_schemas(path: str | Path) -> dict[str, tuple[str, str, str]]:
    """topic -> (type name, schema encoding, schema text) of every channel in the bag's MCAP summary
    (channels without messages included)."""
    from scene_decider.bag_reading import mcap_summary

    return summary_schemas(mcap_summary(mcap_file(path)))


def summary_schemas(summary) -> dict[str, tuple[str, str, str]]:
    """:func:`bag_schemas` of an MCAP summary (None: a file without one, {})."""
    if summary is None:
        return {}
    out = {}
    for c in summary.channels.values():
        schema = summary.schemas.get(c.schema_id)
        out[c.topic] = ("", "", "") if schema is None else (
            schema.name, schema.encoding, schema.data.decode("utf-8", errors="replace"))
    return out


def schema_problem(topic: str, type_name: str, encoding: str, text: str) -> str | None:
    """Why the definition of ``type_name`` in an MCAP schema (``encoding``, ``text``) is not the installed one
    (:func:`scene_decider.bag_reading.definition_problem`, RIHS01 hashes); None if it is. Only ``ros2msg`` schemas
    are checked (the summary of the file carries no stated hash for an IDL text rosbags cannot parse)."""
    from scene_decider.bag_reading import definition_problem as problem
    from scene_decider.bag_reading import typestore_for

    if encoding != "ros2msg" or not text:
        return None
    try:
        installed = typestore_for([type_name])
    except (FileNotFoundError, ValueError):
        return None  # not installed here: import_type says so
    parts = type_name.split("/")
    full = f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else type_name
    return problem(topic, full, text, installed)


def read_bag(path: str | Path, topics: list[str] | None = None, schemas: dict | None = None):
    """(topic, type name, log time [ns], CDR bytes) of every message, in log-time order.

    A truncated or corrupted file raises :class:`BagError` naming it, also when the reader stops
    early without an error (a damaged record inside a chunk): after the last message the counts
    read are compared with the message counts of the file's summary statistics. ``schemas``, a dict,
    gets :func:`bag_schemas` from that same read of the summary, once every message is read.
    """
    from mcap.reader import make_reader

    from scene_decider.bag_reading import short_read, summary_counts

    f = mcap_file(path)
    try:
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            read: dict[str, int] = {}
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                if channel.message_encoding != "cdr":
                    raise BagError(f"{f}: channel {channel.topic} has encoding {channel.message_encoding!r}, not cdr")
                if schema is None or not schema.name:
                    raise BagError(f"{f}: channel {channel.topic} has no schema (no message type)")
                read[channel.topic] = read.get(channel.topic, 0) + 1
                yield channel.topic, schema.name, message.log_time, message.data
            summary = reader.get_summary()  # read once by iter_messages, kept by the reader
            if schemas is not None:
                schemas.update(summary_schemas(summary))
            if summary is not None:
                wanted = [c.topic for c in summary.channels.values() if topics is None or c.topic in topics]
                problem = short_read(summary_counts(summary), read, wanted)
                if problem is not None:
                    raise BagError(f"{f}: {problem}; not replaying part of it")
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - untrusted bytes: any failure is an unreadable file
        raise BagError(f"{f}: not a readable MCAP file, truncated or corrupted? ({type(exc).__name__}: "
                       f"{' '.join(str(exc).split()) or 'no detail'})") from None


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


def topic_name_problem(name: str) -> str | None:
    """Why ``name`` cannot be published on; a relative name is checked as expanded (``bad//x``: ``/bad//x``)."""
    from scene_decider.nodes.common import topic_name_problem as problem  # rclpy, imported when needed

    found = problem(name)
    if found is None and name and not name.startswith(("/", "~")):
        found = problem("/" + name)
    return found


def parse_args(argv):
    p = argparse.ArgumentParser(prog="bag_replay", description=__doc__.split("\n\n")[0],
                                epilog="topics: publishes each recorded topic (or its --remap name) with the "
                                       "recorded type, reliable, depth 100; /clock (rosgraph_msgs/Clock) with "
                                       "--clock; subscribes to the --await topic (LaneChangeCommand). Exit status 0; "
                                       "1 when nobody listened or --await got no answer; 2 for an unreadable bag or a bad option. "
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
                   help="before starting, wait until every output topic (and /clock with --clock) has this many "
                        "subscribers (default 1), and the --await topic a publisher")
    p.add_argument("--wait-timeout", type=float, default=60.0,
                   help="[s] longest such wait (default 60); then the replay starts anyway and says what was missing")
    p.add_argument("--delay", type=float, default=0.5,
                   help="[s] pause after the subscribers are found, before the first message (default 0.5): "
                        "discovery completes at both ends at slightly different times")
    args = p.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0):
        p.error(f"--rate must be a finite number > 0 (--fast for no pacing), got {args.rate:g}")
    for opt in ("await_timeout", "wait_timeout", "delay"):
        v = getattr(args, opt)
        if not (math.isfinite(v) and v >= 0):
            p.error(f"--{opt.replace('_', '-')} must be a finite number of seconds >= 0, got {v:g}")
    if args.wait_for_subscribers < 0:
        p.error(f"--wait-for-subscribers must be >= 0, got {args.wait_for_subscribers}")
    names = [("--topics", t) for t in args.topics or ()] + ([("--await", args.await_topic)] if args.await_topic else [])
    for r in args.remap:
        old, sep, new = r.partition(":=")
        if not sep:
            p.error(f"--remap {r!r}: expected OLD:=NEW")
        names += [("--remap", old), ("--remap", new)]
    for opt, name in names:
        problem = topic_name_problem(name)
        if problem is not None:
            p.error(f"{opt} {name!r}: not a topic name ({problem})")
    return args


def load_units(args) -> tuple[dict, list[tuple[int | None, list[tuple]]], int]:
    """(topic -> message class, publish units (stamp, messages), message count) for the options ``args``.

    With ``--await`` or ``--clock stamps`` the units are the stamp groups of :func:`group_by_stamp`,
    else one unit per message in log-time order. The ``--await`` topic itself is not replayed.
    """
    from scene_decider.nodes.bag_record import import_type

    try:
        schemas: dict[str, tuple[str, str, str]] = {}
        messages = list(read_bag(args.bag, args.topics, schemas))
        recorded = {t: v[0] for t, v in schemas.items()}
    except OSError as exc:
        raise BagError(f"{args.bag}: {exc.strerror or exc}") from None
    recorded.update({m[0]: m[1] for m in messages})
    listing = ", ".join(sorted(recorded)) or "none"
    for opt, names in (("--topics", args.topics or ()), ("--remap", [r.split(":=", 1)[0] for r in args.remap])):
        absent = [t for t in names if t not in recorded]
        if absent:
            raise BagError(f"{opt} {' '.join(absent)}: not in the bag {args.bag} (its topics: {listing})")
    classes = {}
    for topic, type_name, _, _ in messages:
        if topic in classes:
            continue
        problem = topic_name_problem(topic)
        if problem is not None:
            raise BagError(f"{args.bag}: recorded topic {topic!r} is not a ROS topic name ({problem})")
        try:
            classes[topic] = import_type(type_name)
        except (ImportError, AttributeError, ValueError) as exc:
            raise BagError(f"{args.bag}: topic {topic} has message type {type_name!r}, which is not installed here "
                           f"({type(exc).__name__}: {exc})") from None
        _, encoding, text = schemas.get(topic, ("", "", ""))
        problem = schema_problem(topic, type_name, encoding, text)
        if problem is not None:  # its bytes would reach no typed subscriber of the installed type
            raise BagError(f"{args.bag}: {problem}")
    if args.await_topic in classes:  # our own publications must not count as answers
        print(f"bag_replay: not replaying {args.await_topic}, the --await topic", flush=True)
        messages = [m for m in messages if m[0] != args.await_topic]
        del classes[args.await_topic]
    if not messages:
        what = f"on {' '.join(args.topics)}" if args.topics else "at all"
        raise BagError(f"{args.bag}: no messages to replay {what} (its topics: {listing})")
    if not (args.await_topic or args.clock == "stamps"):
        return classes, [(None, [m]) for m in messages], len(messages)
    try:
        stamps = [header_stamp(m[3], classes[m[0]]) for m in messages]
    except Exception as exc:  # rclpy raises its RMWError for bytes that do not match the type
        raise BagError(f"{args.bag}: a message does not deserialize as its recorded type (recorded with another "
                       f"definition of the message?): {str(exc).splitlines()[0]}") from exc
    return classes, group_by_stamp(messages, stamps), len(messages)


class Replay:
    """The replaying node: one publisher per topic, /clock, the --await subscription, and the counts."""

    def __init__(self, args, classes: dict, node) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from scene_decider_msgs.msg import LaneChangeCommand

        from scene_decider.nodes.common import command_qos
        from scene_decider.nodes.convert import stamp_to_ns

        self.args, self._clock_cls = args, Clock
        self.remap = dict(r.split(":=", 1) for r in args.remap)
        self.node = node
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        qos = {latched: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
               for latched in (False, True)}
        self.pubs = {t: self.node.create_publisher(cls, self.remap.get(t, t), qos[cls.__name__ in MAP_TYPES])
                     for t, cls in classes.items()}
        self.clock_pub = self.node.create_publisher(Clock, "/clock", 10) if args.clock else None
        self.answered: set[int] = set()
        if args.await_topic:
            self.node.create_subscription(LaneChangeCommand, args.await_topic,
                                          lambda m: self.answered.add(stamp_to_ns(m.header.stamp)),
                                          command_qos(depth=100))
        self.listeners = {t: 0 for t in self.pubs}  # most subscribers seen while publishing
        self.published = self.awaited = self.unanswered = 0

    def spin(self, timeout: float) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def _clock(self, ns: int) -> None:
        from scene_decider.nodes.convert import ns_to_stamp

        self.clock_pub.publish(self._clock_cls(clock=ns_to_stamp(ns)))

    def play(self, units: list[tuple[int | None, list[tuple]]]) -> None:
        """Publish every unit (paced unless --fast), waiting for each stamp's answer with --await."""
        import rclpy

        args = self.args
        t0 = units[0][1][0][2] if units else 0
        wall0, clock_ns, due_ns = time.monotonic(), 0, t0
        for stamp, group in units:
            if not rclpy.ok():
                break
            due_ns = max(due_ns, max(m[2] for m in group))  # a group is due when its last message was logged
            if not args.fast:
                target = wall0 + (due_ns - t0) / 1e9 / args.rate
                while time.monotonic() < target:
                    self.spin(min(0.01, max(0.0, target - time.monotonic())))
            if self.clock_pub is not None and args.clock == "stamps" and stamp is not None and stamp > clock_ns:
                clock_ns = stamp
                self._clock(clock_ns)
            for topic, _, log_time, data in group:
                if self.clock_pub is not None and args.clock == "log":
                    self._clock(log_time)
                self.listeners[topic] = max(self.listeners[topic], self.pubs[topic].get_subscription_count())
                self.pubs[topic].publish(data)
                self.published += 1
            if args.await_topic and stamp is not None:
                self.awaited += 1
                self.unanswered += not self._await_answer(stamp)
        if not args.await_topic:  # give reliable writers a moment to deliver the tail
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                self.spin(0.05)

    def _await_answer(self, stamp_ns: int) -> bool:
        end = time.monotonic() + self.args.await_timeout
        while stamp_ns not in self.answered and time.monotonic() < end:
            self.spin(0.005)
        if stamp_ns not in self.answered:
            self.node.get_logger().warning(f"no answer on {self.args.await_topic} for stamp {stamp_ns / 1e9:.9f} s "
                                           f"within {self.args.await_timeout} s")
        return stamp_ns in self.answered

    def report(self, total: int) -> bool:
        """Print the summary (and who did not listen or answer); True when the replay failed."""
        args = self.args
        summary = f"bag_replay: published {self.published} of {total} messages"
        if args.await_topic:
            summary += f"; {self.awaited - self.unanswered} of {self.awaited} stamps answered on {args.await_topic}"
        print(summary, flush=True)
        deaf = [self.remap.get(t, t) for t, n in self.listeners.items() if n == 0]
        if self.published and deaf:
            print(f"bag_replay: nobody listened on {', '.join(deaf)}", file=sys.stderr, flush=True)
        failed = bool(self.published and len(deaf) == len(self.listeners))
        if args.await_topic and self.awaited and self.unanswered == self.awaited:
            print(f"bag_replay: no answer on {args.await_topic} for any of {self.awaited} stamps", file=sys.stderr,
                  flush=True)
            failed = True
        return failed


def main(argv=None) -> int:
    import rclpy
    from rclpy.exceptions import NameValidationException
    from rclpy.executors import ExternalShutdownException

    from scene_decider.nodes.bag_record import create_tool_node
    from scene_decider.nodes.common import init_tool, own_args, ros_argv

    argv = sys.argv if argv is None else argv
    args = parse_args(own_args(argv))
    try:
        classes, units, total = load_units(args)
    except BagError as exc:
        print(f"bag_replay: {exc}", file=sys.stderr)
        return 2
    problem = init_tool(ros_argv(argv), "bag_replay")
    if problem is None:
        node, problem = create_tool_node("bag_replay", "bag_replay")
    if problem is None:
        try:
            replay = Replay(args, classes, node)
        except NameValidationException as exc:  # a remapped name rcl refuses after expansion
            problem = f"bag_replay: cannot publish: {' '.join(str(exc).split())}"
            node.destroy_node()
    if problem is not None:
        print(problem, file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    rc = 0
    try:
        _wait_for_peers(replay.node, replay.spin, replay.pubs, args, replay.clock_pub)
        replay.play(units)
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 130
    finally:
        if replay.report(total) and rc == 0:
            rc = 1
        replay.node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _wait_for_peers(node, spin, pubs: dict, args, clock_pub=None) -> None:
    """Wait (at most ``--wait-timeout``) for subscribers on every output (``/clock`` too with ``--clock``) and a
    publisher on ``--await``."""
    deadline = time.monotonic() + args.wait_timeout
    said = False

    def missing() -> list[str]:
        out = [f"a subscriber of {p.topic_name}" for p in pubs.values()
               if p.get_subscription_count() < args.wait_for_subscribers]
        if clock_pub is not None and args.wait_for_subscribers and clock_pub.get_subscription_count() == 0:
            out.append("a subscriber of /clock (a node with use_sim_time:=true)")  # else its first ticks are lost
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
        print(f"bag_replay: after {args.wait_timeout:g} s still missing: {', '.join(missing())}; replaying anyway",
              file=sys.stderr, flush=True)
    end = time.monotonic() + args.delay
    while time.monotonic() < end:
        spin(0.02)


if __name__ == "__main__":
    raise SystemExit(main())
