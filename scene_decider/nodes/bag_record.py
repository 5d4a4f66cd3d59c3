"""``bag_record``: record topics into a rosbag2 bag with MCAP storage (``rosbags.rosbag2.Writer``).

    bag_record -o bags/run1                          # the bridge's four input topics
    bag_record -o bags/run1 --topics /sumo_bridge/output/vehicles /decider/output/proposal
    bag_record -o bags/run1 --duration 60 --ros-args -p use_sim_time:=true

A bag is a directory holding ``<name>.mcap`` and ``metadata.yaml`` (rosbag2 format version 9,
storage ``mcap``), the layout ``ros2 bag record -s mcap`` writes, so ``ros2 bag play <dir>``,
``ros2 bag info``, the ``rosbags`` reader and ``mcap_ros2.reader`` all read it. The writer is
``rosbags``' (with ``rosbags.typesys`` for each type's ``ros2msg`` definition and RIHS01 hash, the
same hash rosidl generates); each message is stored as the exact CDR bytes the publisher sent
(``raw=True`` subscriptions; ``serialize_message`` would add trailing bytes). Log and publish times
are the recorder's node clock at reception [ns] (sim time with ``use_sim_time:=true``).

Recording starts for a topic as soon as a publisher of it is discovered and stops on Ctrl-C
(SIGINT/SIGTERM), after ``--duration`` seconds or ``--max-messages`` messages; the bag is finalized
in every case. A recorder that is killed (SIGKILL, power loss, out of memory) cannot finalize: the
MCAP file then lacks its summary and ``metadata.yaml`` is missing, and the tools refuse it as
truncated. To lose little, the writer closes an MCAP chunk every ``CHUNK_BYTES`` (64 KiB) and at
least every ``FLUSH_PERIOD_S`` (1 s) and hands it to the OS (flushed; fsync-ed once a second), so
``scene-decider recover-bag BAG OUT`` gets back all but the last second or so.
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import signal
import sys
import time
from pathlib import Path

from scene_decider.bag_reading import typestore_for

CHUNK_BYTES = 64 * 1024  # close an MCAP chunk (a unit a killed recorder's file keeps whole) at this size
FLUSH_PERIOD_S = 1.0  # [s] and at least this often, flushed to the OS (and fsync-ed)
DEFAULT_TOPICS = ("/sumo_bridge/output/vehicles", "/sumo_bridge/output/lanes", "/sumo_bridge/output/signs",
                  "/sumo_bridge/output/ego")
METADATA_VERSION = 9


# ------------------------------------------------------------------------------ message types

def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS message type name: {type_name!r}")


def import_type(type_name: str):
    """``pkg/msg/Type`` (or ``pkg/Type``) -> the Python message class."""
    pkg, sub, name = _split(type_name)
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def rosbags_qos(profiles) -> list:
    """rclpy QoS profiles -> ``rosbags`` Qos tuples (the ``offered_qos_profiles`` of a topic)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def dur(d) -> QosTime:
        ns = getattr(d, "nanoseconds", 0)
        if ns <= 0 or ns >= 2 ** 63 - 1:  # rmw's "infinite"
            return QosTime(2147483647, 4294967295)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return [Qos(QosHistory(int(q.history)), int(q.depth), QosReliability(int(q.reliability)),
                QosDurability(int(q.durability)), dur(q.deadline), dur(q.lifespan), QosLiveliness(int(q.liveliness)),
                dur(q.liveliness_lease_duration), bool(q.avoid_ros_namespace_conventions)) for q in profiles]


# ------------------------------------------------------------------------------ the bag writer

class BagWriter:
    """One rosbag2 bag directory (MCAP storage) through ``rosbags.rosbag2.Writer``; call :meth:`close`."""

    def __init__(self, directory: str | Path, overwrite: bool = False) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.dir = Path(directory)
        if self.dir.exists() or self.dir.is_symlink():
            if not self.dir.is_dir():
                raise FileExistsError(f"bag directory {self.dir} exists and is not a directory")
            if any(self.dir.iterdir()) and not overwrite:
                raise FileExistsError(f"bag directory {self.dir} exists and is not empty")
            if any(f.is_dir() for f in self.dir.iterdir()):
                raise FileExistsError(f"bag directory {self.dir} holds sub-directories; not overwriting")
            for f in self.dir.iterdir():
                f.unlink()
            self.dir.rmdir()  # the writer creates it
        ancestor = self.dir.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise FileExistsError(f"cannot create bag directory {self.dir}: {ancestor} is not a directory")
        self.dir.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.dir, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self.file = self.dir / f"{self.dir.name}.mcap"
        self.topics: dict[str, dict] = {}
        self.count = 0
        self.closed = False
        self._store = None
        self._flushed_at = time.monotonic()

    def add_topic(self, topic: str, type_name: str, offered_qos=()) -> None:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``); ``offered_qos``: rclpy QoS profiles."""
        if topic in self.topics:
            return
        full = "/".join(_split(type_name))
        self._store = typestore_for([full], self._store)
        conn = self._writer.add_connection(topic, full, typestore=self._store,
                                           offered_qos_profiles=rosbags_qos(offered_qos))
        self.topics[topic] = {"type": full, "connection": conn, "count": 0}

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """The CDR bytes of one message received at ``log_time_ns`` (log and publish time)."""
        t = self.topics[topic]
        self._writer.write(t["connection"], log_time_ns, data)
        t["count"] += 1
        self.count += 1
        self.flush(due_only=True)

    def flush(self, due_only: bool = False) -> None:
        """Close the pending MCAP chunk and hand the file to the OS, so a killed recorder loses little.

        ``due_only``: only when the chunk holds ``CHUNK_BYTES`` or ``FLUSH_PERIOD_S`` passed since the
        last flush (then also fsync). Uses the rosbags MCAP writer's own ``close_chunk`` (rosbags
        itself closes a chunk only at 1 MiB); a writer without it is left alone.
        """
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if self.closed or chunk is None or not chunk.msgs or not hasattr(storage, "close_chunk"):
            return
        now = time.monotonic()
        periodic = now - self._flushed_at >= FLUSH_PERIOD_S
        if due_only and not periodic and chunk.bio.tell() < CHUNK_BYTES:
            return
        storage.close_chunk()
        storage.bio.flush()
        if periodic or not due_only:
            os.fsync(storage.bio.fileno())
            self._flushed_at = now

    def close(self) -> Path:
        """Finish the MCAP file and write metadata.yaml; returns the bag directory."""
        if not self.closed:
            self.closed = True
            self._writer.close()
        return self.dir


# ------------------------------------------------------------------------------ the recorder node

def create_tool_node(name: str, prog: str):
    """(``rclpy.create_node(name)``, None), or (None, one line) when the ROS arguments cannot work:
    a parameter override of the wrong type (``-p use_sim_time:=maybe``), a name rcl refuses."""
    import rclpy
    from rclpy.exceptions import NameValidationException, ParameterException
    from rclpy.impl.implementation_singleton import rclpy_implementation

    try:
        return rclpy.create_node(name), None
    except (ParameterException, NameValidationException, rclpy_implementation.RCLError) as exc:
        text = " ".join(str(exc).split()).split(", at ")[0]
        return None, f"{prog}: bad ROS arguments after --ros-args: {text}"


def parse_args(argv):
    p = argparse.ArgumentParser(prog="bag_record", description=__doc__.split("\n\n")[0],
                                epilog="topics: subscribes to each of --topics once a publisher of it is discovered "
                                       "(its type and QoS from that publisher); node name bag_record; ROS arguments "
                                       "after --ros-args (e.g. -p use_sim_time:=true)")
    p.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create")
    p.add_argument("--topics", nargs="+", default=list(DEFAULT_TOPICS),
                   help=f"topics to record (default: {' '.join(DEFAULT_TOPICS)})")
    p.add_argument("--duration", type=float, default=0.0, help="[s] wall time to record; 0: until Ctrl-C")
    p.add_argument("--max-messages", type=int, default=0, help="stop after this many messages; 0: no limit")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    p.add_argument("--all-at-once", action="store_true",
                   help="subscribe to no topic until every one of --topics has a publisher, then to all of them: "
                        "a publisher that waits for this recorder's subscription (sumo_bridge wait_for_nodes) then "
                        "knows that the other topics are recorded from their first message too")
    args = p.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration >= 0):
        p.error(f"--duration must be a finite number of seconds >= 0 (0: until Ctrl-C), got {args.duration:g}")
    if args.max_messages < 0:
        p.error(f"--max-messages must be >= 0 (0: no limit), got {args.max_messages}")
    from scene_decider.nodes.common import topic_name_problem

    for t in args.topics:
        problem = topic_name_problem(t)
        if problem is not None:
            p.error(f"--topics {t!r}: not a topic name ({problem})")
    return args


def subscribe_discovered(node, bag: BagWriter, wanted: list[str], subs: dict, all_at_once: bool) -> None:
    """Subscribe (raw bytes into ``bag``) to each topic of ``wanted`` that has a publisher by now.

    Reliable when every publisher offers it (else best effort), depth 1000; with ``all_at_once``
    nothing until every topic has a publisher.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    types = dict(node.get_topic_names_and_types())
    if all_at_once and not all(t in types and node.get_publishers_info_by_topic(t) for t in wanted):
        return
    for topic in wanted:
        infos = node.get_publishers_info_by_topic(topic) if topic in types and topic not in subs else []
        if not infos:
            continue
        type_name = types[topic][0]
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        try:
            cls = import_type(type_name)
            bag.add_topic(topic, type_name, [i.qos_profile for i in infos])
        except Exception as exc:  # noqa: BLE001 - a type this machine lacks: skip that topic, keep the others
            subs[topic] = None  # never tried again
            node.get_logger().error(f"not recording {topic}: its type {type_name} cannot be recorded here "
                                    f"({type(exc).__name__}: {' '.join(str(exc).split())})")
            continue

        def on_message(data: bytes, topic=topic) -> None:
            bag.write(topic, data, node.get_clock().now().nanoseconds)

        subs[topic] = node.create_subscription(cls, topic, on_message, qos, raw=True)
        node.get_logger().info(f"recording {topic} [{type_name}]")


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rosbags.rosbag2 import WriterError

    from scene_decider.nodes.common import init_tool, own_args, ros_argv

    argv = sys.argv if argv is None else argv
    args = parse_args(own_args(argv))
    problem = init_tool(ros_argv(argv), "bag_record")
    if problem is None:
        node, problem = create_tool_node("bag_record", "bag_record")
    if problem is not None:
        print(problem, file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        wanted = list(dict.fromkeys(node.resolve_topic_name(t) for t in args.topics))
        bag = BagWriter(args.output, overwrite=args.overwrite)
    except (rclpy_implementation.RCLError, OSError, WriterError) as exc:
        if isinstance(exc, rclpy_implementation.RCLError):
            reason = f"--topics: {str(exc).split(', at ')[0]}"
        elif isinstance(exc, OSError) and exc.errno is not None:
            reason = f"cannot create bag directory {args.output}: {exc.strerror}" + (
                f" ({exc.filename})" if exc.filename and str(exc.filename) != str(args.output) else "")
        else:
            reason = str(exc)
        print(f"bag_record: {reason}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    subs: dict = {}
    stop = {"flag": False}

    def on_signal(signum, frame):  # finalize the bag on SIGTERM too
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.monotonic()
    last_poll = 0.0
    try:
        while rclpy.ok() and not stop["flag"]:
            now = time.monotonic()
            if now - last_poll > 0.2 and len(subs) < len(wanted):
                last_poll = now
                subscribe_discovered(node, bag, wanted, subs, args.all_at_once)
            executor.spin_once(timeout_sec=0.05)
            if now - bag._flushed_at >= FLUSH_PERIOD_S:  # a quiet topic's last messages reach the disk too
                bag.flush()
            if args.duration > 0 and now - t0 >= args.duration:
                break
            if args.max_messages and bag.count >= args.max_messages:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        path = bag.close()
        print(f"bag_record: wrote {bag.count} messages on {len(bag.topics)} topics to {path}", flush=True)
        unseen = [t for t in wanted if t not in subs]
        if unseen:
            print(f"bag_record: no publisher appeared on {', '.join(unseen)}: not recorded", file=sys.stderr,
                  flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
