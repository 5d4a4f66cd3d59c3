"""``bag_record``: record topics into a rosbag2-compatible MCAP bag (mcap + mcap-ros2-support).

    bag_record -o bags/run1                          # the bridge's four input topics
    bag_record -o bags/run1 --topics /sumo_bridge/output/vehicles /decider/output/proposal
    bag_record -o bags/run1 --duration 60 --ros-args -p use_sim_time:=true

A bag is a directory holding ``<name>_0.mcap`` and ``metadata.yaml`` (rosbag2 format version 8,
storage ``mcap``), the layout ``ros2 bag record -s mcap`` writes, so ``ros2 bag play <dir>``,
``ros2 bag info``, the ``rosbags`` reader and ``mcap_ros2.reader`` all read it. The MCAP file uses
profile ``ros2``; each schema is the ``.msg`` text of the type (encoding ``ros2msg``, dependencies
appended after a line of 80 ``=`` and ``MSG: pkg/msg/Type``), each message the exact CDR bytes the
publisher sent (``raw=True`` subscriptions; ``serialize_message`` would add trailing bytes).
Log and publish times are the recorder's node clock at reception [ns] (sim time with
``use_sim_time:=true``).

Recording starts for a topic as soon as a publisher of it is discovered and stops on Ctrl-C
(SIGINT/SIGTERM), after ``--duration`` seconds or ``--max-messages`` messages; the bag is finalized
in every case.
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import time
from pathlib import Path

import yaml

DEFAULT_TOPICS = ("/sumo_bridge/output/vehicles", "/sumo_bridge/output/lanes", "/sumo_bridge/output/signs",
                  "/sumo_bridge/output/ego")
METADATA_VERSION = 8
_BUILTIN = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
            "int64", "uint64", "string", "wstring"}


# ------------------------------------------------------------------------------ message types

def import_type(type_name: str):
    """``pkg/msg/Type`` (or ``pkg/Type``) -> the Python message class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"not a ROS message type name: {type_name!r}")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    return getattr(module, parts[2])


def _share_dirs() -> list[Path]:
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    dirs.append(Path(sys.prefix) / "share")
    return dirs


def msg_file(type_name: str) -> Path:
    pkg, _, name = _split(type_name)
    for share in _share_dirs():
        cand = share / pkg / "msg" / f"{name}.msg"
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"no {pkg}/msg/{name}.msg under {', '.join(str(d) for d in _share_dirs())}")


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS message type name: {type_name!r}")


def _field_types(text: str, pkg: str) -> list[str]:
    """The complex (non-builtin) field types of a .msg text, as ``pkg/msg/Type``."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # constant
        ftype = re.sub(r"\[.*\]$", "", tokens[0])
        ftype = re.sub(r"<=\d+$", "", ftype)
        if ftype in _BUILTIN:
            continue
        p, _, n = _split(ftype) if "/" in ftype else (pkg, "msg", ftype)
        out.append(f"{p}/msg/{n}")
    return out


def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition: the type's .msg text, then every dependency once (depth first)."""
    pkg, _, name = _split(type_name)
    root = msg_file(type_name).read_text()
    parts = [root.rstrip("\n")]
    seen = {f"{pkg}/msg/{name}"}
    stack = list(reversed(_field_types(root, pkg)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = msg_file(dep).read_text()
        parts.append("=" * 80 + f"\nMSG: {dep}\n" + text.rstrip("\n"))
        stack.extend(reversed(_field_types(text, dep.split("/")[0])))
    return "\n".join(parts) + "\n"


# ------------------------------------------------------------------------------ QoS text

def qos_yaml(profiles) -> str:
    """rosbag2's ``offered_qos_profiles`` YAML string (metadata version 8) for rclpy QoS profiles."""
    def dur(d):
        ns = d.nanoseconds if hasattr(d, "nanoseconds") else 0
        if ns <= 0 or ns >= 2 ** 63 - 1:
            return {"sec": 2147483647, "nsec": 4294967295}
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    out = []
    for q in profiles:
        out.append({"history": int(q.history), "depth": int(q.depth), "reliability": int(q.reliability),
                    "durability": int(q.durability), "deadline": dur(q.deadline), "lifespan": dur(q.lifespan),
                    "liveliness": int(q.liveliness), "liveliness_lease_duration": dur(q.liveliness_lease_duration),
                    "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)})
    return yaml.safe_dump(out, default_flow_style=False) if out else ""


# ------------------------------------------------------------------------------ the bag writer

class BagWriter:
    """One rosbag2 bag directory with one MCAP file; :meth:`close` writes metadata.yaml."""

    def __init__(self, directory: str | Path, overwrite: bool = False) -> None:
        from mcap.writer import CompressionType, Writer

        self.dir = Path(directory)
        if self.dir.exists() and any(self.dir.iterdir()):
            if not overwrite:
                raise FileExistsError(f"bag directory {self.dir} exists and is not empty")
            for f in self.dir.iterdir():
                if f.is_file():
                    f.unlink()
        self.dir.mkdir(parents=True, exist_ok=True)
        self.file = self.dir / f"{self.dir.name}_0.mcap"
        self._fh = open(self.file, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="scene_decider bag_record")
        self.topics: dict[str, dict] = {}
        self._schemas: dict[str, int] = {}
        self.t_min = 2 ** 63 - 1
        self.t_max = 0
        self.count = 0
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos: str = "") -> None:
        if topic in self.topics:
            return
        pkg, sub, name = _split(type_name)
        full = f"{pkg}/{sub}/{name}"
        if full not in self._schemas:
            self._schemas[full] = self._writer.register_schema(full, "ros2msg", message_definition(full).encode())
        chan = self._writer.register_channel(topic, "cdr", self._schemas[full],
                                             metadata={"offered_qos_profiles": offered_qos})
        self.topics[topic] = {"type": full, "channel": chan, "count": 0, "qos": offered_qos}

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        t = self.topics[topic]
        self._writer.add_message(t["channel"], log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                                 sequence=t["count"])
        t["count"] += 1
        self.count += 1
        self.t_min = min(self.t_min, log_time_ns)
        self.t_max = max(self.t_max, log_time_ns)

    def close(self) -> Path:
        if self.closed:
            return self.dir
        self.closed = True
        self._writer.finish()
        self._fh.close()
        start = self.t_min if self.count else 0
        duration = self.t_max - self.t_min if self.count else 0
        meta = {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.file.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": topic, "type": t["type"], "serialization_format": "cdr",
                                    "offered_qos_profiles": t["qos"], "type_description_hash": ""},
                 "message_count": t["count"]} for topic, t in self.topics.items()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths_count": None,
            "files": [{"path": self.file.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": self.count}],
            "custom_data": None,
            "ros_distro": "jazzy",
        }}
        del meta["rosbag2_bagfile_information"]["relative_file_paths_count"]
        tmp = self.dir / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
        tmp.replace(self.dir / "metadata.yaml")
        return self.dir


# ------------------------------------------------------------------------------ the recorder node

def parse_args(argv):
    p = argparse.ArgumentParser(prog="bag_record", description=__doc__.split("\n\n")[0])
    p.add_argument("-o", "--output", type=Path, required=True, help="bag directory to create")
    p.add_argument("--topics", nargs="+", default=list(DEFAULT_TOPICS),
                   help=f"topics to record (default: {' '.join(DEFAULT_TOPICS)})")
    p.add_argument("--duration", type=float, default=0.0, help="[s] wall time to record; 0: until Ctrl-C")
    p.add_argument("--max-messages", type=int, default=0, help="stop after this many messages; 0: no limit")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag directory")
    return p.parse_args(argv)


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = rclpy.create_node("bag_record")
    try:
        bag = BagWriter(args.output, overwrite=args.overwrite)
    except FileExistsError as exc:
        print(f"bag_record: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    wanted = [node.resolve_topic_name(t) for t in args.topics]
    subs = {}
    stop = {"flag": False}

    def on_signal(signum, frame):  # finalize the bag on SIGTERM too
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)

    def subscribe_new() -> None:
        types = dict(node.get_topic_names_and_types())
        for topic in wanted:
            if topic in subs or topic not in types:
                continue
            infos = node.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            type_name = types[topic][0]
            cls = import_type(type_name)
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
            bag.add_topic(topic, type_name, qos_yaml([i.qos_profile for i in infos]))

            def cb(data: bytes, topic=topic) -> None:
                bag.write(topic, data, node.get_clock().now().nanoseconds)

            subs[topic] = node.create_subscription(cls, topic, cb, qos, raw=True)
            node.get_logger().info(f"recording {topic} [{type_name}]")

    t0 = time.monotonic()
    last_poll = 0.0
    try:
        while rclpy.ok() and not stop["flag"]:
            now = time.monotonic()
            if now - last_poll > 0.2 and len(subs) < len(wanted):
                last_poll = now
                subscribe_new()
            executor.spin_once(timeout_sec=0.05)
            if args.duration > 0 and now - t0 >= args.duration:
                break
            if args.max_messages and bag.count >= args.max_messages:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        path = bag.close()
        print(f"bag_record: wrote {bag.count} messages on {len(bag.topics)} topics to {path}", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
