"""Every top-level message type round-trips between two processes over real DDS."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from scene_decider_msgs.msg import (EgoState, Lane, LaneArray, LaneChangeCommand, TrafficSign,
                                    TrafficSignArray, Vehicle, VehicleArray)

PEER = Path(__file__).parent / "ros_peers" / "echo.py"


def _stamp(msg, frame="road"):
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_000_000
    msg.header.frame_id = frame
    return msg


def sample_messages() -> dict[str, object]:
    va = _stamp(VehicleArray())
    va.vehicles = [Vehicle(id="veh_1", vehicle_class=Vehicle.CLASS_TRUCK, s=123.25, lane_index=2, has_xy=True,
                           x=10.5, y=-3.25, speed=7.5, length=12.0, width=2.5),
                   Vehicle(id="veh_2", vehicle_class=Vehicle.CLASS_MOTORCYCLE, s=-40.0, lane_index=0,
                           speed=9.0, length=2.5, width=0.8)]
    la = _stamp(LaneArray())
    la.lanes = [Lane(index=3, passable=False, distance_to_start=150.0, end_known=True, distance_to_end=400.0,
                     speed_limit=13.89)]
    ta = _stamp(TrafficSignArray())
    ta.signs = [TrafficSign(id="sign_a", kind=TrafficSign.KIND_LANE_ENDS, s=500.0, lane_index=3, distance=200.0)]
    ego = _stamp(EgoState(s=100.0, lane_index=1, speed=8.5, desired_speed=10.0, length=4.5, width=1.8,
                          lane_change_in_progress=True, lane_change_direction=-1))
    cmd = _stamp(LaneChangeCommand(action=LaneChangeCommand.LEFT, source="decider", q_values=[0.5, 0.75, -1.0],
                                   confidence=0.375, approved=True, proposed_action=LaneChangeCommand.LEFT,
                                   reason=LaneChangeCommand.REASON_UNSAFE_FOLLOWER, reason_text="gap 3.2 m < 9.1 m"))
    return {"VehicleArray": va, "LaneArray": la, "TrafficSignArray": ta, "EgoState": ego, "LaneChangeCommand": cmd}


def test_constants_cover_scene_enums():
    from scene_decider.scene import Action, SignKind, VehicleClass

    assert [Vehicle.CLASS_UNKNOWN, Vehicle.CLASS_CAR, Vehicle.CLASS_TRUCK, Vehicle.CLASS_MOTORCYCLE] == \
        [c.value for c in VehicleClass]
    assert [TrafficSign.KIND_UNKNOWN, TrafficSign.KIND_LANE_STARTS, TrafficSign.KIND_LANE_ENDS,
            TrafficSign.KIND_SPEED_LIMIT] == [k.value for k in SignKind]
    assert [LaneChangeCommand.KEEP, LaneChangeCommand.LEFT, LaneChangeCommand.RIGHT] == [a.value for a in Action]


def test_every_type_round_trips_between_processes(ros_env, ros_context):
    peer = subprocess.Popen([sys.executable, str(PEER)], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    node = rclpy.create_node("roundtrip_test", context=ros_context)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    try:
        samples = sample_messages()
        received: dict[str, object] = {}
        pubs = {}
        for name, m in samples.items():
            pubs[name] = node.create_publisher(type(m), f"/roundtrip/in/{name}", qos)
            node.create_subscription(type(m), f"/roundtrip/out/{name}",
                                     lambda msg, name=name: received.__setitem__(name, msg), qos)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(
                p.get_subscription_count() > 0 for p in pubs.values()):
            executor.spin_once(timeout_sec=0.05)
            assert peer.poll() is None, peer.stdout.read()
        assert all(p.get_subscription_count() > 0 for p in pubs.values()), "echo peer never matched"
        while time.monotonic() < deadline and len(received) < len(samples):
            for name, m in samples.items():
                if name not in received:
                    pubs[name].publish(m)
            for _ in range(10):
                executor.spin_once(timeout_sec=0.02)
        assert set(received) == set(samples)
        for name, m in samples.items():
            assert received[name] == m, name
            assert received[name] is not m
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.terminate()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
