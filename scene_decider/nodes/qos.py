"""QoS of the map topics (lanes, signs) for the "latest_map" sync policy (:mod:`scene_decider.nodes.sync`).

Map data is published at a low rate (or once); a node that starts late must still get the last
message, so map topics are reliable and transient-local with depth 1 (the ROS 2 idiom of
``/map`` and ``/tf_static``):

    MAP_PUB_QOS   reliable, transient-local, keep last 1. Compatible with every subscriber kind
                  (the sensor-data, best-effort volatile subscriptions of the "exact" policy too),
                  so a publisher can always use it.
    MAP_SUB_QOS   reliable, transient-local, keep last 1. Receives the latched last message, but is
                  incompatible with a volatile publisher: use it only where the map publisher uses
                  MAP_PUB_QOS, i.e. with sync_policy "latest_map".

:func:`input_sub_qos` picks the subscription QoS of one input topic for a sync policy: object lists
and ego stay on ``qos_profile_sensor_data`` in both policies.
"""
from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from scene_decider.nodes.sync import MAP_TOPICS, POLICIES

MAP_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
MAP_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def input_sub_qos(topic: str, sync_policy: str) -> QoSProfile:
    """Subscription QoS of input ``topic`` (vehicles, lanes, signs, ego) under ``sync_policy``."""
    if sync_policy not in POLICIES:
        raise ValueError(f"sync_policy must be one of {POLICIES}, got {sync_policy!r}")
    if sync_policy == "latest_map" and topic in MAP_TOPICS:
        return MAP_SUB_QOS
    return qos_profile_sensor_data
