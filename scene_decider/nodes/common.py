"""Pieces every node shares: QoS profiles, parameter declaration, rate/latency meters, diagnostics, main().

QoS (see docs/ros.md):
    inputs (object lists, ego state)  subscribed with ``qos_profile_sensor_data`` (best effort, depth 5),
                                      published reliable depth 5 (compatible with both kinds of reader)
    proposals, commands               reliable, volatile, depth 10, AUTOMATIC liveliness with a lease
                                      (the gate's watchdog notices a dead decider within the lease)
"""
from __future__ import annotations

import math
import sys
import weakref
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from scene_decider.percentile import percentile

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

class ParameterError(ValueError):
    """A parameter value a node refuses at start-up; the message is one line for the user."""


_TYPE_WORDS = {bool: "a boolean", int: "an integer", float: "a floating-point number",
               str: "a string"}


def _type_word(value) -> str:
    for t in (bool, int, float, str):  # bool before int: True is an int
        if isinstance(value, t):
            return _TYPE_WORDS[t]
    return f"a {type(value).__name__}"


def _range_text(default, min_value, max_value) -> str:
    if min_value is None and max_value is None:
        return ""
    lo = "-inf" if min_value is None else repr(min_value)
    hi = "inf" if max_value is None else repr(max_value)
    return f" in [{lo}, {hi}]"


@dataclass(frozen=True)
class ParameterDoc:
    """What ``--help`` prints about one declared parameter."""

    name: str
    default: object
    description: str
    read_only: bool = False
    min_value: float | int | None = None
    max_value: float | int | None = None

    def allowed(self) -> str:
        """e.g. 'an integer in [1, 1000000]'."""
        return _type_word(self.default) + _range_text(self.default, self.min_value, self.max_value)


#: node -> the ParameterDocs declared through :func:`declare`, in declaration order
_DECLARED: "weakref.WeakKeyDictionary[object, list[ParameterDoc]]" = weakref.WeakKeyDictionary()


def declared_parameters(node) -> list[ParameterDoc]:
    """The parameters ``node`` declared through :func:`declare` (for ``--help``)."""
    return list(_DECLARED.get(node, []))


def declare(node, name: str, default, description: str, *, read_only: bool = False,
            min_value: float | int | None = None, max_value: float | int | None = None):
    """Declare a parameter with a ParameterDescriptor (description, range, read_only); returns its value.

    A value given at start-up (``-p``, ``--params-file``) of the wrong type or out of range raises
    :class:`ParameterError` with one line naming the parameter, what it accepts and the value given
    (``common.run`` prints it and exits 2).
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import (
        InvalidParameterTypeException,
        InvalidParameterValueException,
    )

    doc = ParameterDoc(name, default, description, read_only, min_value, max_value)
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
    _DECLARED.setdefault(node, []).append(doc)
    try:
        return node.declare_parameter(name, default, desc).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise ParameterError(_refusal(node, doc, exc)) from None


def _refusal(node, doc: ParameterDoc, exc: Exception) -> str:
    """'parameter NAME must be <type> in [lo, hi] ([unit]), got VALUE' for a refused start-up value."""
    # rclpy keeps the start-up values (-p, --params-file) per node; its exceptions carry only text
    given = getattr(node, "_parameter_overrides", {}).get(doc.name)
    value = given.value if given is not None else None
    if value is None:
        got = f"({exc})"
    else:
        got = f"{value!r}"
        if _type_word(value) != _type_word(doc.default):
            got += f" ({_type_word(value)})"
            if isinstance(doc.default, float) and isinstance(value, int) and not isinstance(value, bool):
                got += f"; write {value}.0"
    unit = doc.description.split("]", 1)[0] + "]" if doc.description.startswith("[") else ""
    return f"parameter {doc.name} must be {doc.allowed()}{' ' + unit if unit else ''}, got {got}"


def _choices_text(choices: Sequence[str]) -> str:
    quoted = [repr(c) for c in choices]
    return " or ".join(quoted) if len(quoted) <= 2 else "one of " + ", ".join(quoted)


def check_choice(node, name: str, choices: Sequence[str]) -> str:
    """The value of the declared string parameter ``name``; :class:`ParameterError` unless it is one of ``choices``.

    e.g. ``parameter sync_policy must be 'exact' or 'latest_map', got 'newest'`` (``common.run`` prints it and
    exits 2, as for a value out of range).
    """
    value = node.get_parameter(name).value
    if value not in choices:
        raise ParameterError(f"parameter {name} must be {_choices_text(choices)}, got {value!r}")
    return value


def refuse_unknown_overrides(node) -> None:
    """:class:`ParameterError` naming every start-up value (``-p``, ``--params-file``) for a parameter ``node``
    has not declared; call it after declaring them all.

    rclpy applies start-up values only to declared parameters and ignores the others, so a misspelled
    name in a parameter file would silently leave the default in force. The names come from rclpy's
    per-node overrides (the ``/**`` and node-specific sections and ``-p`` that apply to this node).
    """
    import difflib

    overrides = getattr(node, "_parameter_overrides", None) or {}
    unknown = sorted(name for name in overrides if not node.has_parameter(name))
    if not unknown:
        return
    declared = list(node.list_parameters([], 0).names)
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1)
        hints.append(f"{name} (did you mean {close[0]}?)" if close else name)
    what = "parameter" if len(unknown) == 1 else "parameters"
    raise ParameterError(f"unknown {what} {', '.join(hints)} given with -p or --params-file: "
                         f"{node.get_name()} declares no such parameter (--help lists them)")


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

_HIDDEN_TOPICS = ("/rosout", "/parameter_events")


def own_args(argv: Sequence[str]) -> list[str]:
    """The program's own arguments: ``argv[1:]`` without the ``--ros-args ... [--]`` sections.

    Unlike ``rclpy.utilities.remove_ros_args`` this keeps a ``FROM:=TO`` that is an option value
    of the program (``bag_replay --remap OLD:=NEW``), which rcl would take for a remap rule.
    """
    out, ros = [], False
    for a in argv[1:]:
        if a == "--ros-args":
            ros = True
        elif ros and a == "--":
            ros = False
        elif not ros:
            out.append(a)
    return out


def ros_argv(argv: Sequence[str]) -> list[str]:
    """``argv[0]`` plus only the ``--ros-args ... [--]`` sections (for ``rclpy.init`` of a tool with own options)."""
    out, ros = list(argv[:1]), False
    for a in argv[1:]:
        if a == "--ros-args":
            ros = True
            out.append(a)
        elif ros and a == "--":
            ros = False
            out.append(a)
        elif ros:
            out.append(a)
    return out


def wants_help(argv: Sequence[str]) -> bool:
    """True when the program's own arguments (not the ``--ros-args``) ask for ``-h`` / ``--help``."""
    return any(a in ("-h", "--help") for a in own_args(argv))


def qos_summary(profile) -> str:
    """A QoS profile in the words of docs/ros.md: 'sensor-data QoS' or 'reliable, transient-local, depth 1' etc."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy, qos_profile_sensor_data

    if profile == qos_profile_sensor_data:
        return "sensor-data QoS"
    words = ["reliable" if profile.reliability == ReliabilityPolicy.RELIABLE else "best effort"]
    if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        words.append("transient-local")
    words.append("keep all" if profile.history == HistoryPolicy.KEEP_ALL else f"depth {profile.depth}")
    lease = profile.liveliness_lease_duration.nanoseconds
    if lease and lease < 2**63 - 1:
        words.append(f"liveliness lease {lease / 1e9:g} s")
    return ", ".join(words)


def node_topics(node) -> list[tuple[str, str, str]]:
    """(direction 'pub'/'sub', topic as written ('~/...' for private ones), type and QoS) of ``node``'s entities."""
    fqn = node.get_fully_qualified_name()
    out = []
    for direction, entities in (("sub", node.subscriptions), ("pub", node.publishers)):
        for e in entities:
            name = e.topic_name
            if name in _HIDDEN_TOPICS:
                continue
            if name.startswith(fqn + "/"):
                name = "~" + name[len(fqn):]
            t = e.msg_type
            type_name = f"{t.__module__.split('.')[0]}/msg/{t.__name__}"
            out.append((direction, name, f"{type_name:44} {qos_summary(e.qos_profile)}"))
    return sorted(out, key=lambda x: (x[0] != "sub", x[1]))


def _docstring_topics(node) -> str:
    """The 'Topics' block of the node's module docstring (for nodes that create topics at configure)."""
    doc = sys.modules.get(type(node).__module__).__doc__ or ""
    lines = doc.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("Topics"):
            block = []
            for ln in lines[i + 1:]:
                if not ln.strip():
                    break
                block.append(ln)
            return "\n".join(block)
    return ""


def help_text(node, prog: str, topics: Sequence[tuple[str, str, str]] | None = None) -> str:
    """``--help`` of a node: usage, its module's summary, every declared parameter and its topics."""
    doc = (sys.modules.get(type(node).__module__).__doc__ or "").strip().split("\n\n")[0]
    out = [f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE]... [--params-file FILE] [-r FROM:=TO]...]", "",
           doc, "", "parameters (-p NAME:=VALUE or --params-file FILE; quote remaps in bash: -r '~/input/x:=/y'):"]
    for p in declared_parameters(node):
        flags = ", read-only after start" if p.read_only else ""
        out.append(f"  {p.name} = {p.default!r}   ({p.allowed()}{flags})")
        out.append(f"      {p.description}")
    out += ["", "topics:"]
    listed = list(topics) if topics is not None else node_topics(node)
    if listed:
        out += [f"  {d:4} {name:34} {t}" for d, name, t in listed]
    else:
        out.append(_docstring_topics(node) or "  (created at configure)")
    return "\n".join(out)


def run(make_node: Callable[[], object], args=None, after_init: Callable[[object], None] | None = None, *,
        body: Callable[[object, Callable[[float], None]], None] | None = None,
        topics: Sequence[tuple[str, str, str]] | None = None) -> int:
    """The Jazzy main idiom: init, spin in try, catch Ctrl-C / external shutdown, destroy, try_shutdown.

    ``--help`` constructs the node (declaring its parameters; no spinning, no ``after_init`` or
    ``body``), prints :func:`help_text` and returns 0. A refused parameter or any other ValueError
    while constructing the node prints one line ``<node>: <reason>`` to stderr and returns 2.
    ``body(node, spin_once)`` replaces ``rclpy.spin`` for nodes that drive their own loop
    (``spin_once(timeout_s)`` processes callbacks). ``topics``: (direction, name, type) rows for
    ``--help`` where the node creates its topics later (default: the node's publishers and
    subscriptions, else the 'Topics' block of its module docstring).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = list(sys.argv if args is None else args)
    prog = Path(argv[0]).name if argv else "node"
    show_help = wants_help(argv)
    # --help: the node's own start-up logging would only clutter the text
    problem = init_tool(argv + ["--ros-args", "--log-level", "error"] if show_help else argv, prog,
                        order_hint="--help goes before --ros-args")
    if problem is not None:
        print(problem, file=sys.stderr, flush=True)
        return 2
    node = None
    rc = 0
    try:
        try:
            node = make_node()
        except ValueError as exc:  # ParameterError included: one line, exit 2
            print(f"{prog}: {exc}", file=sys.stderr, flush=True)
            return 2
        if show_help:
            print(help_text(node, prog, topics), flush=True)
            return 0
        if after_init is not None:
            after_init(node)
        if body is None:
            rclpy.spin(node)
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            body(node, lambda timeout: executor.spin_once(timeout_sec=timeout))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


# ------------------------------------------------------------------------------- the tools (bag_record, ...)

def topic_name_problem(name: str) -> str | None:
    """Why ``name`` is not a ROS topic name a node can publish or subscribe to; None when it is.

    Relative (``foo``) and private (``~/foo``) names are checked as rcl checks them; an absolute name
    also as the fully qualified name it is (no repeated ``/``, no token starting with a digit).
    """
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(name)
        if name.startswith("/"):
            validate_full_topic_name(name)
    except InvalidTopicNameException as exc:
        text = str(exc).splitlines()[0].strip().rstrip(":")
        return text[len("Invalid topic name: "):] if text.startswith("Invalid topic name: ") else text
    return None


def init_tool(argv: Sequence[str], prog: str, order_hint: str = "the tool's own options go before --ros-args"
              ) -> str | None:
    """``rclpy.init(args=argv)``; None, or one line naming bad ROS arguments (unknown ones, or a remap rule or
    parameter file rcl cannot parse). Used by the tools with their own options and by :func:`run` for the nodes
    (``order_hint`` says what goes before ``--ros-args``).
    """
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation  # where rclpy defines UnknownROSArgsError

    try:
        rclpy.init(args=list(argv))
    except rclpy_implementation.UnknownROSArgsError as exc:
        return (f"{prog}: unknown ROS arguments {exc} (after --ros-args come -p, -r, --params-file, --log-level, "
                f"...; {order_hint})")
    except rclpy_implementation.RCLError as exc:
        first = str(exc).split(", at ")[0]
        return f"{prog}: bad ROS arguments after --ros-args: {first}"
    return None


__all__ = ["INPUT_PUB_QOS", "INPUT_SUB_QOS", "LatencyStats", "ParameterDoc", "ParameterError", "RateMeter",
           "check_choice", "command_qos", "declare", "declared_parameters", "diagnostic_array", "diagnostic_status", "help_text",
           "init_tool", "node_topics", "own_args", "percentile", "qos_summary", "refuse_unknown_overrides", "ros_argv", "run",
           "topic_name_problem", "wants_help"]
