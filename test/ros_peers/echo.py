"""Test peer: for every scene_decider_msgs top-level type T, republish /roundtrip/in/T on /roundtrip/out/T."""
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy

from scene_decider_msgs import msg

TYPES = ("VehicleArray", "LaneArray", "TrafficSignArray", "EgoState", "LaneChangeCommand")


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("roundtrip_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    keep = []
    for name in TYPES:
        cls = getattr(msg, name)
        pub = node.create_publisher(cls, f"/roundtrip/out/{name}", qos)
        keep.append(node.create_subscription(cls, f"/roundtrip/in/{name}", pub.publish, qos))
        keep.append(pub)
    print("echo ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
