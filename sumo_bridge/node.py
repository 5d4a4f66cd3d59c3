"""The ``sumo_bridge`` node: a SUMO scenario (libsumo) as a ROS 2 perception + vehicle interface.

Each decision period (``decision_steps`` x 0.5 s of simulated time) it publishes the scene the ego
senses (within the sensor range, :meth:`sumo_bridge.sim.SumoSimulation.scene`) as four messages
with one stamp, and a ``visualization_msgs/MarkerArray`` of the scene graph (vehicle boxes, lanes,
the leader/follower edges of the graph builder); it executes gated commands on the ego.

Topics (private, remappable):
    ~/output/vehicles, ~/output/ego   reliable, depth 5
    ~/output/lanes, ~/output/signs    reliable, transient-local, depth 1 (the map QoS)
    ~/output/markers   visualization_msgs/MarkerArray (frame ``frame_id``: x = s along the road,
                       y = lane index x lane width)
    ~/input/command    scene_decider_msgs/LaneChangeCommand from the safety gate (reliable)
    /clock             rosgraph_msgs/Clock: the simulation time (run the other nodes with use_sim_time)
    /diagnostics       diagnostic_msgs/DiagnosticArray: commands answered, ignored and invalid, sync timeouts

Commands: only a command stamped exactly with the newest published scene's stamp answers it. A command
for an older scene (late, or a second one for a scene already answered) is ignored; one for a stamp the
bridge never published (from the future, or ``nanosec`` outside [0, 1e9)) is ignored, counted and logged.
A command for the newest scene that is malformed (an action or proposed action other than
KEEP/LEFT/RIGHT, a change without approval or other than the proposed one, an approved change with a
non-finite Q-value or confidence) answers the scene as KEEP, counted and logged: the bridge never
changes lanes on it and never fails on it. With ``controller: rule_based`` every command is ignored
and counted as ``rule_based_controller``. The counts are in the metrics (``ignored_commands``,
``invalid_commands``) and on /diagnostics.

Stamps are simulation time [s], published on /clock, so decider and gate (``use_sim_time:=true``)
judge staleness in simulated seconds however fast the simulation runs.

Modes:
    sync      after publishing a scene the simulation waits for the gate's command for it (a command
              stamped at or after the scene), at most ``sync_timeout`` seconds of wall time
              (then KEEP); as fast as the nodes answer.
    realtime  the simulation advances ``realtime_factor`` x wall time; a command is applied when it
              arrives, if it answers the newest scene; /clock is published at 50 Hz in between.

``controller: rule_based`` lets SUMO's LC2013 drive the ego (commands are ignored); the inputs are
still published. With ``duration > 0`` the node stops after that much simulated time, writes the
metrics (:class:`DriveMetrics`) to ``metrics_file`` (JSON) if set, and exits.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from scene_decider_msgs.msg import LaneChangeCommand
from visualization_msgs.msg import MarkerArray

from scene_decider.atomic_write import write_text_atomically
from scene_decider.output_paths import path_problem
from scene_decider.nodes import common
from scene_decider.nodes.qos import MAP_PUB_QOS
from scene_decider.nodes.sync import MAP_TOPICS
from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages, seconds_to_stamp, stamp_to_ns
from scene_decider.scene import Action, Scene
from sumo_bridge.driver_types import MAX_VEHICLE_LENGTH
from sumo_bridge.drive_metrics import (
    DURATION_MAX,
    N_VEHICLES_RANGE,
    REALTIME_FACTOR_RANGE,
    SEED_RANGE,
    SYNC_TIMEOUT_RANGE,
    WAIT_TIMEOUT_MAX,
    DriveMetrics,
)
from sumo_bridge.scenarios import SCENARIOS
from sumo_bridge.command_check import command_problem
from sumo_bridge.markers import scene_markers
from sumo_bridge.observe import SENSOR_RANGE_MIN, SENSOR_RANGE_REASON

_REASON_NAMES = {getattr(LaneChangeCommand, n): n[len("REASON_"):].lower()
                 for n in dir(LaneChangeCommand) if n.startswith("REASON_")}
DIAGNOSTICS_PERIOD = 1.0  # [s] wall time between /diagnostics summaries
CLOCK_LEAD = 1e-6  # [s] the clock stands this far before the next scene's stamp while the bridge waits (start, realtime)
#: why a command was ignored (not an answer to the newest scene); logged (throttled) unless quiet
IGNORED_QUIET = ("late", "duplicate", "before_first_scene", "rule_based_controller")


class SumoBridge(Node):
    def __init__(self, node_name: str = "sumo_bridge", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.p = self._declare_parameters()
        self.wait_for = tuple(n.strip() for n in self.p["wait_for_nodes"].split(",") if n.strip())
        self.sim = None  # the SUMO simulation, started by start() (not by --help)
        self.rule_based = self.p["controller"] == "rule_based"
        self.metrics = DriveMetrics(scenario=self.p["scenario"], controller=self.p["controller"],
                                    seed=int(self.p["seed"]), n_vehicles=int(self.p["n_vehicles"]))

        # lanes and signs latched (reliable, transient-local, depth 1): serves the latest_map sync policy's
        # transient-local subscriptions and the exact policy's sensor-data ones alike
        self.pubs = {t: self.create_publisher(msg_type, f"~/output/{t}",
                                              MAP_PUB_QOS if t in MAP_TOPICS else common.INPUT_PUB_QOS)
                     for t, msg_type in INPUT_TYPES.items()}
        self.marker_pub = self.create_publisher(MarkerArray, "~/output/markers", 1)
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.cmd_sub = self.create_subscription(LaneChangeCommand, "~/input/command", self._on_command,
                                                common.command_qos())
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._commands: list[tuple[LaneChangeCommand, float, str | None]] = []
        self._last_diag = 0.0
        self._diag_problems = 0  # ignored (not quiet), invalid commands and sync timeouts at the last summary
        self.last_event = "none"
        self._scene_stamp_ns: int | None = None
        self._published_at = 0.0
        self._answered = True
        self.done = False
        self._t_start = 0.0
        self._base_lanes = SCENARIOS[self.p["scenario"]].base_lanes

    def _declare_parameters(self) -> dict:
        """Declares the parameters (refusing unknown and out-of-range ones), returns name -> value."""
        d = lambda *a, **k: common.declare(self, *a, **k)  # noqa: E731
        d("scenario", "fast_lanes", "SUMO scenario: fast_lanes or highway", read_only=True)
        d("n_vehicles", 60, "traffic vehicles (the ego not counted)", min_value=N_VEHICLES_RANGE[0],
          max_value=N_VEHICLES_RANGE[1], read_only=True)
        d("seed", 0, "scenario seed: placement, driver types, SUMO's random seed", min_value=SEED_RANGE[0],
          max_value=SEED_RANGE[1], read_only=True)
        d("mode", "sync", "sync (wait for the gate's command each period) or realtime", read_only=True)
        d("controller", "external", "external (apply ~/input/command) or rule_based (SUMO's LC2013 drives "
                                    "the ego)", read_only=True)
        d("duration", 0.0, "[s] simulated time to run after warm-up, then write metrics and exit; 0 runs "
                           "until shut down", min_value=0.0, max_value=DURATION_MAX, read_only=True)
        d("warmup", 20.0, "[s] simulated warm-up before the first decision", min_value=0.0, max_value=3600.0,
          read_only=True)
        d("decision_steps", 4, "SUMO steps (0.5 s) per decision period", min_value=1, max_value=100,
          read_only=True)
        try:
            d("sensor_range", 80.0, "[m] along the road, ahead and behind (d_max); the bridge states "
                                    f"perception_range = sensor_range - {MAX_VEHICLE_LENGTH / 2:g} (half the longest "
                                    "vehicle)", min_value=SENSOR_RANGE_MIN, max_value=1000.0, read_only=True)
        except common.ParameterError as exc:
            raise common.ParameterError(f"{exc}: {SENSOR_RANGE_REASON}") from None
        d("sync_timeout", 1.0, "[s] wall time a sync-mode period waits for the command, then KEEP",
          min_value=SYNC_TIMEOUT_RANGE[0], max_value=SYNC_TIMEOUT_RANGE[1])
        d("realtime_factor", 1.0, "realtime mode: simulated seconds per wall second",
          min_value=REALTIME_FACTOR_RANGE[0], max_value=REALTIME_FACTOR_RANGE[1], read_only=True)
        d("wait_for_nodes", "", "comma-separated node names (e.g. decider,safety_gate): before starting, wait "
                                "until each subscribes to every ~/output topic (and, with controller external, "
                                "~/input/command has a publisher); empty: start at once", read_only=True)
        d("wait_timeout", 60.0, "[s] longest wait for wait_for_nodes", min_value=0.0, max_value=WAIT_TIMEOUT_MAX,
          read_only=True)
        d("frame_id", "road", "frame of the published messages", read_only=True)
        d("markers", True, "publish ~/output/markers", read_only=True)
        d("metrics_file", "", "write the metrics as JSON here at the end (duration > 0)", read_only=True)
        common.refuse_unknown_overrides(self)
        p = {name: self.get_parameter(name).value for name in (
            "scenario", "n_vehicles", "seed", "mode", "controller", "duration", "warmup", "decision_steps",
            "sensor_range", "realtime_factor", "wait_for_nodes", "wait_timeout", "frame_id", "markers",
            "metrics_file")}
        if p["mode"] not in ("sync", "realtime"):
            raise ValueError(f"parameter mode must be 'sync' or 'realtime', got {p['mode']!r}")
        if p["controller"] not in ("external", "rule_based"):
            raise ValueError(f"parameter controller must be 'external' or 'rule_based', got {p['controller']!r}")
        if p["scenario"] not in SCENARIOS:
            raise ValueError(f"parameter scenario must be one of {', '.join(SCENARIOS)}, got {p['scenario']!r}")
        if p["metrics_file"]:  # found out now, not after a run of hours
            problem = path_problem(Path(p["metrics_file"]), "file")
            if problem is not None:
                raise common.ParameterError(f"parameter metrics_file {p['metrics_file']!r} {problem}")
        return p

    # ------------------------------------------------------------------ set-up
    def start(self, spin) -> None:
        """Start SUMO and reset the scenario, then wait for the peers (``spin(timeout)`` processes callbacks)."""
        from sumo_bridge.sim import SimConfig, SumoSimulation

        self.sim = SumoSimulation(self.p["scenario"], SimConfig(decision_steps=int(self.p["decision_steps"]),
                                                                sensor_range=float(self.p["sensor_range"]),
                                                                warmup=float(self.p["warmup"]),
                                                                context_radius=max(100.0, self.p["sensor_range"]
                                                                                   + 20.0)))
        self.sim.set_sumo_lane_changes(self.rule_based)
        self.sim.reset(seed=int(self.p["seed"]), n_vehicles=int(self.p["n_vehicles"]))
        self._t_start = self.sim.time
        self.metrics.last_lane = self.sim.ego_lane_index
        # the clock stands just before the first scene while the bridge waits for its peers: a gate's watchdog
        # KEEP in that wait carries the clock time, and were that the first scene's stamp the gate would count
        # the scene as answered (no stamp gets two commands) and never answer it (one sync timeout per run
        # whenever the peers took longer than the gate's watchdog_timeout to come up)
        self._publish_clock(self._t_start - CLOCK_LEAD)
        if self.wait_for:
            deadline = time.monotonic() + float(self.p["wait_timeout"])
            while time.monotonic() < deadline and self._missing_peers():
                spin(0.05)
            missing = self._missing_peers()
            if missing:
                self.get_logger().warning(f"not ready after {self.p['wait_timeout']} s: {'; '.join(missing)}; "
                                          "starting anyway")
        self.get_logger().info(f"{self.p['scenario']} with {self.p['n_vehicles']} vehicles, seed {self.p['seed']}, "
                               f"{self.p['mode']} mode, controller {self.p['controller']}; t = {self._t_start} s")

    def _missing_peers(self) -> list[str]:
        """What ``wait_for_nodes`` still waits for: '<node> on <topic>' lines (empty: ready)."""
        missing = []
        for pub in self.pubs.values():
            infos = self.get_subscriptions_info_by_topic(pub.topic_name)
            names = {i.node_name for i in infos} | {i.node_namespace.rstrip("/") + "/" + i.node_name for i in infos}
            absent = [n for n in self.wait_for if n not in names]
            if absent or pub.get_subscription_count() < len(self.wait_for):
                missing.append(f"{', '.join(absent) or 'a match'} on {pub.topic_name}")
        if not self.rule_based and self.cmd_sub.get_publisher_count() == 0:
            missing.append(f"a publisher of {self.cmd_sub.topic_name}")
        return missing

    # ------------------------------------------------------------------ publishing
    def _publish_clock(self, t: float) -> None:
        self.clock_pub.publish(Clock(clock=seconds_to_stamp(t)))

    def publish_scene(self) -> Scene:
        scene = self.sim.scene()
        if self.p["frame_id"] != scene.frame_id:
            import dataclasses

            scene = dataclasses.replace(scene, frame_id=self.p["frame_id"])
        self._publish_clock(scene.stamp)
        if self.metrics.odometer_start is None:
            self.metrics.odometer_start = scene.ego.s
        msgs = scene_to_messages(scene)
        self._scene_stamp_ns = stamp_to_ns(msgs.ego.header.stamp)
        self._commands.clear()
        self._answered = False
        self._published_at = time.perf_counter()
        for t in INPUT_TYPES:
            self.pubs[t].publish(getattr(msgs, t))
        if self.p["markers"]:
            self.marker_pub.publish(scene_markers(scene, msgs.ego.header.stamp))
        return scene

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: LaneChangeCommand) -> None:
        stamp = msg.header.stamp
        if not 0 <= stamp.nanosec < 1_000_000_000:
            self._ignore("malformed_stamp", f"stamp nanosec {stamp.nanosec} is not in [0, 1e9)", msg)
            return
        stamp_ns = stamp_to_ns(stamp)
        if self.rule_based:
            self._ignore("rule_based_controller", "SUMO's LC2013 drives the ego (controller rule_based)", msg)
        elif self._scene_stamp_ns is None:
            self._ignore("before_first_scene", "no scene published yet", msg)
        elif stamp_ns < self._scene_stamp_ns:
            self._ignore("late", "for an older scene", msg)
        elif stamp_ns > self._scene_stamp_ns:
            self._ignore("unpublished_stamp", f"stamp {stamp_ns / 1e9:.9f} s was never published (the newest "
                                              f"scene is stamped {self._scene_stamp_ns / 1e9:.9f} s)", msg)
        elif self._answered or self._commands:
            self._ignore("duplicate", "the scene is already answered", msg)
        else:
            self._commands.append((msg, time.perf_counter(), command_problem(msg)))
            if self.p["mode"] == "realtime":
                self._apply_pending()

    def _ignore(self, why: str, text: str, msg: LaneChangeCommand) -> None:
        """Count (and, unless routine, log) a command that does not answer the newest scene."""
        m = self.metrics.ignored_commands
        m[why] = m.get(why, 0) + 1
        if why not in IGNORED_QUIET:
            self.last_event = f"ignored a command from {msg.source[:64]!r}: {text}"
            self.get_logger().warning(f"{self.last_event} ({m[why]} {why} so far)", throttle_duration_sec=5.0)

    def _apply_pending(self) -> bool:
        """Apply the first command received for the newest scene; False if none has arrived.

        A malformed command (:func:`command_problem`) answers the scene as KEEP.
        """
        if self._answered or not self._commands:
            return False
        msg, t_recv, problem = self._commands[0]
        self._answered = True
        if problem is not None:
            self.metrics.invalid_commands += 1
            self.last_event = (f"malformed command from {msg.source[:64]!r} for the scene stamped "
                               f"{self._scene_stamp_ns / 1e9:.9f} s: {problem}; KEEP")
            self.get_logger().warning(f"{self.last_event} ({self.metrics.invalid_commands} so far)",
                                      throttle_duration_sec=5.0)
            return True
        self._record_command(msg, t_recv - self._published_at)
        if msg.approved and msg.action != LaneChangeCommand.KEEP and not self.rule_based:
            if not self.sim.request_lane_change(Action(msg.action)):
                self.metrics.sumo_refused += 1
        return True

    def _sync_timeout(self, within: str | None = None) -> None:
        """The newest scene got no command within ``sync_timeout`` (or ``within``): it is answered by KEEP."""
        self._answered = True
        self.metrics.sync_timeouts += 1
        within = within or f"within sync_timeout {float(self.get_parameter('sync_timeout').value):g} s"
        self.last_event = (f"no command on {self.cmd_sub.topic_name} for the scene stamped "
                           f"{(self._scene_stamp_ns or 0) / 1e9:.9f} s {within}; KEEP")
        self.get_logger().warning(f"{self.last_event} ({self.metrics.sync_timeouts} so far; is the safety gate "
                                  f"running and remapped onto {self.cmd_sub.topic_name}?)",
                                  throttle_duration_sec=5.0)

    # ------------------------------------------------------------------ diagnostics
    def _problems(self) -> int:
        m = self.metrics
        return (m.invalid_commands + m.sync_timeouts
                + sum(n for k, n in m.ignored_commands.items() if k not in IGNORED_QUIET))

    def publish_diagnostics(self, force: bool = False) -> None:
        """The bridge's command summary on /diagnostics, at most every DIAGNOSTICS_PERIOD wall seconds.

        WARN while the last period had sync timeouts, ignored (other than late) or malformed commands.
        """
        now = time.monotonic()
        if not force and now - self._last_diag < DIAGNOSTICS_PERIOD:
            return
        self._last_diag = now
        m = self.metrics
        problems = self._problems()
        level = DiagnosticStatus.WARN if problems > self._diag_problems else DiagnosticStatus.OK
        self._diag_problems = problems
        message = self.last_event if level == DiagnosticStatus.WARN else "commands answered in time"
        values = {"decisions": m.decisions, "answered": len(m.latencies), "sync timeouts": m.sync_timeouts,
                  "invalid commands (KEEP)": m.invalid_commands,
                  **{f"ignored commands {k}": n for k, n in sorted(m.ignored_commands.items())},
                  "last event": self.last_event}
        status = common.diagnostic_status(f"{self.get_fully_qualified_name()}: commands", level, message, values)
        self.diag_pub.publish(common.diagnostic_array(self, [status]))
        if force:  # the run's final summary: let reliable subscribers have it before the node exits (at most 1 s)
            from rclpy.duration import Duration

            self.diag_pub.wait_for_all_acked(Duration(seconds=1.0))

    def _record_command(self, msg: LaneChangeCommand, latency: float) -> None:
        m = self.metrics
        m.latencies.append(latency)
        if msg.proposed_action != LaneChangeCommand.KEEP:
            m.proposed_changes += 1
            if msg.approved:
                m.approved_changes += 1
            else:
                name = _REASON_NAMES.get(msg.reason, str(msg.reason))
                m.gate_rejections[name] = m.gate_rejections.get(name, 0) + 1
        if msg.reason == LaneChangeCommand.REASON_WATCHDOG:
            m.watchdog_keeps += 1
        elif msg.reason == LaneChangeCommand.REASON_DECIDER_FALLBACK:
            m.fallback_keeps += 1

    # ------------------------------------------------------------------ simulation
    def advance_one(self) -> None:
        self.sim.advance(1)
        self.metrics.step(self.sim.ego_lane_index, self._base_lanes, self.sim.ego_collided,
                          self.sim.time - self._t_start)

    def report_progress(self) -> None:
        """Log 'progress N%' every 10 % of ``duration``."""
        duration = float(self.p["duration"])
        if duration <= 0:
            return
        pct = min(100, int(10 * (self.sim.time - self._t_start) / duration) * 10)  # whole periods may overshoot
        if pct > getattr(self, "_last_pct", 0):
            self._last_pct = pct
            self.get_logger().info(f"progress {pct}% ({self.sim.time - self._t_start:.0f} / {duration:.0f} s "
                                   f"simulated, {self.metrics.decisions} decisions)")

    def finished(self) -> bool:
        return self.p["duration"] > 0 and self.sim.time - self._t_start >= self.p["duration"] - 1e-9

    def run_sync(self, spin) -> None:
        timeout = lambda: float(self.get_parameter("sync_timeout").value)  # noqa: E731
        while rclpy.ok() and not self.finished():
            self.publish_scene()
            self.metrics.decisions += 1
            if not self.rule_based:
                deadline = time.perf_counter() + timeout()
                while not self._commands and time.perf_counter() < deadline:
                    spin(min(0.01, max(0.0, deadline - time.perf_counter())))
                if not self._apply_pending():
                    self._sync_timeout()
            for _ in range(int(self.p["decision_steps"])):
                self.advance_one()
            self.report_progress()
            self.publish_diagnostics()
            spin(0.0)
        self.publish_diagnostics(force=True)
        self.done = True

    def run_realtime(self, spin) -> None:
        step = self.sim.config.step_length
        factor = float(self.p["realtime_factor"])
        steps_per_decision = int(self.p["decision_steps"])
        wall0 = time.monotonic()
        sim0 = self.sim.time
        k = 0
        self.publish_scene()
        self.metrics.decisions += 1
        last_clock = 0.0
        while rclpy.ok() and not self.finished():
            next_wall = wall0 + (k + 1) * step / factor
            while True:
                now = time.monotonic()
                if now >= next_wall:
                    break
                spin(min(0.01, next_wall - now))
                if now - last_clock >= 0.02:  # interpolated /clock between SUMO steps
                    last_clock = now
                    self._publish_clock(min(sim0 + (now - wall0) * factor, sim0 + (k + 1) * step - CLOCK_LEAD))
            if not self._answered and not self.rule_based and \
                    time.perf_counter() - self._published_at > float(self.get_parameter("sync_timeout").value):
                self._sync_timeout()
            self.advance_one()
            self.report_progress()
            k += 1
            self._publish_clock(self.sim.time)
            self.publish_diagnostics()
            if k % steps_per_decision == 0 and not self.finished():
                if not self._answered and not self.rule_based:
                    self._sync_timeout("before the next scene")
                self.publish_scene()
                self.metrics.decisions += 1
        self.publish_diagnostics(force=True)
        self.done = True

    def write_metrics(self) -> dict:
        """Log the run's metrics, then write them to ``metrics_file`` (if set).

        :class:`MetricsNotWritten` if that fails (its parent was checked at start-up, but may have gone
        since); the metrics are in the log either way.
        """
        if self.sim is not None and self.metrics.odometer_start is not None:
            self.metrics.odometer_end = self.sim.scene().ego.s
        summary = self.metrics.summary()
        self.get_logger().info("metrics: " + json.dumps(summary))
        path = self.p["metrics_file"]
        if path:
            try:
                Path(path).parent.mkdir(parents=True, exist_ok=True)
                write_text_atomically(path, json.dumps(summary, indent=2))
            except OSError as exc:
                raise MetricsNotWritten(f"could not write metrics_file {path!r}: {exc.strerror or exc} "
                                        f"({type(exc).__name__}); the metrics are in the log line above") from None
        return summary

    def destroy_node(self):
        try:
            if self.sim is not None:
                self.sim.close()
        finally:
            super().destroy_node()


class MetricsNotWritten(RuntimeError):
    """``metrics_file`` could not be written at the end of the run."""


def drive(node: SumoBridge, spin) -> None:
    """The bridge's main loop (``common.run`` body): start, run until ``duration``, write the metrics.

    A ``metrics_file`` that cannot be written at the end is one error line and exit status 1; after a
    SIGINT/SIGTERM it is the same error line, and the exit status is the interrupt's.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation

    try:
        try:
            node.start(spin)
            if node.p["mode"] == "sync":
                node.run_sync(spin)
            else:
                node.run_realtime(spin)
        except rclpy_implementation.RCLError:
            if node.context.ok():
                raise
            # SIGINT/SIGTERM shut the context down while the loop published ("publisher's context is
            # invalid"): a shutdown like the others, not a traceback
            interrupted = ExternalShutdownException()
        except (KeyboardInterrupt, ExternalShutdownException) as exc:
            interrupted = exc
        else:
            interrupted = None
        if interrupted is not None:
            if node.p.get("metrics_file"):
                try:
                    node.write_metrics()
                except MetricsNotWritten as exc:  # the interrupt's exit status stands (review s9/diff L11)
                    node.get_logger().error(str(exc))
            raise interrupted
        if node.done:
            node.write_metrics()
    except MetricsNotWritten as exc:
        node.get_logger().error(str(exc))
        raise SystemExit(1) from None


def main(args=None) -> int:
    return common.run(SumoBridge, args, body=drive)


if __name__ == "__main__":
    raise SystemExit(main())
