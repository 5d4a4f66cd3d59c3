"""What the closed loop reports about one drive of the bridge (pure: no rclpy, no SUMO).

:class:`DriveMetrics` is filled by :mod:`sumo_bridge.node` every simulation step and decision;
:meth:`DriveMetrics.summary` gives the JSON the bridge writes to ``metrics_file`` and
``closed_loop`` prints. Mean speed is :func:`scene_decider.evaluation.metrics.odometer_mean_speed`
(distance driven along the road / simulated time), the definition the offline evaluation uses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from scene_decider.evaluation.metrics import odometer_mean_speed
from scene_decider.percentile import percentile
from sumo_bridge.scenarios import EDGES, SCENARIOS, SLOTS_PER_EDGE


def vehicle_range(scenario: str | None = None) -> tuple[int, int]:
    """Allowed traffic-vehicle counts (the ego not counted): at least 1, at most the start slots - 1.

    ``scenario`` None: the range every scenario accepts (the bridge's ``n_vehicles`` parameter and
    ``closed_loop --n-vehicles``).
    """
    specs = [SCENARIOS[scenario]] if scenario is not None else list(SCENARIOS.values())
    return 1, min(len(EDGES) * SLOTS_PER_EDGE * s.base_lanes for s in specs) - 1


N_VEHICLES_RANGE = vehicle_range()
#: the bridge's other parameter ranges that ``closed_loop`` checks up front (its options pass them on)
SEED_RANGE = (0, 2 ** 31 - 1)
DURATION_MAX = 1e7  # [s] simulated
REALTIME_FACTOR_RANGE = (0.01, 100.0)
WAIT_TIMEOUT_MAX = 3600.0  # [s] wall, the bridge's wait_timeout (closed_loop --startup-timeout)
SYNC_TIMEOUT_RANGE = (0.001, 600.0)  # [s] wall, the bridge's sync_timeout (closed_loop --sync-timeout)


@dataclass
class DriveMetrics:
    """Counters of one drive after warm-up; ``odometer_start``/``odometer_end`` [m] are the ego's ``s``."""

    scenario: str = ""
    controller: str = ""
    seed: int = 0
    n_vehicles: int = 0
    sim_time: float = 0.0  # [s] simulated, after warm-up
    steps: int = 0
    odometer_start: float | None = None  # [m] ego.s at the first decision
    odometer_end: float | None = None  # [m] ego.s at the end of the drive
    fast_lane_steps: int = 0
    lane_changes: int = 0
    ego_collisions: int = 0
    decisions: int = 0
    proposed_changes: int = 0  # commands whose proposed action was LEFT/RIGHT
    approved_changes: int = 0
    gate_rejections: dict[str, int] = field(default_factory=dict)  # reason name -> count (proposed changes)
    watchdog_keeps: int = 0
    fallback_keeps: int = 0
    sync_timeouts: int = 0  # decision periods that went on without a command (KEEP)
    sumo_refused: int = 0  # approved changes that SUMO's own check refused
    invalid_commands: int = 0  # malformed commands for the newest scene, answered as KEEP
    ignored_commands: dict[str, int] = field(default_factory=dict)  # why -> count: not for the newest scene
    latencies: list[float] = field(default_factory=list)  # [s] wall: inputs published -> command received
    last_lane: int | None = None  # ego lane index after the previous step

    def step(self, lane: int, base_lanes: int, collided: bool, sim_time: float) -> None:
        """One simulation step: ``lane`` index of the ego after it (>= ``base_lanes``: a fast lane)."""
        self.steps += 1
        if self.last_lane is not None and lane != self.last_lane:
            self.lane_changes += 1
        self.last_lane = lane
        if lane >= base_lanes:
            self.fast_lane_steps += 1
        if collided:
            self.ego_collisions += 1
        self.sim_time = sim_time

    def mean_speed(self) -> float | None:
        """[m/s] odometer mean speed of the drive; None before any simulated time."""
        if self.odometer_start is None or self.odometer_end is None or self.sim_time <= 0:
            return None
        return odometer_mean_speed(self.odometer_end - self.odometer_start, self.sim_time)

    def summary(self) -> dict:
        """JSON-ready figures (None where undefined, e.g. latencies of the rule-based controller)."""
        lat = sorted(self.latencies)

        def ms(q: float):
            v = percentile(lat, q)
            return None if math.isnan(v) else v * 1e3

        return {
            "scenario": self.scenario, "controller": self.controller, "seed": self.seed,
            "n_vehicles": self.n_vehicles, "sim_time_s": round(self.sim_time, 3), "decisions": self.decisions,
            "mean_speed_mps": self.mean_speed(),
            "fast_lane_share": self.fast_lane_steps / self.steps if self.steps else None,
            "lane_changes": self.lane_changes, "ego_collisions": self.ego_collisions,
            "proposed_changes": self.proposed_changes, "approved_changes": self.approved_changes,
            "gate_rejections": sum(self.gate_rejections.values()),
            "gate_rejections_by_reason": dict(sorted(self.gate_rejections.items())),
            "watchdog_keeps": self.watchdog_keeps, "fallback_keeps": self.fallback_keeps,
            "sync_timeouts": self.sync_timeouts, "sumo_refused": self.sumo_refused,
            "invalid_commands": self.invalid_commands, "ignored_commands": dict(sorted(self.ignored_commands.items())),
            "latency_p50_ms": ms(50), "latency_p99_ms": ms(99), "latency_max_ms": lat[-1] * 1e3 if lat else None,
        }
