"""Test helper: write rosbag2 MCAP bags of scenes and commands as the recorder stores them (CDR bytes)."""
from __future__ import annotations

from pathlib import Path

TOPICS = {"vehicles": "/sumo_bridge/output/vehicles", "lanes": "/sumo_bridge/output/lanes",
          "signs": "/sumo_bridge/output/signs", "ego": "/sumo_bridge/output/ego"}
TYPES = {"vehicles": "VehicleArray", "lanes": "LaneArray", "signs": "TrafficSignArray", "ego": "EgoState"}
COMMAND = "/safety_gate/output/command"


def installed_idl(type_name: str) -> str:
    """The installed ``scene_decider_msgs/msg/<type_name>.idl`` (what rosidl generated from the .msg)."""
    import sys

    return (Path(sys.prefix) / "share" / "scene_decider_msgs" / "msg" / f"{type_name}.idl").read_text()


class BagRecorder:
    """Writes scenes and commands into a rosbag2 MCAP bag as the recorder stores them (CDR bytes)."""

    def __init__(self, path: Path, topics=TOPICS, command: str | None = COMMAND, storage: str = "mcap",
                 idl: dict[str, str] | None = None) -> None:
        """``idl``: role -> RIHS01 hash to state, for roles whose definition is stored as ``ros2idl`` (the installed
        ``.idl`` file, as rosbag2 stores a type that ships only one) instead of ``ros2msg``."""
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        from scene_decider.bag_reading import installed_types

        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.store.register(installed_types())
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.writer = Writer(path, version=8, storage_plugin=plugin)
        self.writer.open()
        self.conns = {}
        for role, t in topics.items():
            name = f"scene_decider_msgs/msg/{TYPES[role]}"
            if role in (idl or {}):
                text = "=" * 80 + f"\nIDL: {name}\n" + installed_idl(TYPES[role])
                self.conns[role] = self.writer.add_connection(t, name, msgdef=text, rihs01=idl[role])
            else:
                self.conns[role] = self.writer.add_connection(t, name, typestore=self.store)
        if command:
            self.conns["command"] = self.writer.add_connection(command, "scene_decider_msgs/msg/LaneChangeCommand",
                                                               typestore=self.store)

    def _write(self, role: str, msg, log_ns: int) -> None:
        from rclpy.serialization import serialize_message

        t = self.conns[role].msgtype
        # DDS bytes as a raw subscription receives them (serialize_message adds 4 bytes beyond the payload)
        cdr = self.store.serialize_cdr(self.store.deserialize_cdr(serialize_message(msg), t), t)
        self.writer.write(self.conns[role], log_ns, cdr)

    def scene(self, scene, skip=(), stamp_ns: int | None = None, log_ns: int | None = None) -> None:
        """The four messages of ``scene``, stamped ``stamp_ns`` when given (else the scene's stamp), logged 1-4 ms
        after ``log_ns`` when given (else after the stamp)."""
        from scene_decider.nodes.convert import (
            ns_to_stamp,
            scene_to_messages,
            seconds_to_ns,
        )

        t = seconds_to_ns(scene.stamp) if stamp_ns is None else stamp_ns
        msgs = scene_to_messages(scene, stamp=ns_to_stamp(t))
        for k, role in enumerate(("vehicles", "lanes", "signs", "ego")):
            if role in self.conns and role not in skip:
                self._write(role, getattr(msgs, role), (t if log_ns is None else log_ns) + 1_000_000 * (k + 1))

    def command(self, action: int, stamp: float) -> None:
        from scene_decider.nodes.convert import (
            command_msg,
            seconds_to_ns,
            seconds_to_stamp,
        )

        msg = command_msg(action, seconds_to_stamp(stamp), "/safety_gate", approved=True)
        self._write("command", msg, seconds_to_ns(stamp) + 5_000_000)

    def close(self) -> None:
        self.writer.close()


def old_definition_bag(path: Path, topic: str = "/perception/vehicles", n: int = 3) -> Path:
    """A bag of ``n`` VehicleArray messages recorded with an earlier definition (no ``perception_range``),
    storing that definition as a recorder of that version did."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from scene_decider.bag_reading import installed_types

    name = "scene_decider_msgs/msg/VehicleArray"
    store = get_typestore(Stores.ROS2_JAZZY)
    types = installed_types()
    types.update(get_types_from_msg("std_msgs/Header header\nscene_decider_msgs/Vehicle[] vehicles\n", name))
    store.register(types)
    header = store.types["std_msgs/msg/Header"]
    stamp = store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, name, typestore=store)
        for role in ("lanes", "signs", "ego"):  # the other inputs (no messages), with the installed definitions
            w.add_connection(TOPICS[role], f"scene_decider_msgs/msg/{TYPES[role]}", typestore=store)
        for k in range(n):
            msg = store.types[name](header=header(stamp=stamp(sec=k, nanosec=0), frame_id="road"), vehicles=[])
            w.write(conn, 10 ** 9 * (k + 1), store.serialize_cdr(msg, name))
    return path
