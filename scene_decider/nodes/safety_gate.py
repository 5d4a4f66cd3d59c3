"""The ``safety_gate`` node: every proposal is checked before it reaches the vehicle.

Topics (private, remappable):
    ~/input/vehicles, ~/input/lanes, ~/input/signs, ~/input/ego   the object lists (sensor-data QoS)
    ~/input/proposal   scene_decider_msgs/LaneChangeCommand from the decider (reliable, liveliness lease)
    ~/output/command   scene_decider_msgs/LaneChangeCommand, the gated command (reliable, depth 10)
    /diagnostics       diagnostic_msgs/DiagnosticArray

Each proposal is checked against the newest object lists by
:func:`scene_decider.safety.rss.gate_decision` (target lane exists and is passable, RSS safe
distance to the leader and follower there, no change in progress, inputs and proposal fresh). The
command carries ``approved``, ``proposed_action``, ``reason`` and ``reason_text``; its action is
the proposal's when approved, else KEEP. Its stamp is the proposal's (the scene's) stamp.

Watchdog: every set of object lists must be answered by a valid proposal within
``watchdog_timeout``; otherwise the gate publishes KEEP with ``REASON_WATCHDOG`` for that scene.
When the decider's publisher loses DDS liveliness (process dead or hung: no assertion within its
lease), the gate publishes KEEP with ``REASON_WATCHDOG`` at once, stamped with its own clock, and
answers further object lists with KEEP without waiting until the decider is alive again.
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict, deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.nodes import common
from scene_decider.nodes.convert import (INPUT_TYPES, InputError, command_msg, ns_to_seconds, ns_to_stamp, scene_from_messages,
                                         stamp_to_ns)
from scene_decider.nodes.sync import TOPICS, SceneSynchronizer
from scene_decider.safety.rss import GateResult, LongitudinalDynamics, Proposal, Reason, RssParams, gate_decision
from scene_decider.scene import Action

_DYN_DOC = {
    "accel_max": ("[m/s^2] most acceleration during the response time", 0.0, 20.0),
    "brake_min": ("[m/s^2] least braking after the response time", 0.01, 20.0),
    "brake_max": ("[m/s^2] hardest braking (assumed for a vehicle in front)", 0.01, 20.0),
    "response_time": ("[s] response time", 0.0, 10.0),
    "max_speed_on_acceleration": ("[m/s] speed cap while responding", 0.01, 200.0),
}
_GATE_DOC = {
    "min_distance": ("[m] lower bound of the required bumper gap", 0.0, 1000.0),
    "max_input_age": ("[s] object lists older than this -> STALE_INPUT; 0 disables", 0.0, 3600.0),
    "max_proposal_age": ("[s] proposals older than this -> STALE_PROPOSAL; 0 disables", 0.0, 3600.0),
    "min_time_between_changes": ("[s] no new lane change this soon after an approved one", 0.0, 3600.0),
    "min_distance_to_lane_end": ("[m] the target lane must continue at least this far", 0.0, 10000.0),
}


class SafetyGate(Node):
    def __init__(self, node_name: str = "safety_gate", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        d = lambda *a, **k: common.declare(self, *a, **k)  # noqa: E731
        defaults = RssParams()
        d("frame_id", "road", "road frame every input header must carry; empty accepts any", read_only=True)
        d("sync_tolerance", 0.01, "[s] inputs whose stamps differ by at most this form one scene",
          min_value=0.0, max_value=1.0, read_only=True)
        d("max_objects", 1000, "most vehicles + lanes + signs accepted in one scene", min_value=1,
          max_value=1_000_000)
        for who in ("ego", "other"):
            dyn = getattr(defaults, who)
            for field, (doc, lo, hi) in _DYN_DOC.items():
                d(f"rss.{who}.{field}", float(getattr(dyn, field)),
                  f"{doc} ({'the ego' if who == 'ego' else 'other vehicles'})", min_value=lo, max_value=hi)
        for field, (doc, lo, hi) in _GATE_DOC.items():
            name = f"rss.{field}" if field == "min_distance" else field
            d(name, float(getattr(defaults, field)), doc, min_value=lo, max_value=hi)
        d("watchdog_timeout", 0.2, "[s] object lists not answered by a valid proposal within this -> KEEP",
          min_value=0.001, max_value=60.0)
        d("decider_liveliness_lease", 0.1, "[s] liveliness lease requested from ~/input/proposal (>= the "
                                           "decider's liveliness_lease); 0 disables", min_value=0.0,
          max_value=60.0, read_only=True)
        d("proposal_wait", 0.05, "[s] a proposal newer than the newest object lists waits this long for them",
          min_value=0.0, max_value=10.0)
        d("diagnostics_period", 1.0, "[s] period of the /diagnostics summary", min_value=0.05, max_value=60.0,
          read_only=True)
        self.params = self._read_params()
        self._cache: dict[str, object] = {}
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._sync = SceneSynchronizer(tolerance_ns=int(self.get_parameter("sync_tolerance").value * 1e9))
        self._scene = None  # newest Scene, or the InputError of the newest input set
        self._scene_stamp_ns: int | None = None
        self._pending: OrderedDict[int, int] = OrderedDict()  # scene stamp -> receive time, awaiting a proposal
        self._deferred: OrderedDict[int, tuple[LaneChangeCommand, int]] = OrderedDict()  # proposals waiting for input
        self._answered: deque[int] = deque(maxlen=256)
        self._answered_set: set[int] = set()
        self._last_change_s: float | None = None
        self._decider_alive = False
        self._decider_seen = False
        self.rates = {t: common.RateMeter() for t in (*TOPICS, "proposal")}
        self.latency = common.LatencyStats()
        self.counts = {r.name.lower(): 0 for r in Reason}
        self.counts.update({"approved_changes": 0, "late_proposals": 0, "reordered_inputs": 0})
        self.last_event = ""

        self._cmd_pub = self.create_publisher(LaneChangeCommand, "~/output/command", common.command_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        for topic, msg_type in INPUT_TYPES.items():
            self.create_subscription(msg_type, f"~/input/{topic}", lambda m, t=topic: self._on_input(t, m),
                                     common.INPUT_SUB_QOS)
        lease = float(self.get_parameter("decider_liveliness_lease").value)
        self.create_subscription(
            LaneChangeCommand, "~/input/proposal", self._on_proposal, common.command_qos(lease),
            event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_liveliness,
                                                       incompatible_qos=self._on_incompatible_qos))
        self.create_timer(0.01, self._on_watchdog_timer)
        self.create_timer(float(self.get_parameter("diagnostics_period").value), self._publish_diagnostics)
        self.get_logger().info(f"gate ready: {self.params}")

    # ------------------------------------------------------------------ parameters
    def _read_params(self, overrides: dict | None = None) -> RssParams:
        get = lambda n: (overrides or {}).get(n, self.get_parameter(n).value)  # noqa: E731
        dyn = {who: LongitudinalDynamics(**{f: float(get(f"rss.{who}.{f}")) for f in _DYN_DOC})
               for who in ("ego", "other")}
        rest = {f: float(get(f"rss.{f}" if f == "min_distance" else f)) for f in _GATE_DOC}
        params = RssParams(ego=dyn["ego"], other=dyn["other"], **rest)
        params.validate()
        return params

    def _on_set_parameters(self, changed) -> SetParametersResult:
        try:
            new = self._read_params({p.name: p.value for p in changed})
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for p in changed:
            if isinstance(p.value, float) and not math.isfinite(p.value):
                return SetParametersResult(successful=False, reason=f"{p.name} must be finite")
        self.params = new
        self._cache.update({p.name: p.value for p in changed})
        return SetParametersResult(successful=True)

    def _p(self, name: str):
        """A parameter's current value (cached; the hot paths read several per message)."""
        value = self._cache.get(name)
        if value is None:
            value = self._cache[name] = self.get_parameter(name).value
        return value

    # ------------------------------------------------------------------ helpers
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _mark_answered(self, stamp_ns: int) -> None:
        if len(self._answered) == self._answered.maxlen:
            self._answered_set.discard(self._answered[0])
        self._answered.append(stamp_ns)
        self._answered_set.add(stamp_ns)
        for s in [s for s in self._pending if s <= stamp_ns]:
            del self._pending[s]

    def _publish(self, action: int, stamp, result: GateResult, proposal: LaneChangeCommand | None,
                 t_received: float | None = None) -> None:
        msg = command_msg(action, stamp, self.get_fully_qualified_name(),
                          q_values=proposal.q_values if proposal is not None else (),
                          confidence=proposal.confidence if proposal is not None else 0.0,
                          approved=result.approved,
                          proposed_action=proposal.action if proposal is not None else LaneChangeCommand.KEEP,
                          reason=int(result.reason), reason_text=result.text,
                          frame_id=self._p("frame_id"))
        self._cmd_pub.publish(msg)
        self.counts[result.reason.name.lower()] += 1
        if t_received is not None:
            self.latency.add(time.perf_counter() - t_received)
        if result.reason != Reason.NONE:
            self.last_event = f"{result.reason.name}: {result.text}"

    def _watchdog_keep(self, stamp_ns: int, text: str) -> None:
        self.get_logger().warning(f"watchdog KEEP: {text}", throttle_duration_sec=1.0)
        self._publish(LaneChangeCommand.KEEP, ns_to_stamp(stamp_ns), GateResult(False, Reason.WATCHDOG, text), None)
        self._mark_answered(stamp_ns)

    # ------------------------------------------------------------------ inputs
    def _on_input(self, topic: str, msg) -> None:
        now = self._now_ns()
        self.rates[topic].tick(now)
        m = self._sync.add(topic, msg, now)
        if m is None:
            return
        if m.reordered:
            self.counts["reordered_inputs"] += 1
            self.last_event = f"reordered input: stamp {ns_to_seconds(m.stamp_ns):.9f} s is not newer than " \
                              f"{ns_to_seconds(m.previous_ns):.9f} s"
            return
        try:
            self._scene = scene_from_messages(*m.messages, frame_id=self._p("frame_id") or None,
                                              max_objects=int(self._p("max_objects")))
        except InputError as exc:
            self._scene = exc
        self._scene_stamp_ns = m.stamp_ns
        if m.stamp_ns in self._answered_set:
            return
        if self._decider_seen and not self._decider_alive:
            self._watchdog_keep(m.stamp_ns, "decider liveliness lost: object lists answered with KEEP")
            return
        self._pending[m.stamp_ns] = now
        for p_ns in [p for p in self._deferred if p <= m.stamp_ns + self._sync.tolerance_ns]:
            proposal, t_recv = self._deferred.pop(p_ns)
            self._evaluate(proposal, t_recv)

    # ------------------------------------------------------------------ proposals
    def _on_proposal(self, msg: LaneChangeCommand) -> None:
        t_recv = time.perf_counter()
        now = self._now_ns()
        self.rates["proposal"].tick(now)
        self._decider_seen = True
        p_ns = stamp_to_ns(msg.header.stamp)
        if p_ns in self._answered_set or p_ns in self._deferred:
            self.counts["late_proposals"] += 1
            return
        if (self._scene_stamp_ns is None or p_ns > self._scene_stamp_ns + self._sync.tolerance_ns) and \
                msg.action != LaneChangeCommand.KEEP and self._p("proposal_wait") > 0:
            self._deferred[p_ns] = (msg, t_recv)  # its object lists have not arrived here yet
            return
        self._evaluate(msg, t_recv)

    def _evaluate(self, msg: LaneChangeCommand, t_recv: float) -> None:
        now_s = ns_to_seconds(self._now_ns())
        p_ns = stamp_to_ns(msg.header.stamp)
        if msg.action not in (LaneChangeCommand.KEEP, LaneChangeCommand.LEFT, LaneChangeCommand.RIGHT):
            result = GateResult(False, Reason.INVALID_INPUT, f"proposal action {msg.action} is not KEEP/LEFT/RIGHT")
        elif msg.action != LaneChangeCommand.KEEP and isinstance(self._scene, InputError):
            result = GateResult(False, Reason.INVALID_INPUT, f"newest object lists are invalid: {self._scene}")
        else:
            scene = self._scene if not isinstance(self._scene, InputError) else None
            result = gate_decision(scene, Proposal(Action(msg.action), ns_to_seconds(p_ns)), now_s, self.params,
                                   last_change_stamp=self._last_change_s)
            if msg.reason == LaneChangeCommand.REASON_DECIDER_FALLBACK and msg.action == LaneChangeCommand.KEEP:
                result = GateResult(True, Reason.DECIDER_FALLBACK, msg.reason_text)
        action = msg.action if result.approved else LaneChangeCommand.KEEP
        if result.approved and action != LaneChangeCommand.KEEP:
            self._last_change_s = now_s
            self.counts["approved_changes"] += 1
        self._publish(action, msg.header.stamp, result, msg, t_recv)
        self._mark_answered(p_ns)

    def _on_liveliness(self, info) -> None:
        alive = info.alive_count > 0
        if alive:
            self._decider_seen = True
        if self._decider_alive and not alive:
            self._decider_alive = False
            text = "decider liveliness lost (no proposal publisher alive)"
            if self._pending:
                for s in list(self._pending):
                    self._watchdog_keep(s, text)
            else:
                self._watchdog_keep(self._now_ns(), text)
        self._decider_alive = alive

    def _on_incompatible_qos(self, info) -> None:
        self.get_logger().error(f"~/input/proposal: incompatible QoS with a publisher (policy "
                                f"{info.last_policy_kind}); check liveliness_lease <= decider_liveliness_lease")

    def _on_watchdog_timer(self) -> None:
        now = self._now_ns()
        timeout_ns = int(self._p("watchdog_timeout") * 1e9)
        for s, t_recv in list(self._pending.items()):
            if now - t_recv > timeout_ns:
                self._watchdog_keep(s, f"no valid proposal within {timeout_ns / 1e9:.3f} s of the object lists "
                                       f"stamped {ns_to_seconds(s):.9f} s")
        wait_ns = int(self._p("proposal_wait") * 1e9)
        for p_ns, (msg, t_recv) in list(self._deferred.items()):
            if (time.perf_counter() - t_recv) * 1e9 > wait_ns:
                del self._deferred[p_ns]
                self._evaluate(msg, t_recv)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        now = self._now_ns()
        values: dict[str, object] = {f"rate {t} [Hz]": f"{r.rate(now):.2f}" for t, r in self.rates.items()}
        values["decider alive"] = self._decider_alive
        values.update({f"gate latency {k}": v for k, v in self.latency.summary_ms().items()})
        values.update({f"count {k}": v for k, v in self.counts.items()})
        values["last event"] = self.last_event
        if isinstance(self._scene, InputError):
            level, message = DiagnosticStatus.WARN, f"invalid input: {self._scene}"
        elif self._decider_seen and not self._decider_alive:
            level, message = DiagnosticStatus.ERROR, "decider not alive: commanding KEEP"
        else:
            level, message = DiagnosticStatus.OK, "gating"
        status = common.diagnostic_status(f"{self.get_fully_qualified_name()}: gate", level, message, values)
        self._diag_pub.publish(common.diagnostic_array(self, [status]))


def main(args=None) -> int:
    return common.run(lambda: SafetyGate(), args)


if __name__ == "__main__":
    raise SystemExit(main())
