"""Pieces every node shares: QoS profiles, parameter declaration, rate/latency meters, diagnostics, main().

QoS (see docs/ros.md):
    inputs (object lists, ego state)  subscribed with ``qos_profile_sensor_data`` (best effort, depth 5),
                                      published reliable depth 5 (compatible with both kinds of reader)
    proposals, commands               reliable, volatile, depth 10, AUTOMATIC liveliness with a lease
                                      (the gate's watchdog notices a dead decider within the lease)
"""
from __future__ import annotations

import math
from collections import deque
from typing import Callable, Sequence

from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

INPUT_SUB_QOS = qos_profile_sensor_data
INPUT_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)


def command_qos(liveliness_lease: float = 0.0, depth: int = 10) -> QoSProfile:
    """Reliable QoS for proposals and commands; ``liveliness_lease`` [s] > 0 adds AUTOMATIC liveliness."""
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    if liveliness_lease > 0:
        qos.liveliness = LivelinessPolicy.AUTOMATIC
        qos.liveliness_lease_duration = Duration(nanoseconds=int(liveliness_lease * 1e9))
    return qos


# ------------------------------------------------------------------------------- parameters

def declare(node, name: str, default, description: str, *, read_only: bool = False,
            min_value: float | int | None = None, max_value: float | int | None = None):
    """Declare a parameter with a ParameterDescriptor (description, range, read_only); returns its value."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if min_value is not None or max_value is not None:
        if isinstance(default, bool):
            raise TypeError("boolean parameters have no range")
        if isinstance(default, int):
            desc.integer_range = [IntegerRange(from_value=int(min_value if min_value is not None else -2 ** 31),
                                               to_value=int(max_value if max_value is not None else 2 ** 31 - 1),
                                               step=0)]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(min_value if min_value is not None else -math.inf),
                to_value=float(max_value if max_value is not None else math.inf), step=0.0)]
    return node.declare_parameter(name, default, desc).value


# ------------------------------------------------------------------------------- meters

class RateMeter:
    """Message rate [Hz] over a sliding window of ``window`` [s] (times in ns)."""

    def __init__(self, window: float = 5.0) -> None:
        self.window_ns = int(window * 1e9)
        self.times: deque[int] = deque()

    def tick(self, now_ns: int) -> None:
        self.times.append(now_ns)
        self._trim(now_ns)

    def _trim(self, now_ns: int) -> None:
        while self.times and now_ns - self.times[0] > self.window_ns:
            self.times.popleft()

    def rate(self, now_ns: int) -> float:
        self._trim(now_ns)
        if len(self.times) < 2:
            return 0.0
        span = (self.times[-1] - self.times[0]) / 1e9
        return (len(self.times) - 1) / span if span > 0 else 0.0


class LatencyStats:
    """The last ``size`` latencies [s]: count, p50, p99, max."""

    def __init__(self, size: int = 1000) -> None:
        self.values: deque[float] = deque(maxlen=size)
        self.count = 0

    def add(self, seconds: float) -> None:
        self.values.append(seconds)
        self.count += 1

    def percentile(self, q: float) -> float:
        return percentile(self.values, q)

    def summary_ms(self) -> dict[str, str]:
        if not self.values:
            return {"p50 [ms]": "n/a", "p99 [ms]": "n/a", "max [ms]": "n/a"}
        return {"p50 [ms]": f"{self.percentile(50) * 1e3:.3f}", "p99 [ms]": f"{self.percentile(99) * 1e3:.3f}",
                "max [ms]": f"{max(self.values) * 1e3:.3f}"}


def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]) of a sequence; NaN when empty."""
    if not values:
        return math.nan
    data = sorted(values)
    return data[min(len(data) - 1, max(0, math.ceil(q / 100.0 * len(data)) - 1))]


# ------------------------------------------------------------------------------- diagnostics

def diagnostic_status(name: str, level: int, message: str, values: dict[str, object], hardware_id: str = ""):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    return DiagnosticStatus(level=bytes([level]) if isinstance(level, int) else level, name=name,
                            message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


def diagnostic_array(node, statuses: list):
    from diagnostic_msgs.msg import DiagnosticArray

    arr = DiagnosticArray(status=statuses)
    arr.header.stamp = node.get_clock().now().to_msg()
    return arr


# ------------------------------------------------------------------------------- main

def run(make_node: Callable[[], object], args=None, after_init: Callable[[object], None] | None = None) -> int:
    """The Jazzy main idiom: init, spin in try, catch Ctrl-C / external shutdown, destroy, try_shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        if after_init is not None:
            after_init(node)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


__all__ = ["INPUT_PUB_QOS", "INPUT_SUB_QOS", "LatencyStats", "RateMeter", "command_qos", "declare",
           "diagnostic_array", "diagnostic_status", "percentile", "run"]
