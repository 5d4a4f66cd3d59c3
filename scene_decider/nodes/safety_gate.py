"""The ``safety_gate`` node: every proposal is checked before it reaches the vehicle.

Topics (private, remappable):
    ~/input/vehicles, ~/input/lanes, ~/input/signs, ~/input/ego   the object lists (sensor-data QoS)
    ~/input/proposal   scene_decider_msgs/LaneChangeCommand from the decider (reliable, liveliness lease)
    ~/output/command   scene_decider_msgs/LaneChangeCommand, the gated command (reliable, depth 10)
    /diagnostics       diagnostic_msgs/DiagnosticArray

A thin adapter: input messages are screened for unusable stamps (:func:`~scene_decider.safety.supervisor.stamp_problem`,
so a future stamp never reaches the synchronizer), matched into sets (:mod:`scene_decider.nodes.sync`),
converted (:mod:`scene_decider.nodes.convert`) and handed to
:class:`scene_decider.safety.supervisor.GateSupervisor`, which decides what to publish and when:
each proposal is checked by :func:`scene_decider.safety.rss.gate_decision` against the newest
object lists; object lists not answered within ``watchdog_timeout``, and a decider whose DDS
liveliness is lost for ``liveliness_grace`` give KEEP with ``REASON_WATCHDOG``; no complete input set
for ``input_timeout`` is reported on /diagnostics (a KEEP only while the newest set has no command:
no stamp gets two commands). The command carries ``approved``, ``proposed_action``, ``reason`` and
``reason_text``; its action is the proposal's when approved, else KEEP; its stamp is the proposal's
(the scene's), or the gate's clock for the no-input and liveliness KEEPs. What the gate guarantees,
and what not: docs/safety.md.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.nodes import common
from scene_decider.nodes.convert import (DEFAULT_NEGATIVE_SPEED_TOLERANCE, INPUT_TYPES, InputError, command_msg,
                                         ns_to_stamp, scene_from_node_inputs)
from scene_decider.nodes.qos import input_sub_qos
from scene_decider.nodes.input_topics import INPUT_TOPICS
from scene_decider.nodes.sync import SceneSynchronizer
from scene_decider.safety.rss import LongitudinalDynamics, RssParams
from scene_decider.safety.supervisor import GateCommand, GateConfig, GateSupervisor, ProposalIn, SystemClock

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
    "min_distance_to_lane_end": ("[m] margin on top of the ego's stopping distance a dead-end target lane must "
                                 "continue", 0.0, 10000.0),
    "perception_horizon": ("[m] range the object lists cover, ahead and behind (lowered by a smaller "
                           "VehicleArray.perception_range); RSS distances beyond it -> BEYOND_HORIZON", 1.0, 100000.0),
    "unseen_speed_factor": ("[-] an unseen follower beyond the horizon drives this x the target lane's speed limit",
                            0.01, 10.0),
    "lateral_speed_threshold": ("[m/s] lateral speed towards the target lane above which a vehicle counts as "
                                "changing into it", 0.0, 20.0),
    "max_future_stamp": ("[s] stamps up to this far ahead of the gate's clock are accepted (clock skew)", 0.0, 10.0),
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
        d("sync_policy", "exact", "how the inputs form a scene: exact (all four stamps within sync_tolerance) or "
                                  "latest_map (vehicles + ego define it; lanes/signs: the newest within "
                                  "map_max_age, subscribed reliable + transient-local)", read_only=True)
        d("map_max_age", 1.0, "[s] sync_policy latest_map: oldest lanes/signs message accepted, relative to the "
                              "scene's stamp", min_value=0.001, max_value=3600.0, read_only=True)
        d("watchdog_timeout", 0.2, "[s] object lists not answered by a valid proposal within this -> KEEP",
          min_value=0.001, max_value=60.0)
        d("input_timeout", 3.0, "[s] no complete input set for this long -> reported on /diagnostics and in the log "
                                "(a KEEP only while the newest set has no command); as the decider's input_timeout",
          min_value=0.001, max_value=3600.0)
        d("decider_liveliness_lease", 0.1, "[s] liveliness lease requested from ~/input/proposal (>= the "
                                           "decider's liveliness_lease); 0 disables", min_value=0.0,
          max_value=60.0, read_only=True)
        d("proposal_wait", 0.05, "[s] a proposal newer than the newest object lists waits this long for them",
          min_value=0.0, max_value=10.0)
        d("liveliness_grace", 0.05, "[s] a lost decider liveliness counts once it lasted this long (lease + grace "
                                    "bound the KEEP after the decider dies)", min_value=0.0, max_value=10.0)
        d("negative_speed_tolerance", DEFAULT_NEGATIVE_SPEED_TOLERANCE, "[m/s] speeds down to minus this are "
          "clamped to 0 (sensor noise, counted on /diagnostics); lower ones are invalid", min_value=0.0,
          max_value=10.0)
        d("diagnostics_period", 1.0, "[s] period of the /diagnostics summary", min_value=0.05, max_value=60.0,
          read_only=True)
        d("restart_jump", 1.0, "[s] a set stamped more than this before the previous one while the node clock also "
                               "went back more than this (simulation restart, bag loop) is a restart: old scenes are "
                               "forgotten and later sets checked again; 0: off (every older set is ignored as "
                               "reordered)", min_value=0.0, max_value=1e6, read_only=True)
        common.refuse_unknown_overrides(self)
        self.params = self._read_params()
        self._cache: dict[str, object] = {}
        self.add_on_set_parameters_callback(self._on_set_parameters)
        sync_policy = self.get_parameter("sync_policy").value
        self._sync = SceneSynchronizer(tolerance_ns=int(self.get_parameter("sync_tolerance").value * 1e9),
                                       policy=sync_policy,
                                       map_max_age_ns=int(self.get_parameter("map_max_age").value * 1e9),
                                       restart_jump_ns=int(self.get_parameter("restart_jump").value * 1e9))
        self.supervisor = GateSupervisor(self.params, self._gate_config(), SystemClock(self._now_ns))
        self.rates = {t: common.RateMeter() for t in (*INPUT_TOPICS, "proposal")}
        self.latency = common.LatencyStats()
        self.clamped_speeds = 0

        self._cmd_pub = self.create_publisher(LaneChangeCommand, "~/output/command", common.command_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        for topic, msg_type in INPUT_TYPES.items():
            self.create_subscription(msg_type, f"~/input/{topic}", lambda m, t=topic: self._on_input(t, m),
                                     input_sub_qos(topic, sync_policy))
        lease = float(self.get_parameter("decider_liveliness_lease").value)
        self.create_subscription(
            LaneChangeCommand, "~/input/proposal", self._on_proposal, common.command_qos(lease),
            event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_liveliness,
                                                       incompatible_qos=self._on_incompatible_qos))
        # wall-time timers: the watchdog and /diagnostics must go on when simulation time stands still or /clock stops
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._on_watchdog_timer, clock=steady)
        self.create_timer(float(self.get_parameter("diagnostics_period").value), self._publish_diagnostics,
                          clock=steady)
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
        if hasattr(self, "supervisor"):
            self.supervisor.params, self.supervisor.config = new, self._gate_config()
        return SetParametersResult(successful=True)

    def _gate_config(self) -> GateConfig:
        return GateConfig(watchdog_timeout=float(self._p("watchdog_timeout")),
                          input_timeout=float(self._p("input_timeout")),
                          proposal_wait=float(self._p("proposal_wait")),
                          liveliness_grace=float(self._p("liveliness_grace")),
                          sync_tolerance=float(self._p("sync_tolerance")))

    def _p(self, name: str):
        """A parameter's current value (cached; the hot paths read several per message)."""
        value = self._cache.get(name)
        if value is None:
            value = self._cache[name] = self.get_parameter(name).value
        return value

    # ------------------------------------------------------------------ adapter
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _publish(self, commands: list[GateCommand]) -> None:
        for c in commands:
            p = c.proposal
            msg = command_msg(c.action, ns_to_stamp(c.stamp_ns), self.get_fully_qualified_name(),
                              q_values=p.q_values if p is not None else (),
                              confidence=p.confidence if p is not None else 0.0, approved=c.result.approved,
                              proposed_action=p.action if p is not None else LaneChangeCommand.KEEP,
                              reason=int(c.result.reason), reason_text=c.result.text, frame_id=self._p("frame_id"))
            self._cmd_pub.publish(msg)
            if p is not None:
                self.latency.add(time.perf_counter() - p.received_s)
            if p is None:
                self.get_logger().warning(f"watchdog KEEP: {c.result.text}", throttle_duration_sec=1.0)

    def _on_input(self, topic: str, msg) -> None:
        self.rates[topic].tick(self._now_ns())
        stamp = msg.header.stamp
        if not self.supervisor.screen(topic, stamp.sec, stamp.nanosec):
            self.get_logger().warning(f"input dropped: {self.supervisor.last_event}", throttle_duration_sec=1.0)
            return
        m = self._sync.add(topic, msg, self._now_ns())
        if m is None:
            return
        scene, error = None, None
        if not m.reordered:
            clamped: list[str] = []
            try:
                scene = scene_from_node_inputs(m.messages, self._p, clamped)
            except InputError as exc:
                error = str(exc)
            self.clamped_speeds += len(clamped)
        self._publish(self.supervisor.on_input_set(m.stamp_ns, scene, error, reordered=m.reordered,
                                                   previous_ns=m.previous_ns, ages_ns=m.ages_ns,
                                                   restarted=m.restarted))
        if m.restarted:
            self.get_logger().warning(self.supervisor.last_event)

    def _on_proposal(self, msg: LaneChangeCommand) -> None:
        received = time.perf_counter()
        self.rates["proposal"].tick(self._now_ns())
        stamp = msg.header.stamp
        problem = None if 0 <= stamp.nanosec < 1_000_000_000 else f"stamp nanosec {stamp.nanosec} is not in [0, 1e9)"
        self._publish(self.supervisor.on_proposal(ProposalIn(
            stamp_ns=stamp.sec * 1_000_000_000 + stamp.nanosec, action=msg.action, q_values=tuple(msg.q_values),
            confidence=msg.confidence, reason=msg.reason, reason_text=msg.reason_text, received_s=received,
            stamp_problem=problem)))

    def _on_liveliness(self, info) -> None:
        self._publish(self.supervisor.on_liveliness(info.alive_count))

    def _on_incompatible_qos(self, info) -> None:
        self.get_logger().error(f"~/input/proposal: incompatible QoS with a publisher (policy "
                                f"{info.last_policy_kind}); check liveliness_lease <= decider_liveliness_lease")

    def _on_watchdog_timer(self) -> None:
        silences = self.supervisor.counts["input_silences"]
        commands = self.supervisor.tick()
        self._publish(commands)
        if self.supervisor.counts["input_silences"] > silences:
            self.get_logger().warning(f"input silence: {self.supervisor.last_event}", throttle_duration_sec=1.0)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        now = self._now_ns()
        sup = self.supervisor
        values: dict[str, object] = {f"rate {t} [Hz]": f"{r.rate(now):.2f}" for t, r in self.rates.items()}
        values["decider alive"] = sup.decider_alive
        values.update({f"gate latency {k}": v for k, v in self.latency.summary_ms().items()})
        values.update({f"count {k}": v for k, v in sup.counts.items()})
        values["count clamped_speeds"] = self.clamped_speeds
        values["last event"] = sup.last_event
        level_name, message = sup.status()
        level = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}[level_name]
        status = common.diagnostic_status(f"{self.get_fully_qualified_name()}: gate", level, message, values)
        self._diag_pub.publish(common.diagnostic_array(self, [status]))


def main(args=None) -> int:
    return common.run(lambda: SafetyGate(), args)


if __name__ == "__main__":
    raise SystemExit(main())
