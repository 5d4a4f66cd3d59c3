"""SumoSimulation and the Gymnasium environments: scene extraction, features, lane-change safety,
determinism, reward and agents. Hand-placed scenarios make the expected values computable by hand."""
from __future__ import annotations

import math
import re
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest

import sumo_bridge  # noqa: F401  (registers the ids)
from scene_decider.features import scene_features
from scene_decider.scene import Action, SignKind, VehicleClass
from sumo_bridge import agents
from sumo_bridge.driver_types import sample_vehicle
from sumo_bridge.env import EnvConfig, FeatureObservation, SceneDeciderEnv, SceneSpace
from sumo_bridge.scenarios import PlacedVehicle, Placement
from sumo_bridge.sim import LANE_CHANGE_MODE_AGENT, LANE_CHANGE_MODE_SUMO, SimConfig, SumoSimulation

pytestmark = pytest.mark.filterwarnings("ignore:a second SumoSimulation takes over libsumo")


@pytest.fixture(scope="module", autouse=True)
def _cache(sumo_cache):
    """Generated SUMO networks go to a per-module temporary cache (conftest.sumo_cache)."""


def _params(kind: str, length: float, max_speed: float = 10.0):
    """A vehicle of ``kind`` with a fixed length and no driver imperfection (predictable)."""
    return replace(sample_vehicle(np.random.default_rng(0), kind), length=length, max_speed=max_speed, sigma=0.0)


def _placement(ego_lane: int, ego_pos: float, ego_speed: float, traffic) -> Placement:
    ego = PlacedVehicle("ego", sample_vehicle(np.random.default_rng(0), "agent"), ego_lane, ego_pos, ego_speed)
    return Placement(None, 42, ego, tuple(PlacedVehicle(*t) for t in traffic))


@pytest.fixture
def highway_sim():
    sim = SumoSimulation("highway")
    yield sim
    sim.close()


@pytest.fixture
def fast_sim():
    sim = SumoSimulation("fast_lanes")
    yield sim
    sim.close()


def test_import_registers_ids_without_rclpy_or_libsumo():
    code = ("import sys, sumo_bridge, gymnasium; "
            "assert 'rclpy' not in sys.modules and 'libsumo' not in sys.modules; "
            "print(gymnasium.spec('SceneDecider/Highway-v0').entry_point, gymnasium.spec('SceneDecider/FastLanes-v0').kwargs)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "sumo_bridge.env:SceneDeciderEnv" in out and "fast_lanes" in out


# hand-placed Highway scene: the ego on lane 1 at ring position 990 m (centre) at 5 m/s
HAND = [
    ("a", _params("passenger1", 4.0), 2, 40.0, 6.0),  # +50 m across the ring's wrap, left lane
    ("b", _params("truck", 12.0, 3.0), 0, 920.0, 3.0),  # -70 m, right lane
    ("c", _params("passenger2", 4.0), 1, 70.5, 6.0),  # +80.5 m along the ring: out of range
    ("d", _params("passenger1", 4.0), 2, 69.5, 7.0),  # +79.5 m: in range
    ("e", _params("passenger3", 4.0), 1, 909.0, 5.0),  # -81 m: out of range
    ("m", _params("motorcycle", 2.5), 0, 992.0, 4.0),  # +2 m, right lane (alongside)
]


def test_scene_and_features_match_hand_computed_values(highway_sim):
    highway_sim.reset(placement=_placement(1, 990.0, 5.0, HAND), warmup=0.0)
    scene = highway_sim.scene()
    assert scene.stamp == pytest.approx(0.5)  # vehicles are inserted in the first step, not moved yet
    assert scene.ego.s == pytest.approx(990.0) and scene.ego.lane_index == 1 and scene.ego.speed == pytest.approx(5.0)
    assert scene.ego.desired_speed == 10.0 and not scene.ego.lane_change_in_progress
    got = {v.id: v for v in scene.vehicles}
    assert sorted(got) == ["a", "b", "d", "m"]
    expected_ds = {"a": 50.0, "b": -70.0, "d": 79.5, "m": 2.0}
    for vid, ds in expected_ds.items():
        assert got[vid].s - scene.ego.s == pytest.approx(ds, abs=1e-6)
    assert got["b"].vehicle_class == VehicleClass.TRUCK and got["m"].vehicle_class == VehicleClass.MOTORCYCLE
    assert [ln.index for ln in scene.lanes] == [0, 1, 2] and all(ln.passable for ln in scene.lanes)
    assert scene.signs == ()

    f = scene_features(scene)
    # rows (dr, dv, dl, length/10) sorted by dr, computed by hand with d_max 80 m and v_allowed 10 m/s
    hand = np.array([[-70 / 80, (3 - 5) / 10, -1, 1.2],
                     [2 / 80, (4 - 5) / 10, -1, 0.25],
                     [50 / 80, (6 - 5) / 10, 1, 0.4],
                     [79.5 / 80, (7 - 5) / 10, 1, 0.4]], dtype=np.float32)
    np.testing.assert_allclose(f.vehicles, hand, atol=1e-6)
    np.testing.assert_allclose(f.lanes, [[0, 1, 1, -1], [0, 1, 1, 0], [0, 1, 1, 1]], atol=1e-6)
    np.testing.assert_allclose(f.static, [0.5, 1, 1], atol=1e-6)


def test_range_is_measured_along_the_ring_not_euclidean(highway_sim):
    highway_sim.reset(placement=_placement(1, 990.0, 5.0, HAND), warmup=0.0)
    scene = highway_sim.scene(with_xy=True)
    api = highway_sim.api
    ex, ey = api.vehicle.getPosition("ego")
    cx, cy = api.vehicle.getPosition("c")
    assert math.hypot(cx - ex, cy - ey) < 80.0  # inside a Euclidean 80 m radius on the curved ring ...
    assert "c" not in {v.id for v in scene.vehicles}  # ... but 80.5 m away along it
    # centre x/y lie on the lane's circle at the vehicle's ring angle
    a = next(v for v in scene.vehicles if v.id == "a")
    radius = 1000 / (2 * math.pi) - 3.2  # the middle lane lies on the ring's radius, lane 2 inside it
    angle = 2 * math.pi * 40.0 / 1000
    assert a.x == pytest.approx(radius * math.cos(angle), abs=0.6)
    assert a.y == pytest.approx(radius * math.sin(angle), abs=0.6)
    # the odometer keeps growing across the wrap: vehicle.s - ego.s stays the ring distance
    for _ in range(5):
        highway_sim.step(Action.KEEP)
    scene = highway_sim.scene()
    assert scene.ego.s > 1000.0
    for v in scene.vehicles:
        assert abs(v.s - scene.ego.s) <= 80.0


def test_fast_lane_appears_after_its_sign(fast_sim):
    def lanes_signs(ego_pos, lane=2):
        fast_sim.reset(placement=_placement(lane, ego_pos, 0.0, []), warmup=0.0)
        s = fast_sim.scene()
        return {ln.index: ln for ln in s.lanes}, s

    front = 4.5 / 2  # lane distances are measured from the ego's front bumper
    lanes, s = lanes_signs(40.0)  # before the start sign (at 50 m): no fast lane yet
    assert sorted(lanes) == [0, 1, 2]
    assert [(g.kind, g.s - s.ego.s) for g in s.signs] == [(SignKind.LANE_STARTS, pytest.approx(10.0))]
    lanes, s = lanes_signs(60.0)  # past the sign: announced, not passable yet
    assert not lanes[3].passable and lanes[3].distance_to_start == pytest.approx(250 - 60 - front)
    assert lanes[3].distance_to_end is None
    row = scene_features(s).lanes[3]
    np.testing.assert_allclose(row, [(250 - 60 - front) / 1000, 1.0, 0.0, 1.0], atol=1e-6)
    assert scene_features(s).static[1] == 0.0  # no left lane available yet
    lanes, s = lanes_signs(260.0)  # on the section, end not announced yet; end sign 40 m ahead
    assert lanes[3].passable and lanes[3].distance_to_start == 0 and lanes[3].distance_to_end is None
    assert [(g.kind, g.lane_index, g.s - s.ego.s) for g in s.signs] == [(SignKind.LANE_ENDS, 3, pytest.approx(40.0))]
    assert scene_features(s).static[1] == 1.0
    lanes, s = lanes_signs(320.0, lane=3)  # past the end sign, on the fast lane itself
    assert s.ego.lane_index == 3 and lanes[3].distance_to_end == pytest.approx(500 - 320 - front)
    np.testing.assert_allclose(scene_features(s).lanes[3], [0, (500 - 320 - front) / 1000, 1, 0], atol=1e-6)
    lanes, s = lanes_signs(510.0)  # past the section: gone again
    assert sorted(lanes) == [0, 1, 2]
    lanes, s = lanes_signs(560.0)  # the second section's start sign (550 m)
    assert lanes[3].distance_to_start == pytest.approx(750 - 560 - front)


def test_fast_lane_is_a_dead_end(fast_sim):
    merger = ("x", _params("passenger1", 4.0), 3, 400.0, 8.0)  # LC2013 vehicle on the fast lane
    fast_sim.reset(placement=_placement(3, 300.0, 8.0, [merger]), warmup=0.0)
    for _ in range(30):  # 60 s, keep lane (the ego's own lane changes are off)
        fast_sim.step(Action.KEEP)
    api = fast_sim.api
    assert api.vehicle.getLaneID("ego") == "e1_3"  # stuck at the end of the lane ...
    assert fast_sim.ego_speed == pytest.approx(0.0, abs=0.05)
    assert api.vehicle.getLanePosition("ego") <= 250.0  # ... its front at most at the lane end
    assert "x" in api.vehicle.getIDList() and api.vehicle.getLaneIndex("x") < 3  # the other one merged
    assert api.vehicle.getRoadID("x") != "e1"
    result = fast_sim.step(Action.RIGHT)  # the ego merges when asked (free lane)
    assert result.executed and fast_sim.ego_lane_index == 2


def test_unsafe_or_impossible_request_keeps_the_lane(highway_sim):
    alongside = [("n", _params("passenger1", 4.5), 2, 500.0, 5.0)]  # exactly beside the ego on the left
    highway_sim.reset(placement=_placement(1, 500.0, 5.0, alongside), warmup=2.0)
    assert not highway_sim.lane_change_possible(1)
    result = highway_sim.step(Action.LEFT)
    assert result.refused and not result.executed and result.lane_change == 0
    assert highway_sim.ego_lane_index == 1
    # nothing pending afterwards: the lane stays while keeping (no delayed execution of the request)
    for _ in range(3):
        assert highway_sim.step(Action.KEEP).lane_change == 0
    assert highway_sim.ego_lane_index == 1
    # a free change to the right is executed in the same decision and takes the whole 2 s
    highway_sim.reset(placement=_placement(1, 500.0, 5.0, alongside), warmup=2.0)
    assert highway_sim.lane_change_possible(-1)
    assert highway_sim.request_lane_change(Action.RIGHT)
    highway_sim.advance(1)
    assert highway_sim.scene().ego.lane_change_in_progress and highway_sim.scene().ego.lane_change_direction == -1
    highway_sim.advance(3)
    assert highway_sim.ego_lane_index == 0 and not highway_sim.scene().ego.lane_change_in_progress
    # no lane to the right of lane 0: refused
    highway_sim.advance(2)
    result = highway_sim.step(Action.RIGHT)
    assert result.refused and highway_sim.ego_lane_index == 0


def _trajectory(env, seed, steps=25):
    agent = agents.RandomAgent(seed)
    scene, info = env.reset(seed=seed)
    out = [(scene.ego.s, scene.ego.speed, scene.ego.lane_index, tuple((v.id, v.s, v.lane_index, v.speed) for v in scene.vehicles))]
    for _ in range(steps):
        scene, reward, *_ = env.step(agent.act(scene, info))
        out.append((scene.ego.s, scene.ego.speed, scene.ego.lane_index, reward,
                    tuple((v.id, v.s, v.lane_index, v.speed) for v in scene.vehicles)))
    return out


def test_same_seed_gives_identical_trajectory():
    env = gymnasium.make("SceneDecider/FastLanes-v0", n_vehicles=60)
    try:
        a = _trajectory(env, 3)
        other = _trajectory(env, 4)
        b = _trajectory(env, 3)
    finally:
        env.close()
    assert a == b
    assert a != other
    assert any(len(step[-1]) for step in a)


def test_traci_backend_gives_the_same_trajectory():
    libsumo_env = SceneDeciderEnv("highway", n_vehicles=30)
    traci_env = SceneDeciderEnv("highway", n_vehicles=30, sim=SimConfig(backend="traci"))
    try:
        a = _trajectory(libsumo_env, 8, steps=5)
        b = _trajectory(traci_env, 8, steps=5)
    finally:
        libsumo_env.close()
        traci_env.close()
    assert a == b


def test_reward_info_and_options():
    env = SceneDeciderEnv("highway", episode_length=3, lane_change_penalty=0.1)
    try:
        scene, info = env.reset(seed=1, options={"n_vehicles": 35})
        assert scene in env.observation_space and info["n_vehicles"] == 35 and info["seed"] == 1
        rewards = []
        for t in range(3):
            scene, reward, terminated, truncated, info = env.step(Action.LEFT)
            expected = 1 - abs(scene.ego.speed - 10.0) / 10.0
            assert info["speed_reward"] == pytest.approx(expected)
            assert reward == pytest.approx(expected - 0.1)  # charged for the request, executed or not
            assert info["executed"] != info["refused"]
            assert not terminated and truncated == (t == 2)
            rewards.append(reward)
        _, info = env.reset(seed=1, options={"n_vehicles": 35, "penalize": "executed", "episode_length": 1})
        _, reward, _, truncated, info = env.step(Action.LEFT)
        assert truncated and reward == pytest.approx(info["speed_reward"] - 0.1 * info["executed"])
        with pytest.raises(ValueError, match="unknown reset options"):
            env.reset(seed=1, options={"n_vehicle": 3})
        with pytest.raises(ValueError, match="penalize"):
            env.reset(seed=1, options={"penalize": "always"})
        with pytest.raises(ValueError, match="action"):
            env.step(3)
    finally:
        env.close()
    with pytest.raises(TypeError, match="unknown SceneDeciderEnv options"):
        SceneDeciderEnv("highway", lane_change_penality=0.1)
    with pytest.raises(ValueError, match="conflicts"):
        SceneDeciderEnv("highway", config=EnvConfig(scenario="fast_lanes"))
    assert SceneDeciderEnv(config=EnvConfig(scenario="fast_lanes"), episode_length=7).config.episode_length == 7


def test_gymnasium_checker_and_feature_wrapper():
    from gymnasium.utils.env_checker import check_env

    env = SceneDeciderEnv("fast_lanes", n_vehicles=40, episode_length=5)
    try:
        check_env(env, skip_render_check=True)
        raw_obs, _ = env.reset(seed=2)
        raw = scene_features(raw_obs)
        wrapped = FeatureObservation(env)
        obs, info = wrapped.reset(seed=2)
        assert obs in wrapped.observation_space
        f = scene_features(info["scene"])
        for key, value in (("vehicles", raw.vehicles), ("lanes", raw.lanes), ("static", raw.static)):
            # the same seed gives the same arrays as the raw environment's Scene, bit for bit
            assert obs[key].dtype == value.dtype and obs[key].tobytes() == value.tobytes()
            np.testing.assert_array_equal(obs[key], getattr(f, key))
        obs, *_ , info = wrapped.step(0)
        assert obs in wrapped.observation_space and obs["static"].shape == (3,)
    finally:
        env.close()
    space = SceneSpace(seed=0)
    assert all(space.sample() in space for _ in range(20))
    assert "not a scene" not in space


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
@pytest.mark.filterwarnings("ignore:.*A Box observation space m")
def test_gymnasium_checker_passes_on_the_wrapped_registered_env():
    """check_env on FeatureObservation(gym.make(id)): its close check rebuilds the env from ``spec``, which
    needs the wrapper to record its constructor arguments (gymnasium.utils.RecordConstructorArgs)."""
    from gymnasium.utils.env_checker import check_env

    from scene_decider.features import FeatureConfig

    config = FeatureConfig(v_allowed=12.0)
    env = FeatureObservation(gymnasium.make("SceneDecider/FastLanes-v0", n_vehicles=40, episode_length=5),
                             feature_config=config)
    try:
        check_env(env, skip_render_check=True)
        wrapper_spec = env.spec.additional_wrappers[-1]
        assert wrapper_spec.entry_point == "sumo_bridge.env:FeatureObservation"
        assert wrapper_spec.kwargs == {"feature_config": config}
    finally:
        env.close()
    remade = env.spec.make()  # the same stack: registered env, then the wrapper with its config
    try:
        assert isinstance(remade, FeatureObservation) and remade.feature_config == config
        assert remade.unwrapped.config.n_vehicles == 40
    finally:
        remade.close()


@pytest.mark.parametrize("options, message", [
    ({"lane_change_penalty": float("nan")}, "lane_change_penalty must be a finite number >= 0, got nan"),
    ({"lane_change_penalty": float("inf")}, "lane_change_penalty must be a finite number >= 0, got inf"),
    ({"lane_change_penalty": -0.5}, "lane_change_penalty must be a finite number >= 0, got -0.5"),
    ({"desired_speed": float("nan")}, "desired_speed must be a finite number > 0 or None, got nan"),
    ({"desired_speed": float("inf")}, "desired_speed must be a finite number > 0 or None, got inf"),
    ({"desired_speed": float("-inf")}, "desired_speed must be a finite number > 0 or None, got -inf"),
    ({"desired_speed": 0.0}, "desired_speed must be a finite number > 0 or None, got 0.0"),
    ({"n_vehicles": -1}, "n_vehicles must be >= 0 or None, got -1"),
    ({"episode_length": 0}, "episode_length must be >= 1, got 0"),
    ({"penalize": None}, "penalize must be one of ('requested', 'executed'), got None"),
    ({"penalize": np.array(["executed"])}, "penalize must be one of ('requested', 'executed'), got array(["),
    ({"ego_lane_changes": 1}, "ego_lane_changes must be one of ('agent', 'sumo'), got 1"),
])
def test_out_of_range_or_non_finite_options_are_refused(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        SceneDeciderEnv("highway", **options)
    with pytest.raises(ValueError, match=re.escape(message)):
        gymnasium.make("SceneDecider/FastLanes-v0", **options)
    env = SceneDeciderEnv("highway")
    try:  # reset options are checked the same way, before SUMO starts
        with pytest.raises(ValueError, match=re.escape(message)):
            env.reset(seed=1, options=options)
        assert env.sim is None
    finally:
        env.close()


@pytest.mark.parametrize("options, message", [
    ({"n_vehicles": 40.5}, "n_vehicles must be an int or None, got 40.5 (float)"),
    ({"n_vehicles": 40.0}, "n_vehicles must be an int or None, got 40.0 (float)"),
    ({"n_vehicles": "40"}, "n_vehicles must be an int or None, got '40' (str)"),
    ({"n_vehicles": True}, "n_vehicles must be an int or None, got True (bool)"),
    ({"n_vehicles": np.bool_(True)}, "n_vehicles must be an int or None, got np.True_ (bool)"),
    ({"episode_length": "5"}, "episode_length must be an int, got '5' (str)"),
    ({"episode_length": 2.5}, "episode_length must be an int, got 2.5 (float)"),
    ({"episode_length": None}, "episode_length must be an int, got None (NoneType)"),
    ({"lane_change_penalty": "0.1"}, "lane_change_penalty must be a number, got '0.1' (str)"),
    ({"lane_change_penalty": False}, "lane_change_penalty must be a number, got False (bool)"),
    ({"lane_change_penalty": None}, "lane_change_penalty must be a number, got None (NoneType)"),
    ({"desired_speed": "10"}, "desired_speed must be a number or None, got '10' (str)"),
])
def test_options_of_the_wrong_type_are_refused_naming_the_option(options, message):
    with pytest.raises(TypeError, match=re.escape(message)):
        SceneDeciderEnv("highway", **options)
    with pytest.raises(TypeError, match=re.escape(message)):
        gymnasium.make("SceneDecider/Highway-v0", **options)
    env = SceneDeciderEnv("highway")
    try:
        with pytest.raises(TypeError, match=re.escape(message)):
            env.reset(seed=1, options=options)
        assert env.sim is None
    finally:
        env.close()


def test_constructor_arguments_of_the_wrong_type_are_refused():
    with pytest.raises(TypeError, match=re.escape("scenario must be a str, got 3 (int)")):
        SceneDeciderEnv(scenario=3)
    with pytest.raises(TypeError, match=re.escape("sim must be a SimConfig or a dict of its fields, got 'x' (str)")):
        SceneDeciderEnv("highway", sim="x")
    with pytest.raises(TypeError, match=re.escape("config must be an EnvConfig or None, got {} (dict)")):
        SceneDeciderEnv("highway", config={})


def test_valid_options_keep_their_values_numpy_numbers_become_python_ones():
    """Integer-valued options take int and numpy integers (stored as int); the two number options take any
    real number except bool (stored as float). Valid values mean what they meant before."""
    cfg = EnvConfig(n_vehicles=np.int64(40), episode_length=np.int32(150), lane_change_penalty=0,
                    desired_speed=np.float32(10.0))
    assert cfg == EnvConfig(n_vehicles=40, episode_length=150, lane_change_penalty=0.0, desired_speed=10.0)
    assert type(cfg.n_vehicles) is int and type(cfg.episode_length) is int
    assert type(cfg.lane_change_penalty) is float and type(cfg.desired_speed) is float
    assert EnvConfig(n_vehicles=None, desired_speed=None).n_vehicles is None
    default = EnvConfig()
    assert (default.n_vehicles, default.episode_length, default.lane_change_penalty, default.desired_speed) == (
        None, 200, 0.01, None)
    env = SceneDeciderEnv("highway", episode_length=np.int64(3), lane_change_penalty=np.float64(0.25))
    assert env.config.episode_length == 3 and env.config.lane_change_penalty == 0.25


def test_time_is_sumos_clock_first_decision_after_the_insertion_step_and_warmup():
    """Vehicles are inserted (not moved) in SUMO's first 0.5 s step, then the 20 s warm-up runs: the first
    decision is at t = 20.5 s, a default 200-decision episode ends at 420.5 s (docs/environment.md)."""
    env = SceneDeciderEnv("highway", n_vehicles=30, episode_length=2)
    try:
        scene, info = env.reset(seed=1)
        assert info["time"] == scene.stamp == pytest.approx(0.5 + 20.0)
        _, _, _, truncated, info = env.step(0)
        assert info["time"] == pytest.approx(22.5) and not truncated
        _, _, _, truncated, info = env.step(0)
        assert info["time"] == pytest.approx(24.5) and truncated
    finally:
        env.close()


def _episode(env, agent, seed):
    """The test's own episode loop: requested actions, executed flags, ego lanes, mean speed [m/s] (odometer)."""
    agent.reset(seed)
    scene, info = env.reset(seed=seed, options={"ego_lane_changes": agent.ego_lane_changes})
    start_s = scene.ego.s
    actions, executed, lanes = [], [], []
    terminated = truncated = False
    while not (terminated or truncated):
        scene, _, terminated, truncated, info = env.step(agent.act(scene, info))
        actions.append(info["requested"])
        executed.append(info["executed"])
        lanes.append(scene.ego.lane_index)
    mean_speed = (scene.ego.s - start_s) / (len(actions) * env.config.sim.decision_interval)
    return SimpleNamespace(actions=np.array(actions), lane_changes=int(np.count_nonzero(executed)), lanes=lanes,
                           mean_speed=mean_speed)


def test_agents_share_one_interface():
    env = SceneDeciderEnv("highway", n_vehicles=45, episode_length=40)
    try:
        keep = _episode(env, agents.make_agent("keep_lane"), seed=5)
        assert keep.lane_changes == 0 and len(set(keep.lanes)) == 1 and len(keep.actions) == 40
        assert env.sim.api.vehicle.getLaneChangeMode("ego") == LANE_CHANGE_MODE_AGENT
        rule = _episode(env, agents.make_agent("rule_based"), seed=5)
        assert env.sim.api.vehicle.getLaneChangeMode("ego") == LANE_CHANGE_MODE_SUMO
        assert np.all(rule.actions == 0) and 0.0 < rule.mean_speed <= 10.0
        data = _episode(env, agents.make_agent("random_lane_change", seed=1), seed=5)
        assert data.lane_changes > 0
        # the data agent only asks for changes SUMO said were possible
        assert np.count_nonzero(data.actions) - data.lane_changes <= 0.1 * max(1, np.count_nonzero(data.actions))
        rnd = _episode(env, agents.make_agent("random", seed=1), seed=5)
        assert set(np.unique(rnd.actions)) <= {0, 1, 2} and len(rnd.actions) == 40
    finally:
        env.close()
    with pytest.raises(ValueError, match="rule_based"):
        agents.make_agent("greedy")


def test_closed_or_displaced_simulation_refuses_calls():
    a = SumoSimulation("highway")
    a.reset(seed=1, n_vehicles=30)
    b = SumoSimulation("highway")
    with pytest.warns(RuntimeWarning, match="takes over"):
        b.reset(seed=2, n_vehicles=30)
    with pytest.raises(RuntimeError, match="took over"):
        a.scene()
    b.close()
    with pytest.raises(RuntimeError, match="closed"):
        b.step(Action.KEEP)


@pytest.mark.parametrize("field, value", [("step_length", math.nan), ("warmup", math.nan), ("warmup", -1.0),
                                          ("sensor_range", math.nan), ("sensor_range", math.inf),
                                          ("lane_change_duration", math.nan), ("lane_change_duration", 0.0),
                                          ("context_radius", math.nan), ("decision_steps", 0)])
def test_sim_config_refuses_non_finite_and_out_of_range(field, value):
    """NaN passed SimConfig's `<= 0` / `< 0` checks (a NaN sensor_range also got past context_radius)."""
    with pytest.raises(ValueError, match=f"SimConfig.{field} must be"):
        SimConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("decision_steps", 4.0), ("decision_steps", True), ("warmup", "20"),
                                          ("sensor_range", None), ("backend", None)])
def test_sim_config_refuses_wrong_types(field, value):
    with pytest.raises(ValueError, match=f"SimConfig.{field} must be"):
        SimConfig(**{field: value})


def test_sim_config_takes_numpy_numbers_like_the_environment_options():
    assert SimConfig(decision_steps=np.int64(4), warmup=np.float32(20.0)).decision_interval == 2.0
