"""The ``decider`` lifecycle node: object lists in, lane-change proposal (with Q-values) out.

Lifecycle (ros2/demos lifecycle_py): ``configure`` reads the parameters and loads and checks the
policy (a missing or corrupt model file fails the transition with a message naming the file);
``activate`` starts deciding and publishing; ``deactivate`` stops; ``cleanup`` drops the policy
and the ROS entities. With ``autostart`` the node configures and activates itself at start-up.

Topics (private, remap them to your perception stack; see docs/ros.md):
    ~/input/vehicles  scene_decider_msgs/VehicleArray      sensor-data QoS
    ~/input/lanes     scene_decider_msgs/LaneArray         sensor-data QoS
    ~/input/signs     scene_decider_msgs/TrafficSignArray  sensor-data QoS
    ~/input/ego       scene_decider_msgs/EgoState          sensor-data QoS
    ~/output/proposal scene_decider_msgs/LaneChangeCommand reliable, depth 10, liveliness lease
    /diagnostics      diagnostic_msgs/DiagnosticArray

Parameters: see ``config/decider.param.yaml`` and docs/ros.md (``backend:=onnxruntime`` runs the
forward pass in ONNX Runtime, checked against PyTorch at configure).

Every input message is screened for an unusable stamp (nanosec out of range, or more than
``max_future_stamp`` ahead of the clock: dropped and counted, so it never reaches the
synchronizer); every set of the four inputs with matching stamps (:mod:`scene_decider.nodes.sync`)
is converted to a Scene by :mod:`scene_decider.nodes.convert` and given to the policy (which
computes the features with the training code) at once; the proposal carries the input stamp. A
set that is malformed, stale (older than ``max_input_age``) or not newer than the previous one, a
policy error, or no complete set for ``input_timeout`` of wall time yields a KEEP proposal with
``reason = REASON_DECIDER_FALLBACK``, a warning in the log (at most one a second per fallback kind)
and a WARN diagnostic that stays WARN until a set is decided normally again. The bookkeeping lives
in :class:`scene_decider.safety.decider_supervisor.DeciderSupervisor` (a plain, clock-driven class).
The missing-input check and /diagnostics run on steady-clock timers, so they go on when
``use_sim_time`` is set and ``/clock`` stops or never starts.

Restarts: ``activate`` clears the synchronizer (a set formed after it is not compared with sets
from before it). A set stamped more than ``restart_jump`` before the previous one, received while
the node clock is more than ``restart_jump`` behind where it was at the previous set (a simulation
restart, a bag loop with ``/clock``), is answered with KEEP like any reordered set, logged and
counted as a restart, and clears the synchronizer: later sets, from messages received afterwards,
are decided again (see :mod:`scene_decider.nodes.sync`).

Parameters are checked at start-up: a value of the wrong type, out of range or not among the
choices (``sync_policy``, ``backend``, ``action_mask``) and an unknown parameter name (``-p``,
``--params-file``) end the node with one line and exit status 2 (:func:`common.run`).
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from scene_decider_msgs.msg import LaneChangeCommand

from scene_decider.nodes import common
from scene_decider.nodes.convert import (DEFAULT_NEGATIVE_SPEED_TOLERANCE, INPUT_TYPES, InputError, command_msg,
                                         ns_to_stamp, scene_from_node_inputs)
from scene_decider.nodes.qos import input_sub_qos
from scene_decider.nodes.input_topics import INPUT_TOPICS
from scene_decider.nodes.sync import POLICIES, MatchedSet, SceneSynchronizer
from scene_decider.safety.decider_supervisor import FALLBACK_KINDS, DeciderConfig, DeciderSupervisor, Fallback
from scene_decider.deployed_policy import (DEFAULT_POLICY, OnnxRuntimePolicy, load_checked_policy, probe_scene,
                                           probe_scenes, shipped_policy, softmax_confidence)
from scene_decider.safety.action_mask import DEFAULT_MASK, MASK_MODES, MaskSettings, best_approved_action
from scene_decider.safety.gate_params import default_gate_params_file, gate_params
from scene_decider.safety.supervisor import SystemClock

BACKENDS = ("torch", "onnxruntime")
FALLBACK_LOG_PERIOD = 1.0  # [s] at most one log line per fallback kind (and for restarts) per this period

__all__ = ["BACKENDS", "DEFAULT_POLICY", "FALLBACK_KINDS", "Decider", "OnnxRuntimePolicy", "load_checked_policy", "main",
           "probe_scene", "probe_scenes", "shipped_policy", "softmax_confidence"]


class Decider(LifecycleNode):
    """Lifecycle node wrapping a loaded :class:`scene_decider.policy.Policy`."""

    def __init__(self, node_name: str = "decider", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        d = lambda *a, **k: common.declare(self, *a, **k)  # noqa: E731
        d("policy_path", "", "policy directory (policy.json + policy.safetensors); empty: the shipped "
                             f"{DEFAULT_POLICY}", read_only=True)
        d("frame_id", "road", "road frame every input header must carry; empty accepts any (all four equal)",
          read_only=True)
        d("sync_tolerance", 0.01, "[s] inputs whose stamps differ by at most this form one scene",
          min_value=0.0, max_value=1.0)
        d("sync_policy", "exact", "how the inputs form a scene: exact (all four stamps within sync_tolerance) or "
                                  "latest_map (vehicles + ego define it; lanes/signs: the newest within "
                                  "map_max_age, subscribed reliable + transient-local)", read_only=True)
        d("map_max_age", 1.0, "[s] sync_policy latest_map: oldest lanes/signs message accepted, relative to the "
                              "scene's stamp", min_value=0.001, max_value=3600.0, read_only=True)
        d("max_input_age", 0.5, "[s] inputs older than this (vs. the node clock) -> KEEP fallback; 0 disables",
          min_value=0.0, max_value=3600.0)
        d("input_timeout", 3.0, "[s] of wall time without a complete input set -> KEEP fallback + diagnostic",
          min_value=0.05, max_value=3600.0)
        d("max_future_stamp", 0.05, "[s] inputs stamped further ahead of the node clock are dropped before matching",
          min_value=0.0, max_value=10.0)
        d("restart_jump", 1.0, "[s] a set stamped more than this before the previous one while the node clock "
                               "also went back more than this (simulation restart, bag loop) is a restart: KEEP for it, the "
                               "synchronizer is cleared and later sets are decided again; 0: never (every such set "
                               "stays reordered_input until the next activate)", min_value=0.0, max_value=1e6)
        d("negative_speed_tolerance", DEFAULT_NEGATIVE_SPEED_TOLERANCE, "[m/s] speeds down to minus this are "
          "clamped to 0 (sensor noise, counted on /diagnostics); lower ones are invalid", min_value=0.0,
          max_value=10.0)
        d("max_objects", 1000, "most vehicles + lanes + signs accepted in one scene", min_value=1,
          max_value=1_000_000)
        d("liveliness_lease", 0.1, "[s] AUTOMATIC liveliness lease of ~/output/proposal (the gate's "
                                   "watchdog); 0 disables", min_value=0.0, max_value=60.0, read_only=True)
        d("diagnostics_period", 1.0, "[s] period of the /diagnostics summary", min_value=0.05, max_value=60.0,
          read_only=True)
        d("torch_threads", 1, "intra-op threads of the policy (1 is fastest for one scene)", min_value=1,
          max_value=256, read_only=True)
        d("backend", "torch", "forward pass: torch (the training code) or onnxruntime (the same network "
                              "exported to ONNX, checked against torch at configure)", read_only=True)
        d("action_mask", DEFAULT_MASK, "gate-check action mask: gate (propose the best action the safety gate's "
                                       "own check, with the floors below, approves on this scene), gate+lane_end "
                                       "(also leave a lane ending within lane_end_exit_distance when the gate "
                                       "approves, and do not enter one), none (the paper's plain argmax)",
          read_only=True)
        d("mask_min_distance", MaskSettings.min_distance, "[m] action mask: floor over the gate's min_distance "
          "(required bumper gap in the target lane); 0 checks with the gate's own value", min_value=0.0,
          max_value=100.0, read_only=True)
        d("mask_min_time_between_changes", MaskSettings.min_time_between_changes, "[s] action mask: floor over the "
          "gate's min_time_between_changes; 0 checks with the gate's own value", min_value=0.0, max_value=600.0,
          read_only=True)
        d("lane_end_exit_distance", MaskSettings.lane_end_exit_distance, "[m] action_mask gate+lane_end: leave "
          "the own lane when it ends less than this ahead, and do not enter a lane that ends within it",
          min_value=0.0, max_value=10000.0, read_only=True)
        d("gate_params_file", "", "safety_gate parameter file the action mask checks with (read like the gate "
                                  "node reads it); empty: the shipped config/safety_gate.param.yaml",
          read_only=True)
        d("autostart", False, "configure and activate at start-up", read_only=True)
        try:  # refused like a value out of range: one line, exit 2 (common.run)
            common.refuse_unknown_overrides(self)
            for name, choices in (("sync_policy", POLICIES), ("backend", BACKENDS), ("action_mask", MASK_MODES)):
                common.check_choice(self, name, choices)
        except common.ParameterError:
            super().destroy_node()
            raise
        self._cache: dict[str, object] = {}
        self._sync = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._policy = None
        self._active = False
        self._entities: list = []
        self._pub = None
        self._diag_pub = None
        self._mask = None
        self._reset_stats()

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name in ("sync_tolerance", "max_input_age", "input_timeout", "max_future_stamp",
                          "negative_speed_tolerance", "restart_jump") and not math.isfinite(p.value):
                return SetParametersResult(successful=False, reason=f"{p.name} must be finite")
        for p in params:  # accepted (ranges and read_only were checked by rclpy before this callback)
            self._cache[p.name] = p.value
        if self._sync is not None and any(p.name == "sync_tolerance" for p in params):
            self._sync.tolerance_ns = int(self._cache["sync_tolerance"] * 1e9)
        if self._sync is not None and any(p.name == "restart_jump" for p in params):
            self._sync.restart_jump_ns = int(self._cache["restart_jump"] * 1e9)
        self.supervisor.config = self._decider_config()
        return SetParametersResult(successful=True)

    def _decider_config(self) -> DeciderConfig:
        return DeciderConfig(max_input_age=float(self._param("max_input_age")),
                             input_timeout=float(self._param("input_timeout")),
                             max_future_stamp=float(self._param("max_future_stamp")))

    def _param(self, name: str):
        """A parameter's current value (cached: the decision path reads several per scene)."""
        value = self._cache.get(name)
        if value is None:
            value = self._cache[name] = self.get_parameter(name).value
        return value

    def _reset_stats(self) -> None:
        self.rates = {t: common.RateMeter() for t in INPUT_TOPICS}
        self.latency = common.LatencyStats()
        self.supervisor = DeciderSupervisor(self._decider_config(), SystemClock(self._now_ns))
        self._last_diag_mono = 0.0
        self._last_matched_ns = None
        self._screened_at_match = 0  # supervisor.screened_inputs when the last set was matched
        self._last_change_stamp: float | None = None  # [s] stamp of the last change the mask let through
        self.mask_overrides = 0  # proposals where the mask replaced the argmax
        self.outside_decisions = 0  # decisions whose features lay partly outside the policy's training range
        self._last_outside = ""
        self.input_restarts = 0  # sets that restarted the synchronizer (stamps and clock jumped back)
        self._last_restart = ""
        self._fallback_logged: dict[str, tuple[float, int]] = {}  # kind -> (monotonic time logged, suppressed since)

    @property
    def decisions(self) -> int:
        return self.supervisor.decisions

    @property
    def fallbacks(self) -> dict[str, int]:
        return self.supervisor.fallbacks

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        path = self._param("policy_path") or str(shipped_policy())
        try:
            import torch

            torch.set_num_threads(int(self._param("torch_threads")))
            self._policy = load_checked_policy(path)
            if self._param("backend") == "onnxruntime":  # the value was checked at start-up (BACKENDS)
                self._policy = OnnxRuntimePolicy(self._policy, threads=int(self._param("torch_threads")))
        except Exception as exc:  # noqa: BLE001 - any failure to load is a configure failure
            self.get_logger().error(f"configure failed: cannot load policy {path}: {exc}")
            self._policy = None
            return TransitionCallbackReturn.FAILURE
        try:
            self._mask = self._configure_mask()
        except ValueError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self._policy = None
            return TransitionCallbackReturn.FAILURE
        self._sync = SceneSynchronizer(tolerance_ns=int(self._param("sync_tolerance") * 1e9),
                                       policy=self._param("sync_policy"),  # checked at start-up (POLICIES)
                                       map_max_age_ns=int(self._param("map_max_age") * 1e9),
                                       restart_jump_ns=int(self._param("restart_jump") * 1e9))
        self._reset_stats()
        lease = float(self._param("liveliness_lease"))
        self._pub = self.create_lifecycle_publisher(LaneChangeCommand, "~/output/proposal", common.command_qos(lease))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        for topic, msg_type in INPUT_TYPES.items():
            self._entities.append(self.create_subscription(
                msg_type, f"~/input/{topic}", lambda msg, topic=topic: self._on_input(topic, msg),
                input_sub_qos(topic, self._param("sync_policy"))))
        # wall-time timers: with use_sim_time a ROS-clock timer stops when /clock stops (or never fires without
        # one), and then neither the missing-input KEEP (input_timeout is wall time) nor /diagnostics would come
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._entities.append(self.create_timer(float(self._param("diagnostics_period")), self._publish_diagnostics,
                                                clock=steady))
        self._entities.append(self.create_timer(0.05, self._check_missing, clock=steady))
        self.get_logger().info(f"configured: policy {self._policy.source} ({self._policy!r})")
        topics = {t: self.resolve_topic_name(f"~/input/{t}") for t in INPUT_TYPES}
        self.get_logger().info("inputs: " + ", ".join(f"{t} <- {name}" for t, name in topics.items())
                               + f"; output: proposal -> {self.resolve_topic_name('~/output/proposal')}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # a fresh start: sets from before (inputs are not queued while inactive) are not compared with new ones,
        # so stamps that went back while inactive (a restarted simulation) are decided again
        if self._sync is not None:
            self._sync.reset()
        self._last_matched_ns = None
        self._screened_at_match = self.supervisor.screened_inputs  # drops before this activation are not counted
        self._active = True
        self.supervisor.activate()
        self.get_logger().info("active: deciding")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self.supervisor.deactivate()
        self.get_logger().info("inactive")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._destroy_entities()
        self._policy = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self.supervisor.deactivate()
        self._destroy_entities()
        return TransitionCallbackReturn.SUCCESS

    def _destroy_entities(self) -> None:
        for ent in self._entities:
            if hasattr(ent, "cancel"):
                ent.cancel()
                self.destroy_timer(ent)
            else:
                self.destroy_subscription(ent)
        self._entities.clear()
        if self._pub is not None:
            self.destroy_lifecycle_publisher(self._pub)
            self._pub = None
        if self._diag_pub is not None:
            self.destroy_publisher(self._diag_pub)
            self._diag_pub = None

    # ------------------------------------------------------------------ deciding
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_input(self, topic: str, msg) -> None:
        now = self._now_ns()
        self.rates[topic].tick(now)
        if not self._active:
            return
        stamp = msg.header.stamp
        if not self.supervisor.screen(topic, stamp.sec, stamp.nanosec):
            self.get_logger().warning(f"input dropped: {self.supervisor.last_screened}", throttle_duration_sec=1.0)
            return
        matched = self._sync.add(topic, msg, now)
        if matched is not None:
            self._last_matched_ns, self._screened_at_match = now, self.supervisor.screened_inputs
            self._decide(matched)

    def _decide(self, m: MatchedSet) -> None:
        t0 = time.perf_counter()
        fallback = self.supervisor.on_matched(m.stamp_ns, m.reordered, m.previous_ns)
        if m.restarted:  # reordered too, so fallback is its KEEP: never a decision on the restarting set
            fallback = self._note_restart(m, fallback)
        if fallback is not None:
            return self._publish_fallback(fallback)
        clamped: list[str] = []
        try:
            scene = scene_from_node_inputs(m.messages, self._param, clamped)
        except InputError as exc:
            return self._publish_fallback(self.supervisor.fallback("invalid_input", m.stamp_ns,
                                                                   f"invalid input: {exc}"))
        finally:
            self.supervisor.clamped_speeds += len(clamped)
        try:
            action, q = self._policy(scene, validated=True)  # scene_from_node_inputs validated it
            q = np.asarray(q, dtype=np.float64)
            if q.shape != (3,) or not np.all(np.isfinite(q)) or int(action) not in (0, 1, 2):
                raise ValueError(f"policy returned action {action!r}, Q-values {q.tolist()}")
        except Exception as exc:  # noqa: BLE001 - a policy failure must not stop the node
            return self._publish_fallback(self.supervisor.fallback("policy_error", m.stamp_ns, f"policy error: {exc}"))
        self._note_outside(getattr(self._policy, "last_outside", None))
        action, mask_text = self._apply_mask(int(action), q, scene, m.ages_ns)
        self._pub.publish(command_msg(action, m.messages.vehicles.header.stamp, self.get_fully_qualified_name(),
                                      q_values=q, confidence=softmax_confidence(q, action), reason_text=mask_text,
                                      frame_id=m.messages.vehicles.header.frame_id))
        self.supervisor.decided()
        self.latency.add(time.perf_counter() - t0)

    def _note_restart(self, m: MatchedSet, fallback: Fallback) -> Fallback:
        """Count and report a restart of the inputs (the synchronizer has cleared itself); the KEEP to publish."""
        self.input_restarts += 1
        self._last_change_stamp = None  # the mask's last change lies in the previous timeline
        jump = (m.previous_ns - m.stamp_ns) / 1e9
        self._last_restart = (f"input stamps and the node clock jumped back {jump:.3f} s (more than restart_jump "
                              f"{self._param('restart_jump')} s): a restart of the inputs (simulation restart or bag "
                              f"loop); synchronizer cleared, sets of messages received from now on and stamped after "
                              f"{m.stamp_ns / 1e9:.9f} s are decided again")
        text = f"{fallback.text}; {self._last_restart}"
        self.supervisor.last_fallback = f"{fallback.kind}: {text}"
        self._log_throttled("restart", f"inputs restarted: {self._last_restart}")
        return Fallback(fallback.kind, fallback.stamp_ns, text)

    def _log_throttled(self, key: str, text: str) -> None:
        """A warning, at most one per ``key`` (a fallback kind, or 'restart') per FALLBACK_LOG_PERIOD.

        rclpy's ``throttle_duration_sec`` throttles per call site, so one call for every kind would hide a
        second kind within the period; the count of lines left out is added to the next one of that key.
        """
        now = time.monotonic()
        last, suppressed = self._fallback_logged.get(key, (None, 0))
        if last is not None and now - last < FALLBACK_LOG_PERIOD:
            self._fallback_logged[key] = (last, suppressed + 1)
            return
        self._fallback_logged[key] = (now, 0)
        self.get_logger().warning(text + (f" ({suppressed} more not logged since the last)" if suppressed else ""))

    def _note_outside(self, outside: dict | None) -> None:
        """Count (and log, throttled) a decision whose features lay partly outside the policy's training range."""
        if not outside:
            return
        self.outside_decisions += 1
        self._last_outside = ", ".join(f"{name} x{count}" for name, count in sorted(outside.items()))
        self.get_logger().info(f"inputs outside the policy's training range: {self._last_outside} (the policy reads "
                               "them clipped into the range unless marked not clipped; the gate checks the scene "
                               "as received)", throttle_duration_sec=10.0)

    # ------------------------------------------------------------------ action mask
    def _configure_mask(self):
        """(mode, RssParams, lane-end exit distance) of the action mask, or None for ``action_mask:=none``."""
        mode = self._param("action_mask")
        if mode not in MASK_MODES:
            raise ValueError(f"parameter action_mask must be one of {', '.join(MASK_MODES)}, got {mode!r}")
        if mode == "none":
            return None
        path = self._param("gate_params_file") or None
        try:
            gate = gate_params(path)
        except (OSError, ValueError) as exc:
            raise ValueError(f"action mask: cannot read the gate's parameters "
                             f"({path or default_gate_params_file()}): {exc}") from exc
        settings = MaskSettings(float(self._param("mask_min_distance")),
                                float(self._param("mask_min_time_between_changes")),
                                float(self._param("lane_end_exit_distance")))
        params, exit_distance = settings.check_params(gate, mode)
        self.get_logger().info(f"action mask {mode}: gate parameters from "
                               f"{path or default_gate_params_file() or 'RssParams defaults'}, checked with "
                               f"min_distance {params.min_distance} m, min_time_between_changes "
                               f"{params.min_time_between_changes} s" +
                               (f", lane-end exit {exit_distance} m" if exit_distance else ""))
        return mode, params, exit_distance

    def _apply_mask(self, action: int, q: np.ndarray, scene, ages_ns: dict | None = None) -> tuple[int, str]:
        """The action to propose and a note for ``reason_text`` (empty when the mask changed nothing).

        ``ages_ns``: the set's ``MatchedSet.ages_ns``; the ego's and the lane list's ages count as in the gate.

        Mirrors the gate: a change the mask lets through counts as the last change (the gate approves
        the same scene with the same parameters), so the next one waits ``min_time_between_changes``.
        """
        if self._mask is None:
            return action, ""
        _, params, exit_distance = self._mask
        ages = ages_ns or {}
        choice = best_approved_action(q, scene, self._now_ns() * 1e-9, params, last_change_stamp=self._last_change_stamp,
                                      leave_ending_lane_within=exit_distance, ego_age=ages.get("ego", 0) / 1e9,
                                      map_age=ages.get("lanes", 0) / 1e9)
        chosen = int(choice.action)
        if chosen != LaneChangeCommand.KEEP:
            self._last_change_stamp = scene.stamp
        if not choice.overridden:
            return chosen, ""
        self.mask_overrides += 1
        if choice.lane_end_exit:
            return chosen, f"action mask: leaving the ending lane ({choice.action.name}) instead of {choice.argmax.name}"
        why = ", ".join(f"{a.name} {r.name}" for a, r in zip(choice.masked, choice.reasons))
        return chosen, f"action mask: argmax {choice.argmax.name} rejected by the gate check ({why})"

    def _publish_fallback(self, f: Fallback) -> None:
        self._pub.publish(command_msg(LaneChangeCommand.KEEP, ns_to_stamp(f.stamp_ns), self.get_fully_qualified_name(),
                                      reason=LaneChangeCommand.REASON_DECIDER_FALLBACK, reason_text=f.text,
                                      frame_id=self._param("frame_id") or ""))
        self._log_throttled(f.kind, f"KEEP fallback ({f.kind}): {f.text}")
        if time.monotonic() - self._last_diag_mono > 0.05:  # at most 20 immediate reports per second
            self._publish_diagnostics()

    def _check_missing(self) -> None:
        if not self._active or self._sync is None:
            return
        missing = self._sync.missing_since(self._last_matched_ns)
        # no topic missing: the synchronizer says why its messages form no set (stamps apart, a map too old, ...)
        detail = f"missing {', '.join(missing)}" if missing else self._sync.unmatched_reason()
        dropped = self.supervisor.screened_inputs - self._screened_at_match
        if dropped > 0:  # messages did arrive, but with unusable stamps (the topics then count as missing)
            detail += f"; {dropped} input message(s) dropped for their stamps since (last: {self.supervisor.last_screened})"
        fallback = self.supervisor.tick(detail)
        if fallback is not None:
            self._publish_fallback(fallback)

    def destroy_node(self):
        if self.decisions or any(self.fallbacks.values()):
            self.get_logger().info(
                f"decision latency p50 {self.latency.percentile(50) * 1e3:.3f} ms, p99 "
                f"{self.latency.percentile(99) * 1e3:.3f} ms over {self.decisions} decisions; fallbacks "
                f"{dict(self.fallbacks)}")
        return super().destroy_node()

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        if self._diag_pub is None:
            return
        now = self._now_ns()
        self._last_diag_mono = time.monotonic()
        sup = self.supervisor
        level_name, message = sup.status()
        level = DiagnosticStatus.OK if level_name == "OK" else DiagnosticStatus.WARN
        values: dict[str, object] = {"policy": self._policy.source if self._policy else "",
                                     "decisions": sup.decisions}
        for t in INPUT_TOPICS:
            values[f"rate {t} [Hz]"] = f"{self.rates[t].rate(now):.2f}"
        values.update({f"decision latency {k}": v for k, v in self.latency.summary_ms().items()})
        values["fallbacks"] = sum(sup.fallbacks.values())
        values.update({f"fallbacks {k}": v for k, v in sup.fallbacks.items()})
        values["last fallback"] = sup.last_fallback
        values["screened inputs"] = sup.screened_inputs
        values["last screened"] = sup.last_screened
        values["clamped speeds"] = sup.clamped_speeds
        values["input restarts"] = self.input_restarts
        values["last input restart"] = self._last_restart
        values["action mask"] = self._mask[0] if getattr(self, "_mask", None) else "none"
        values["mask overrides"] = self.mask_overrides
        values["decisions with inputs outside the training range"] = self.outside_decisions
        values["last inputs outside the training range"] = self._last_outside
        status = common.diagnostic_status(f"{self.get_fully_qualified_name()}: decision", level, message, values)
        self._diag_pub.publish(common.diagnostic_array(self, [status]))


def main(args=None) -> int:
    def after_init(node: Decider) -> None:
        if node.get_parameter("autostart").value:
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                node.get_logger().error("autostart: configure failed, staying unconfigured")
                return
            node.trigger_activate()

    return common.run(lambda: Decider(), args, after_init)


if __name__ == "__main__":
    raise SystemExit(main())
