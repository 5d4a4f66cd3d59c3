"""`SumoSimulation`: one ring-road scenario in SUMO (libsumo, or TraCI over TCP for comparison).

This is the one place that talks to SUMO. The Gymnasium environment (:mod:`sumo_bridge.env`), the
data collector and the ROS bridge node (``sumo_bridge/node.py``) all drive it; it imports no rclpy.
It owns libsumo (or the TraCI connection) and the ego's odometer; the Scene itself is built from the
context-subscription results by the pure :class:`sumo_bridge.observe.RingSensor`.

Typical use::

    sim = SumoSimulation("fast_lanes")
    sim.reset(seed=7, n_vehicles=60)        # a-priori placement from the seed, then 20 s warm-up
    result = sim.step(Action.LEFT)           # one decision: request, then 4 x 0.5 s
    scene = sim.scene()                      # scene_decider.scene.Scene at the current time
    sim.close()

Lower-level calls for a node that runs its own clock: :meth:`request_lane_change` (applies a
change now if SUMO says it is possible), :meth:`advance` (n sim steps), :meth:`scene`,
:attr:`time`, :attr:`ego_speed`, :meth:`lane_change_possible`, :meth:`set_sumo_lane_changes`
(let SUMO's LC2013 drive the ego: the rule-based controller), :attr:`ego_collided`.

Conventions (docs/architecture.md): lane index 0 is the rightmost lane; ``Action.LEFT`` targets
index + 1, ``Action.RIGHT`` index - 1. Scene positions are vehicle centres; the ring is unwrapped
so ``vehicle.s - scene.ego.s`` is the signed distance along the ring and ``ego.s`` is the ego's
odometer (ring position of its departure plus the distance driven along the road).

SUMO settings (method.md, platform-notes.md): ``--step-length 0.5 --lanechange.duration 2
--time-to-teleport -1 --collision.action warn --seed <from the scenario seed>``. The ego has lane
change mode 768 (no own lane changes, TraCI requests respect the gaps of others); the traffic uses
LC2013 with SUMO's default mode. Every vehicle's looping route is renewed every ~7,190 s of
simulated time (:meth:`SumoSimulation._renew_routes_if_due`), so none ever ends; episodes shorter
than that never see a renewal. libsumo holds one simulation per process: a second
``SumoSimulation`` on libsumo takes it over and the first one then refuses every call.
"""
from __future__ import annotations

import atexit
import math
import numbers
import shutil
import tempfile
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from traci.constants import CMD_GET_VEHICLE_VARIABLE

from scene_decider.scene import Action, Scene
from sumo_bridge.observe import (CONTEXT_VARS, SENSOR_RANGE_MIN, SENSOR_RANGE_REASON, EgoReading, RingSensor,
                                 VehicleInfo)
from sumo_bridge import scenarios
from sumo_bridge.scenarios import (EGO_ID, Placement, ScenarioSpec, build_scenario, get_scenario, sample_placement,
                                   sumo_binary, vehicles_xml)

LANE_CHANGE_MODE_AGENT = 768  # no autonomous changes; TraCI requests respect others' gaps
LANE_CHANGE_MODE_SUMO = 1621  # SUMO's default: LC2013 decides (rule-based controller)


@dataclass(frozen=True)
class SimConfig:
    """SUMO settings and the agent's sensor (SI units)."""

    step_length: float = 0.5  # [s] SUMO step
    decision_steps: int = 4  # sim steps per decision (2 s)
    lane_change_duration: float = 2.0  # [s] a lane change is a 2 s manoeuvre
    warmup: float = 20.0  # [s] after the standstill start, before the first decision
    sensor_range: float = 80.0  # [m] along the ring, both directions (d_max)
    context_radius: float = 100.0  # [m] Euclidean pre-filter of SUMO's context subscription (>= range)
    backend: str = "libsumo"  # "libsumo" or "traci" (TCP, for the benchmark baseline)
    cache_dir: str | None = None  # scenario build cache (default: scenarios.default_cache_dir())
    extra_args: tuple[str, ...] = ()  # appended to the SUMO command line

    def __post_init__(self) -> None:
        if self.backend not in ("libsumo", "traci"):
            raise ValueError(f"SimConfig.backend must be 'libsumo' or 'traci', got {self.backend!r}")
        for name, lowest, strict, why in (
                ("step_length", 0.0, True, ""), ("lane_change_duration", 0.0, True, ""), ("warmup", 0.0, False, ""),
                ("sensor_range", SENSOR_RANGE_MIN, False, f" ({SENSOR_RANGE_REASON})"), ("context_radius", 0.0, True, "")):
            value = getattr(self, name)  # NaN fails every comparison, so test for the good range
            number = isinstance(value, numbers.Real) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and (value > lowest if strict else value >= lowest)):
                raise ValueError(f"SimConfig.{name} must be a finite number {'>' if strict else '>='} {lowest:g}"
                                 f"{why}, got {value!r}")
        steps = self.decision_steps
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
            raise ValueError(f"SimConfig.decision_steps must be an integer >= 1, got {steps!r}")
        if self.context_radius < self.sensor_range:
            raise ValueError("SimConfig.context_radius must be >= sensor_range")

    @property
    def decision_interval(self) -> float:
        """[s] time between two decisions."""
        return self.step_length * self.decision_steps


@dataclass(frozen=True)
class StepResult:
    """What one decision did."""

    requested: Action  # the action asked for (KEEP when SUMO drives the ego)
    executed: bool  # a lane change started in this decision period
    refused: bool  # a change was requested but SUMO's check said it is not possible (lane kept)
    lane_change: int  # +1 left, -1 right, 0: the ego's lane change in this period
    ego_speed: float  # [m/s] at the end of the period
    ego_collision: bool  # the ego was part of a collision in this period
    time: float  # [s] simulation time at the end of the period


class SimulationClosedError(RuntimeError):
    """The simulation was closed (or another SumoSimulation took over this process's libsumo)."""


_LIBSUMO_OWNER: weakref.ReferenceType | None = None
_LIBSUMO_STARTED = False


def _close_libsumo_at_exit() -> None:
    global _LIBSUMO_STARTED
    if _LIBSUMO_STARTED:
        try:
            import libsumo

            libsumo.close()
        except Exception:
            pass
        _LIBSUMO_STARTED = False


atexit.register(_close_libsumo_at_exit)


@dataclass
class _EgoTrack:
    ring: float = 0.0  # [m] centre ring position at the last update
    laps: int = 0
    lane_change_dir: int = 0
    collided: bool = False


class SumoSimulation:
    """One scenario in SUMO with the ego ``"ego"``; see the module docstring."""

    def __init__(self, scenario: str | ScenarioSpec = "highway", config: SimConfig = SimConfig()) -> None:
        self.spec = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.config = config
        self.files = build_scenario(self.spec, config.cache_dir)
        self._tmp = Path(tempfile.mkdtemp(prefix="sumo_bridge-"))
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._tmp), True)
        self._api: Any = None  # the libsumo module or a traci Connection
        self._traci_label: str | None = None
        self._closed = False
        self._displaced = False
        self.placement: Placement | None = None
        self._info: dict[str, VehicleInfo] = {}
        self._ego = _EgoTrack()
        self.sensor = RingSensor(self.spec, config.sensor_range)  # the pure observation (sumo_bridge.observe)
        self._sumo_drives_ego = False
        self._scene_cache: tuple[float, bool, Scene] | None = None
        self.collisions = 0  # vehicles in collisions since reset (counted per step)
        self._renew_routes_at = math.inf  # [s] simulation time of the next route renewal (_renew_routes)
        self.route_renewals = 0  # since reset

    # ---------------------------------------------------------------- lifecycle

    def _sumo_args(self, route_file: Path, sumo_seed: int) -> list[str]:
        c = self.config
        return ["-n", str(self.files.net), "-r", f"{self.files.routes},{route_file}",
                "--step-length", str(c.step_length), "--lanechange.duration", str(c.lane_change_duration),
                "--time-to-teleport", "-1", "--collision.action", "warn", "--seed", str(sumo_seed),
                "--begin", "0", "--no-step-log", "true", "--no-warnings", "true",
                "--duration-log.disable", "true", "--xml-validation", "never", *c.extra_args]

    def _check_open(self) -> None:
        if self._closed:
            raise SimulationClosedError("this SumoSimulation is closed")
        if self._displaced:
            raise SimulationClosedError("another SumoSimulation took over this process's libsumo "
                                        "(libsumo runs one simulation per process)")

    def reset(self, seed: int | None = None, n_vehicles: int | None = None,
              placement: Placement | None = None, warmup: float | None = None) -> Placement:
        """Start a new episode and return its placement.

        ``seed`` fixes positions, driver types, ``n`` (if ``n_vehicles`` is None: drawn from the
        scenario's training range) and SUMO's random seed; ``placement`` (e.g. hand-placed
        vehicles for a test) overrides the sampling. All vehicles are inserted at t = 0 and the
        simulation then runs ``warmup`` seconds (default ``config.warmup``) with the ego keeping
        its lane (or driven by LC2013 if :meth:`set_sumo_lane_changes` is on).
        """
        global _LIBSUMO_OWNER, _LIBSUMO_STARTED
        if self._closed:
            raise SimulationClosedError("this SumoSimulation is closed")
        self.placement = placement if placement is not None else sample_placement(self.spec, seed, n_vehicles)
        route_file = self._tmp / "vehicles.rou.xml"
        route_file.write_text(vehicles_xml(self.spec, self.placement))
        args = self._sumo_args(route_file, self.placement.sumo_seed)
        if self.config.backend == "libsumo":
            import libsumo

            owner = _LIBSUMO_OWNER() if _LIBSUMO_OWNER is not None else None
            if owner is not None and owner is not self and not owner._closed:
                warnings.warn("a second SumoSimulation takes over libsumo; the first one is now unusable",
                              RuntimeWarning, stacklevel=2)
                owner._displaced = True
            _LIBSUMO_OWNER = weakref.ref(self)
            self._displaced = False
            if _LIBSUMO_STARTED:
                libsumo.load(args)
            else:
                libsumo.start([sumo_binary(), *args])
                _LIBSUMO_STARTED = True
            self._api = libsumo
        else:
            import traci

            if self._api is None:
                self._traci_label = f"sumo_bridge-{id(self)}"
                traci.start([sumo_binary(), *args], label=self._traci_label)
                self._api = traci.getConnection(self._traci_label)
            else:
                self._api.load(args)
        self._info = {v.id: VehicleInfo(v.params.vehicle_class, v.params.length, v.params.width)
                      for v in self.placement.vehicles}
        self._ego = _EgoTrack(ring=self.placement.ego.position)
        self._scene_cache = None
        self.collisions = 0
        self._renew_routes_at = self._route_renewal_period()
        self.route_renewals = 0
        api = self._api
        api.simulationStep()  # inserts every vehicle (depart = 0) at its departure position
        if EGO_ID not in api.vehicle.getIDList():
            raise RuntimeError(f"SUMO did not insert the ego (placement seed {self.placement.seed})")
        api.vehicle.setLaneChangeMode(EGO_ID, LANE_CHANGE_MODE_SUMO if self._sumo_drives_ego
                                      else LANE_CHANGE_MODE_AGENT)
        api.vehicle.subscribeContext(EGO_ID, CMD_GET_VEHICLE_VARIABLE, self.config.context_radius,
                                     list(CONTEXT_VARS))
        self._update_ego()
        steps = round((self.config.warmup if warmup is None else warmup) / self.config.step_length)
        if steps:
            self.advance(steps)
        self._ego.collided = False
        self.collisions = 0
        return self.placement

    def close(self) -> None:
        """End the simulation (libsumo stays loaded for the process; TraCI's connection closes)."""
        if self._closed:
            return
        self._closed = True
        if self._api is not None and self.config.backend == "traci":
            try:
                self._api.close()
            except Exception:
                pass
        self._api = None
        self._finalizer()

    def __enter__(self) -> "SumoSimulation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- stepping

    @property
    def api(self) -> Any:
        """The libsumo module or the TraCI connection (for callers that need more of SUMO)."""
        self._check_open()
        if self._api is None:
            raise RuntimeError("call reset() first")
        return self._api

    @property
    def time(self) -> float:
        """[s] current simulation time."""
        return float(self.api.simulation.getTime())

    @property
    def ego_speed(self) -> float:
        """[m/s] the ego's current speed."""
        return float(self.api.vehicle.getSpeed(EGO_ID))

    @property
    def ego_lane_index(self) -> int:
        return int(self.api.vehicle.getLaneIndex(EGO_ID))

    @property
    def desired_speed(self) -> float:
        """[m/s] the ego's desired speed (its maxSpeed, 10 m/s in method.md)."""
        if self.placement is None:
            raise RuntimeError("call reset() first")
        return self.placement.ego.params.max_speed

    @property
    def ego_collided(self) -> bool:
        """The ego was part of a collision during the last :meth:`advance` (or :meth:`step`)."""
        return self._ego.collided

    def advance(self, steps: int = 1) -> None:
        """Run ``steps`` SUMO steps (0.5 s each), recording collisions in every step."""
        sim = self.api.simulation
        step = sim.step  # libsumo/TraCI simulation.step(): one step, without the step-listener wrapper
        self._ego.collided = False
        for i in range(steps):
            step()
            if sim.getCollidingVehiclesNumber():
                ids = sim.getCollidingVehiclesIDList()
                self.collisions += len(ids)
                if EGO_ID in ids:
                    self._ego.collided = True
            if i % 16 == 15:  # keep the odometer's wrap detection within half a ring
                self._update_ego()
                self._renew_routes_if_due()
        self._update_ego()
        self._renew_routes_if_due()
        self._scene_cache = None

    def _route_renewal_period(self) -> float:
        """[s] half of what a route guarantees: renewals come in time even 16 steps late."""
        return scenarios.route_time_guaranteed(self.spec) / 2.0

    def _renew_routes_if_due(self) -> None:
        """Give every vehicle ``ROUTE_REPEAT`` laps again from its edge, every :meth:`_route_renewal_period`.

        The routes of ``ROUTE_REPEAT`` laps would end after about 4 h of simulated time (the ego's after
        ~24,500 s: the bridge then failed with "Vehicle 'ego' is not known"). The first renewal is at
        about 7,190 s, so shorter episodes (every one the project collects or evaluates) never reach
        one and run exactly as before; the route ahead stays the same ring, lap after lap.
        """
        now = float(self._api.simulation.getTime())
        if now < self._renew_routes_at:
            return
        v = self._api.vehicle
        for vid in v.getIDList():
            v.setRoute(vid, scenarios.ring_route(self.spec, v.getRoadID(vid)))
        self.route_renewals += 1
        self._renew_routes_at = now + self._route_renewal_period()

    def _update_ego(self) -> None:
        v = self._api.vehicle
        ring = self.sensor.centre_ring(v.getRoadID(EGO_ID), v.getLanePosition(EGO_ID), self._info[EGO_ID].length)
        if ring < self._ego.ring - self.spec.ring_length / 2.0:
            self._ego.laps += 1
        elif ring > self._ego.ring + self.spec.ring_length / 2.0:
            self._ego.laps -= 1
        self._ego.ring = ring

    def lane_change_possible(self, direction: int) -> bool:
        """SUMO's verdict (``couldChangeLane``) on a change now: +1 left, -1 right.

        False where no lane exists, while a change is in progress, and in the step after a
        vehicle's insertion or the end of a change (SUMO has not evaluated the situation yet).
        """
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 (left) or -1 (right), got {direction!r}")
        return bool(self.api.vehicle.couldChangeLane(EGO_ID, direction))

    def request_lane_change(self, action: Action | int) -> bool:
        """Apply ``action`` now if SUMO says it is possible; returns whether the change was started.

        KEEP returns False. A refused request leaves no pending request in SUMO (it is only sent
        after ``couldChangeLane`` agreed, with a duration of one step). While SUMO drives the ego
        (:meth:`set_sumo_lane_changes`), requests are ignored and False is returned.
        """
        action = Action(int(action))
        if action == Action.KEEP or self._sumo_drives_ego:
            return False
        direction = 1 if action == Action.LEFT else -1
        if not self.lane_change_possible(direction):
            return False
        v = self.api.vehicle
        v.changeLane(EGO_ID, v.getLaneIndex(EGO_ID) + direction, self.config.step_length)
        self._ego.lane_change_dir = direction
        self._scene_cache = None
        return True

    def step(self, action: Action | int = Action.KEEP) -> StepResult:
        """One decision: apply ``action`` (if possible), then run ``decision_steps`` SUMO steps."""
        action = Action(int(action))
        if action not in (Action.KEEP, Action.LEFT, Action.RIGHT):
            raise ValueError(f"unknown action {action!r}")
        lane_before = self.ego_lane_index
        started = self.request_lane_change(action)
        self.advance(self.config.decision_steps)
        lane_after = self.ego_lane_index
        change = (lane_after > lane_before) - (lane_after < lane_before)
        if self._sumo_drives_ego:
            requested = Action.KEEP
            executed = change != 0
            refused = False
        else:
            requested = action
            want = 0 if action == Action.KEEP else (1 if action == Action.LEFT else -1)
            executed = started and change == want
            refused = action != Action.KEEP and not executed
            if started and not executed:  # SUMO dropped it in the step after the check (rare)
                self._ego.lane_change_dir = 0
        return StepResult(requested, executed, refused, change, self.ego_speed, self._ego.collided, self.time)

    def set_sumo_lane_changes(self, enabled: bool) -> None:
        """Let SUMO's LC2013 change the ego's lanes (rule-based controller) or not (agent control).

        Takes effect now if a simulation is running and is kept across resets.
        """
        self._sumo_drives_ego = bool(enabled)
        if self._api is not None and not self._closed and not self._displaced:
            self._api.vehicle.setLaneChangeMode(EGO_ID, LANE_CHANGE_MODE_SUMO if enabled
                                                else LANE_CHANGE_MODE_AGENT)

    @property
    def sumo_drives_ego(self) -> bool:
        return self._sumo_drives_ego

    # ---------------------------------------------------------------- observation

    def scene(self, with_xy: bool = False) -> Scene:
        """The Scene the agent sees now (cached until the simulation moves).

        Built by :meth:`sumo_bridge.observe.RingSensor.scene` from the context subscription: every
        vehicle whose centre is within ``sensor_range`` along the ring, the lanes and signs at the
        ego, the ego's odometer ``s``, lane, speed and lane change, and ``perception_range``
        (``sensor_range`` minus half the longest vehicle type). ``x``/``y`` (map frame, centre) only
        if ``with_xy``.
        """
        api = self.api
        t = float(api.simulation.getTime())
        if self._scene_cache is not None and self._scene_cache[0] == t and self._scene_cache[1] == with_xy:
            return self._scene_cache[2]
        v = api.vehicle
        ego = EgoReading(laps=self._ego.laps, last_ring=self._ego.ring,
                         lateral_position=v.getLateralLanePosition(EGO_ID), lateral_speed=v.getLateralSpeed(EGO_ID),
                         requested_direction=self._ego.lane_change_dir,
                         desired_speed=self.placement.ego.params.max_speed)
        scene = self.sensor.scene(v.getContextSubscriptionResults(EGO_ID), self._info, ego, t,
                                  self._centre_xy if with_xy else None)
        self._scene_cache = (t, with_xy, scene)
        return scene

    def _centre_xy(self, vid: str, length: float) -> tuple[float, float]:
        v = self._api.vehicle
        fx, fy = v.getPosition(vid)
        heading = math.radians(v.getAngle(vid))  # navigational: 0 = north, clockwise
        return fx - 0.5 * length * math.sin(heading), fy - 0.5 * length * math.cos(heading)

