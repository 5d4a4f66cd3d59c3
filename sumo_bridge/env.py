"""Gymnasium environments ``SceneDecider/Highway-v0`` and ``SceneDecider/FastLanes-v0``.

One step is one tactical decision (2 s = 4 SUMO steps of 0.5 s). ``Discrete(3)`` actions:
0 keep lane, 1 change left (lane index + 1), 2 change right (index - 1). The ego's own lane
changes are off; a requested change is executed only if SUMO says it is possible now
(``couldChangeLane``), otherwise the ego keeps its lane and ``info['refused']`` is True.

**Observation**: the structured :class:`scene_decider.scene.Scene` itself (vehicles within 80 m
along the ring, lanes, signs, ego state; SI units) -- the same type the ROS decider builds from the
messages. Its space is :class:`SceneSpace`, a custom ``gymnasium.spaces.Space`` (``contains``
validates a Scene, ``sample`` draws a random one). Wrap the environment in
:class:`FeatureObservation` to get the paper's arrays from :func:`scene_decider.features.scene_features`
as a ``Dict`` of ``Sequence``/``Box`` spaces instead (the Scene then moves to ``info['scene']``).

**Reward** (method.md): ``r = 1 - |v - v_des| / v_des - p_lc * [lane change]`` with ``v`` the ego's
speed at the end of the decision period, ``v_des`` its desired speed (10 m/s), ``p_lc`` =
``lane_change_penalty`` charged for every requested change (``penalize='requested'``, as the offline
trainer does) or only for executed ones (``penalize='executed'``).

**Episodes** end by truncation after ``episode_length`` decisions (default 200 = 400 s after a 20 s
warm-up), or terminate when the ego collides (SUMO's ``--collision.action warn``; does not happen
with SUMO's safety checks in practice). ``info['time']`` is SUMO's clock: its first 0.5 s step only
inserts the vehicles, so the first decision is at t = 20.5 s and a default episode ends at 420.5 s.

``reset(seed=s)`` is reproducible: the seed fixes n (unless given), positions, driver types and
SUMO's seed, so the same seed gives the same traffic for every agent. ``reset`` options override
the constructor's: ``n_vehicles``, ``episode_length``, ``lane_change_penalty``, ``penalize``,
``ego_lane_changes`` ('agent', or 'sumo' to let LC2013 drive the ego: the rule-based controller),
``placement`` (a :class:`sumo_bridge.scenarios.Placement`). Options are checked (:class:`EnvConfig`):
a wrong type raises TypeError, a value out of range (NaN and infinities included) ValueError.

``info`` of reset and step: ``seed``, ``n_vehicles``, ``decision``, ``time`` [s], ``speed`` [m/s],
``speed_reward``, ``can_change_left`` / ``can_change_right`` (SUMO's verdict for the next
decision); step adds ``requested``, ``executed``, ``refused``, ``lane_change`` (+1/-1/0),
``collision``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from scene_decider.features import (LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES, FeatureConfig,
                                    scene_features)
from scene_decider.scene import (Action, EgoState, Lane, Scene, SceneValidationError, Vehicle, VehicleClass,
                                 validate_scene)
from sumo_bridge.scenarios import Placement, ScenarioSpec, get_scenario
from sumo_bridge.sim import SimConfig, SumoSimulation

EGO_LANE_CHANGES = ("agent", "sumo")
PENALIZE = ("requested", "executed")


def _int_option(name: str, value: Any, minimum: int, none_ok: bool = False) -> int | None:
    """``value`` as a Python int >= ``minimum`` (int or numpy integer; not bool, not an integral float)."""
    if value is None and none_ok:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int{' or None' if none_ok else ''}, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}{' or None' if none_ok else ''}, got {value}")
    return int(value)


def _number_option(name: str, value: Any, minimum: float, strict: bool, none_ok: bool = False) -> float | None:
    """``value`` as a finite Python float >= (``strict``: >) ``minimum`` (any real number except bool)."""
    or_none = " or None" if none_ok else ""
    if value is None and none_ok:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number{or_none}, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number) or number < minimum or (strict and number == minimum):
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {minimum:g}{or_none}, "
                         f"got {number!r}")
    return number


def _choice_option(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if not (isinstance(value, str) and value in choices):
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


@dataclass(frozen=True)
class EnvConfig:
    """Options of the environment (every field can also be given to ``reset`` in ``options``).

    Checked on construction: a value of the wrong type raises TypeError, one out of range (NaN and
    infinities included) ValueError, both naming the option. Integer options take ``int`` or numpy
    integers (stored as ``int``; ``bool`` and integral floats such as 40.0 are refused); the two
    number options take any real number except ``bool`` (stored as ``float``).
    """

    scenario: str = "highway"  # 'highway' or 'fast_lanes'
    n_vehicles: int | None = None  # traffic vehicles (ego not counted); None: drawn per episode from the scenario's range
    episode_length: int = 200  # decisions (2 s each) per episode
    lane_change_penalty: float = 0.01  # p_lc >= 0 subtracted from the reward for a lane change
    penalize: str = "requested"  # 'requested': every requested change; 'executed': executed changes only
    desired_speed: float | None = None  # [m/s] v_des of the reward; None: the ego's maxSpeed (10 m/s)
    ego_lane_changes: str = "agent"  # 'agent': the actions decide; 'sumo': LC2013 drives the ego
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str):
            raise TypeError(f"scenario must be a str, got {self.scenario!r} ({type(self.scenario).__name__})")
        get_scenario(self.scenario)
        if not isinstance(self.sim, SimConfig):
            raise TypeError(f"sim must be a SimConfig or a dict of its fields, got {self.sim!r} "
                            f"({type(self.sim).__name__})")
        checked = {
            "n_vehicles": _int_option("n_vehicles", self.n_vehicles, 0, none_ok=True),
            "episode_length": _int_option("episode_length", self.episode_length, 1),
            "lane_change_penalty": _number_option("lane_change_penalty", self.lane_change_penalty, 0.0, strict=False),
            "desired_speed": _number_option("desired_speed", self.desired_speed, 0.0, strict=True, none_ok=True),
        }
        _choice_option("penalize", self.penalize, PENALIZE)
        _choice_option("ego_lane_changes", self.ego_lane_changes, EGO_LANE_CHANGES)
        for name, value in checked.items():  # numpy numbers -> Python ones (same values)
            object.__setattr__(self, name, value)


_OPTION_KEYS = ("n_vehicles", "episode_length", "lane_change_penalty", "penalize", "desired_speed",
                "ego_lane_changes")


class SceneSpace(spaces.Space):
    """The space of :class:`Scene` observations: ``contains`` runs ``validate_scene``."""

    def __init__(self, max_lanes: int = 4, max_vehicles: int = 64, sensor_range: float = 80.0,
                 seed: int | None = None) -> None:
        super().__init__(shape=None, dtype=None, seed=seed)
        self.max_lanes = max_lanes
        self.max_vehicles = max_vehicles
        self.sensor_range = sensor_range

    @property
    def is_np_flattenable(self) -> bool:
        return False

    def contains(self, x: Any) -> bool:
        if not isinstance(x, Scene):
            return False
        try:
            validate_scene(x)
        except SceneValidationError:
            return False
        return all(abs(v.s - x.ego.s) <= self.sensor_range + 1e-6 for v in x.vehicles)

    def sample(self, mask: Any = None, probability: Any = None) -> Scene:
        """A random valid Scene (for tests of consumers; not a realistic traffic state)."""
        rng = self.np_random
        n_lanes = int(rng.integers(1, self.max_lanes + 1))
        ego_lane = int(rng.integers(n_lanes))
        ego = EgoState(s=float(rng.uniform(0, 1000)), lane_index=ego_lane, speed=float(rng.uniform(0, 10)),
                       desired_speed=10.0)
        vehicles = tuple(
            Vehicle(f"v{i}", VehicleClass(int(rng.integers(1, 4))),
                    ego.s + float(rng.uniform(-self.sensor_range, self.sensor_range)),
                    int(rng.integers(n_lanes)), float(rng.uniform(0, 12)), float(rng.uniform(2, 14.5)))
            for i in range(int(rng.integers(0, self.max_vehicles + 1))))
        lanes = tuple(Lane(i, True) for i in range(n_lanes))
        return Scene(stamp=0.0, ego=ego, vehicles=vehicles, lanes=lanes)

    def __repr__(self) -> str:
        return f"SceneSpace(max_lanes={self.max_lanes}, sensor_range={self.sensor_range})"

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, SceneSpace) and (other.max_lanes, other.sensor_range) == (
            self.max_lanes, self.sensor_range)


class SceneDeciderEnv(gymnasium.Env):
    """The ring-road lane-change environment over :class:`SumoSimulation` (see module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | None = None, config: EnvConfig | None = None, render_mode: str | None = None,
                 **options: Any) -> None:
        """``scenario`` ('highway' or 'fast_lanes'; default: the config's, else 'highway'), a full
        ``config``, and/or single :class:`EnvConfig` fields as keywords (they override ``config``)."""
        if render_mode is not None:
            raise ValueError("SceneDeciderEnv has no render modes (use sumo-gui on the scenario files)")
        if config is not None and not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig or None, got {config!r} ({type(config).__name__})")
        if config is None:
            base = EnvConfig(scenario=scenario or "highway")
        elif scenario is not None and get_scenario(scenario).name != get_scenario(config.scenario).name:
            raise ValueError(f"scenario {scenario!r} conflicts with config.scenario {config.scenario!r}")
        else:
            base = config
        if "sim" in options and isinstance(options["sim"], dict):
            options["sim"] = SimConfig(**options["sim"])
        unknown = set(options) - set(_OPTION_KEYS) - {"sim"}
        if unknown:
            raise TypeError(f"unknown SceneDeciderEnv options {sorted(unknown)}; allowed: {_OPTION_KEYS + ('sim',)}")
        self.config = replace(base, **options)
        self.scenario: ScenarioSpec = get_scenario(self.config.scenario)
        self.action_space = spaces.Discrete(3)
        self.observation_space = SceneSpace(self.scenario.max_lanes, sensor_range=self.config.sim.sensor_range)
        self.render_mode = None
        self.sim: SumoSimulation | None = None
        self._episode = self.config
        self._decision = 0
        self._seed: int | None = None

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Scene, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        placement: Placement | None = options.pop("placement", None)
        unknown = set(options) - set(_OPTION_KEYS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: {_OPTION_KEYS + ('placement',)}")
        self._episode = replace(self.config, **options)
        scenario_seed = int(seed) if seed is not None else int(self.np_random.integers(2 ** 31 - 1))
        if self.sim is None:
            self.sim = SumoSimulation(self.scenario, self.config.sim)
        self.sim.set_sumo_lane_changes(self._episode.ego_lane_changes == "sumo")
        placed = self.sim.reset(seed=scenario_seed, n_vehicles=self._episode.n_vehicles, placement=placement)
        self._seed = placed.seed
        self._decision = 0
        scene = self.sim.scene()
        return scene, self._info(scene)

    def step(self, action: int) -> tuple[Scene, float, bool, bool, dict]:
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (keep), 1 (left) or 2 (right), got {action!r}")
        result = self.sim.step(Action(int(action)))
        self._decision += 1
        scene = self.sim.scene()
        speed_reward = self._speed_reward(result.ego_speed)
        cfg = self._episode
        if cfg.penalize == "requested" and not self.sim.sumo_drives_ego:
            charged = result.requested != Action.KEEP
        else:  # only executed changes (always so for LC2013's own changes)
            charged = result.executed
        reward = speed_reward - cfg.lane_change_penalty * float(charged)
        info = self._info(scene, speed_reward)
        info.update(requested=int(result.requested), executed=result.executed, refused=result.refused,
                    lane_change=result.lane_change, collision=result.ego_collision)
        terminated = result.ego_collision
        truncated = self._decision >= cfg.episode_length and not terminated
        return scene, float(reward), terminated, truncated, info

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # ------------------------------------------------------------------ helpers

    @property
    def desired_speed(self) -> float:
        if self._episode.desired_speed is not None:
            return self._episode.desired_speed
        return self.sim.desired_speed if self.sim is not None and self.sim.placement else 10.0

    def _speed_reward(self, speed: float) -> float:
        v_des = self.desired_speed
        return 1.0 - abs(speed - v_des) / v_des

    def _info(self, scene: Scene, speed_reward: float | None = None) -> dict:
        sim = self.sim
        return {
            "seed": self._seed,
            "n_vehicles": len(sim.placement.traffic),
            "decision": self._decision,
            "time": scene.stamp,
            "speed": scene.ego.speed,
            "speed_reward": self._speed_reward(scene.ego.speed) if speed_reward is None else speed_reward,
            "can_change_left": sim.lane_change_possible(1),
            "can_change_right": sim.lane_change_possible(-1),
        }


class FeatureObservation(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Observations as the paper's feature arrays (``scene_features``); the Scene goes to ``info['scene']``.

    Space: ``Dict(vehicles=Sequence(Box(4,), stack=True), lanes=Sequence(Box(4,), stack=True),
    static=Box(3,))``: ``vehicles`` is a float32 array [K, 4] of ``VEHICLE_FEATURES``, ``lanes`` [L, 4]
    of ``LANE_FEATURES``, ``static`` [3] of ``STATIC_FEATURES``.
    """

    def __init__(self, env: gymnasium.Env, feature_config: FeatureConfig = FeatureConfig()) -> None:
        # Gymnasium's wrapper convention: the arguments go into ``env.spec.additional_wrappers``, so
        # ``env.spec.make()`` (and check_env's close check) rebuilds the same wrapped environment
        gymnasium.utils.RecordConstructorArgs.__init__(self, feature_config=feature_config)
        gymnasium.Wrapper.__init__(self, env)
        self.feature_config = feature_config
        row = lambda k: spaces.Box(-np.inf, np.inf, (k,), np.float32)  # noqa: E731
        self.observation_space = spaces.Dict({
            "vehicles": spaces.Sequence(row(len(VEHICLE_FEATURES)), stack=True),
            "lanes": spaces.Sequence(row(len(LANE_FEATURES)), stack=True),
            "static": row(len(STATIC_FEATURES)),
        })

    def _features(self, scene: Scene) -> dict[str, np.ndarray]:
        f = scene_features(scene, self.feature_config)
        return {"vehicles": f.vehicles, "lanes": f.lanes, "static": f.static}

    def reset(self, **kwargs: Any) -> tuple[dict, dict]:
        scene, info = self.env.reset(**kwargs)
        info["scene"] = scene
        return self._features(scene), info

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        scene, reward, terminated, truncated, info = self.env.step(action)
        info["scene"] = scene
        return self._features(scene), reward, terminated, truncated, info

