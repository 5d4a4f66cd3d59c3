"""Saved policies: round trip, Scene -> (action, Q) equals the network on scene_features, load errors."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from scene_decider import policy as policy_mod
from scene_decider.features import FeatureConfig, scene_features
from scene_decider.models import ARCHS, ModelConfig, build_model, prepare_features
from scene_decider.scene import EgoState, Lane, Scene, Vehicle, VehicleClass


def make_scene(seed=0, n=8):
    rng = np.random.default_rng(seed)
    ego = EgoState(s=100.0, lane_index=1, speed=8.0, desired_speed=10.0)
    vehicles = tuple(Vehicle(f"v{i}", VehicleClass.CAR, s=100.0 + rng.uniform(-90, 90), lane_index=int(rng.integers(0, 3)),
                             speed=float(rng.uniform(3, 12)), length=float(rng.uniform(4, 5))) for i in range(n))
    lanes = tuple(Lane(index=i, passable=True) for i in range(3)) + (Lane(index=3, passable=False, distance_to_start=150.0),)
    return Scene(stamp=1.0, ego=ego, vehicles=vehicles, lanes=lanes)


@pytest.mark.parametrize("arch", ARCHS)
def test_round_trip_and_call(tmp_path, arch):
    cfg = ModelConfig.paper(arch)
    torch.manual_seed(1)
    model = build_model(cfg, 2)
    d = policy_mod.save(tmp_path / "p", model, cfg, FeatureConfig(), {"note": "test"})
    pol = policy_mod.load(d)
    assert pol.metadata == {"note": "test"}
    scene = make_scene()
    action, q = pol(scene)
    with torch.no_grad():
        ref = model(prepare_features([scene_features(scene)], cfg)).mean(0)[0].numpy()
    np.testing.assert_array_equal(q, ref)
    assert q.shape == (3,) and action == int(np.argmax(ref))
    # the batched entry point gives the same numbers as single calls
    scenes = [make_scene(s, n=s % 7) for s in range(5)]
    acts, qs = pol.act([scene_features(s) for s in scenes])
    for s, a, qq in zip(scenes, acts, qs):
        a1, q1 = pol(s)
        assert a1 == a
        np.testing.assert_allclose(q1, qq, rtol=1e-5, atol=1e-6)


def test_load_errors(tmp_path):
    cfg = ModelConfig.paper("scene_sets")
    d = policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg)
    with pytest.raises(policy_mod.PolicyError, match="not found"):
        policy_mod.load(tmp_path / "missing")
    # corrupt weights
    (d / "policy.safetensors").write_bytes(b"garbage")
    with pytest.raises(policy_mod.PolicyError, match="policy.safetensors"):
        policy_mod.load(d)
    # mismatched config: weights of scene_sets, config says a wider head
    d2 = policy_mod.save(tmp_path / "q", build_model(cfg, 2), cfg)
    doc = json.loads((d2 / "policy.json").read_text())
    doc["model"]["head"] = [64, 64]
    (d2 / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(policy_mod.PolicyError, match="shape"):
        policy_mod.load(d2)
    doc["model"]["bogus"] = 1
    (d2 / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(policy_mod.PolicyError, match="bogus"):
        policy_mod.load(d2 / "policy.json")
    (d2 / "policy.json").write_text("{not json")
    with pytest.raises(policy_mod.PolicyError, match="policy.json"):
        policy_mod.load(d2)
    (d2 / "policy.json").unlink()
    with pytest.raises(policy_mod.PolicyError, match="policy.json"):
        policy_mod.load(d2)


@pytest.mark.parametrize("arch", ARCHS)
def test_onnx_export_matches_pytorch(tmp_path, arch):
    from scene_decider.export import _example_features, check_onnx, export_onnx

    cfg = ModelConfig.paper(arch)
    torch.manual_seed(2)
    d = policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg)
    pol = policy_mod.load(d)
    path = export_onnx(pol, tmp_path / "p.onnx")
    # other scenes and batch sizes than the export example (dynamic axes), incl. a scene without vehicles
    scenes = [scene_features(make_scene(s, n=s % 9)) for s in range(7)]
    assert check_onnx(pol, path, scenes) < 1e-5
    assert check_onnx(pol, path, scenes[:1]) < 1e-5
    assert check_onnx(pol, path, _example_features(4, seed=9)) < 1e-5


# ------------------------------------------------------------------------------ feature ranges

SHIPPED = ("deepscene_q_fast_lanes", "graph_q_highway")


def sumo_like_scene(seed):
    """A random scene inside the SUMO training range (speeds <= 12 m/s, ends <= 1 km, starts <= 200 m)."""
    from scene_decider.scene import Lane as L

    rng = np.random.default_rng(seed)
    ego = EgoState(s=0.0, lane_index=int(rng.integers(0, 3)), speed=float(rng.uniform(0, 10)), desired_speed=10.0)
    vehicles = tuple(Vehicle(f"v{i}", VehicleClass(int(rng.integers(1, 4))), s=float(rng.uniform(-80, 80)),
                             lane_index=int(rng.integers(0, 4)), speed=float(rng.uniform(0, 12)),
                             length=float(rng.uniform(2, 14.5))) for i in range(int(rng.integers(0, 20))))
    lanes = tuple(L(index=i, passable=True, distance_to_end=float(rng.uniform(0, 1000)) if rng.random() < 0.3 else None)
                  for i in range(3)) + (L(index=3, passable=bool(rng.random() < 0.5),
                                          distance_to_start=float(rng.uniform(0, 200)) * (rng.random() < 0.5),
                                          distance_to_end=float(rng.uniform(0, 250))),)
    return Scene(stamp=0.0, ego=ego, vehicles=vehicles, lanes=lanes)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policies_unchanged_in_range_and_clipped_out_of_range(name):
    from pathlib import Path

    from scene_decider.deployed_policy import probe_scenes

    d = Path(policy_mod.__file__).parent / "policies" / name
    pol = policy_mod.load(d)
    from scene_decider.features import FeatureRanges, sumo_training_ranges

    stored = json.loads((d / "policy.json").read_text()).get("feature_ranges")
    # an older file carries no ranges (derived from its SUMO scenario); a newer one stores its dataset's
    expected = (FeatureRanges.from_dict(stored) if stored is not None
                else sumo_training_ranges(pol.metadata["dataset"], pol.feature_config))
    assert pol.feature_ranges == expected
    scenes = probe_scenes() + [sumo_like_scene(s) for s in range(60)]
    raw = [scene_features(s, pol.feature_config) for s in scenes]
    if stored is not None:  # a dataset's ranges are narrower than SUMO's: bring the probes into them first
        raw = [pol.feature_ranges.clip(f) for f in raw]
    with torch.no_grad():  # the network on the unclipped features: what the policy computed before clipping
        ref = pol.model(prepare_features(raw, pol.model_config, pol.feature_config)).mean(0).numpy()
    np.testing.assert_array_equal(pol.q_values(raw), ref)
    for s, f in zip(scenes[:5], raw[:5]):  # one scene at a time (batching changes float rounding)
        with torch.no_grad():
            one = pol.model(prepare_features([f], pol.model_config, pol.feature_config)).mean(0)[0].numpy()
        np.testing.assert_array_equal(pol(s)[1], one)
    # a lane ending 9 km ahead decides like one ending 1 km ahead (the training horizon)
    from dataclasses import replace
    base = scenes[1]
    lanes_far = tuple(replace(ln, distance_to_end=9000.0) if ln.index == base.ego.lane_index else ln for ln in base.lanes)
    lanes_1k = tuple(replace(ln, distance_to_end=1000.0) if ln.index == base.ego.lane_index else ln for ln in base.lanes)
    a9, q9 = pol(replace(base, lanes=lanes_far))
    # what the decider reports on /diagnostics: only the features the network reads (Graph-Q reads no lanes)
    assert ("lane d_end" in pol.last_outside) == pol.model_config.uses_lanes
    a1, q1 = pol(replace(base, lanes=lanes_1k))
    np.testing.assert_array_equal(q9, q1)
    assert a9 == a1
    truck = dataclasses.replace(base, vehicles=base.vehicles[:1] + (dataclasses.replace(base.vehicles[0], id="truck", length=30.0),))
    pol(truck)  # (unique ids: a scene with two vehicles of one id is refused, like the decider refuses it)
    assert ("vehicle length" in pol.last_outside) == (pol.model_config.vehicle_features == 4)
    everything = pol.feature_ranges.outside(scene_features(truck, pol.feature_config))
    assert "vehicle length" in everything and set(pol.last_outside) <= set(everything)
    # a vehicle five lanes away: its lane offset is beyond the training data's, and read unclipped
    far = dataclasses.replace(base, vehicles=base.vehicles[:1] + (dataclasses.replace(
        base.vehicles[0], id="far", lane_index=base.ego.lane_index + 5),))
    pol(far)
    assert pol.last_outside.get("vehicle dl (not clipped)") == 1


def test_feature_ranges_recorded_derived_or_refused(tmp_path):
    from scene_decider.features import FeatureRanges, sumo_training_ranges

    cfg = ModelConfig.paper("scene_sets")
    model = build_model(cfg, 2)
    ranges = FeatureRanges.of_arrays(np.array([[-0.5, -0.2, 0.0, 0.4]]), np.array([[0.0, 0.3, 1.0, 0.0]]),
                                     np.array([[0.5, 1.0, 0.0]]), source="a recorded dataset")
    d = policy_mod.save(tmp_path / "rec", model, cfg, metadata={"dataset": "recorded"}, feature_ranges=ranges)
    pol = policy_mod.load(d)
    assert pol.feature_ranges == ranges
    s = make_scene()
    assert pol.features(s).lanes[:, 1].max() == pytest.approx(0.3)  # d_end of unknown ends (1 km) clipped to 0.3
    # no ranges given: save records the SUMO ranges of the named (or the widest) scenario, and says so
    d2 = policy_mod.save(tmp_path / "hw", model, cfg, metadata={"dataset": "highway"})
    assert policy_mod.load(d2).feature_ranges == sumo_training_ranges("highway")
    assert "derived" in json.loads((d2 / "policy.json").read_text())["feature_ranges"]["source"]
    # an old file without ranges: derived from a SUMO dataset name, refused otherwise
    for meta, ok in (({"dataset": "fast_lanes"}, True), ({"dataset": "recorded"}, False), ({}, False)):
        doc = json.loads((d / "policy.json").read_text())
        doc.pop("feature_ranges", None)
        doc["metadata"] = meta
        (d / "policy.json").write_text(json.dumps(doc))
        if ok:
            assert policy_mod.load(d).feature_ranges == sumo_training_ranges("fast_lanes")
        else:
            with pytest.raises(policy_mod.PolicyError, match="training range of the features is unknown"):
                policy_mod.load(d)
    doc["feature_ranges"] = {"vehicle": {}}
    (d / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(policy_mod.PolicyError, match="invalid feature_ranges"):
        policy_mod.load(d)
    # the decider's configure check refuses it with the same message
    from scene_decider.deployed_policy import load_checked_policy
    del doc["feature_ranges"]
    (d / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="training range"):
        load_checked_policy(d)


def test_ranges_markdown_lists_every_feature(tmp_path):
    from pathlib import Path

    # a policy saved without ranges gets the derived SUMO ones of its scenario
    cfg = ModelConfig.paper("scene_sets")
    derived = policy_mod.load(policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg,
                                              metadata={"dataset": "fast_lanes"}))
    md = policy_mod.ranges_markdown(derived)
    assert "| lane | d_end | 0 | 1 |" in md and "| vehicle | dv | -1 | 1.2 |" in md and "derived" in md
    # a shipped policy lists the ranges it stores, every feature of every group
    pol = policy_mod.load(Path(policy_mod.__file__).parent / "policies" / SHIPPED[0])
    md = policy_mod.ranges_markdown(pol)
    for group, names in pol.feature_ranges.to_dict().items():
        if group != "source":
            assert all(f"| {group} | {name} |" in md for name in names)


def test_load_leaves_the_callers_torch_rng_alone():
    import torch

    from scene_decider import policy
    from scene_decider.deployed_policy import shipped_policy

    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    policy.load(shipped_policy())
    assert torch.equal(torch.rand(3), expected)


# ------------------------------------------------------------------------------ what load refuses


def shipped_copy(tmp_path, name="graph_q_highway"):
    import shutil
    from pathlib import Path

    d = tmp_path / name
    shutil.copytree(Path(policy_mod.__file__).parent / "policies" / name, d)
    return d


def edit_config(d, change):
    doc = json.loads((d / "policy.json").read_text())
    change(doc)
    (d / "policy.json").write_text(json.dumps(doc))  # json writes NaN bare, as a hand-edited file may hold it


def set_path(keys, value):
    def change(doc):
        node = doc
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return change


BAD_CONFIGS = [  # (keys, value, what the message names); each loaded before (some then failed at decision time)
    (("features", "d_max"), -80.0, "d_max"),  # blind to every vehicle
    (("features", "v_allowed"), 0.0, "v_allowed"),  # ZeroDivisionError on the first vehicle
    (("features", "d_max"), "80", "d_max"),  # TypeError on the first vehicle
    (("features", "d_max"), float("nan"), "d_max"),  # NaN Q-values
    (("features", "length_scale"), True, "length_scale"),
    (("features", "unknown_distance_km"), float("inf"), "unknown_distance_km"),
    (("model", "graph", "min_distance"), float("nan"), "min_distance"),
    (("model", "graph", "ego_length"), -4.5, "ego_length"),
    (("model", "graph"), "x", "graph"),  # AttributeError
    (("model", "phi"), [20.5, 80], "phi"),  # TypeError in the model's constructor
    (("model", "phi"), "20,80", "phi"),
    (("model", "shared_last"), "yes", "shared_last"),
    (("model", "vehicle_features"), 3.0, "vehicle_features"),
    (("num_nets",), -1, "num_nets"),  # RuntimeError: negative dimension
    (("num_nets",), 0, "num_nets"),
    (("num_nets",), "2", "num_nets"),  # was coerced by int()
    (("num_nets",), 2.9, "num_nets"),  # was truncated to 2
    (("num_nets",), True, "num_nets"),
    (("version",), True, "version"),  # True == 1
    (("version",), 1.0, "version"),
    (("q_reduction",), "min", "q_reduction"),  # written by save, never read
    (("metadata",), ["a"], "metadata"),
    (("bogus",), 1, "bogus"),  # unknown top-level key
    (("feature_ranges", "vehicle", "bogus"), [0.0, 1.0], "bogus"),
    (("feature_ranges", "bogus"), {}, "bogus"),
    (("feature_ranges", "vehicle", "dr"), [-1.0, 1.0, 2.0], "dr"),
    (("feature_ranges", "vehicle", "dr"), [False, True], "dr"),
    (("feature_ranges", "vehicle", "dr"), ["-1", "1"], "dr"),
    (("feature_ranges", "source"), 5, "source"),
]


@pytest.mark.parametrize("keys,value,field", BAD_CONFIGS, ids=[f"{'.'.join(k)}={v!r}" for k, v, _ in BAD_CONFIGS])
def test_bad_config_values_are_refused_at_load_naming_file_and_field(tmp_path, keys, value, field):
    d = shipped_copy(tmp_path)
    edit_config(d, set_path(keys, value))
    with pytest.raises(policy_mod.PolicyError) as err:
        policy_mod.load(d)
    assert str(d / "policy.json") in str(err.value) and field in str(err.value)


def test_unreadable_or_misplaced_files_are_policy_errors(tmp_path, monkeypatch):
    from pathlib import Path

    d = shipped_copy(tmp_path)
    # the policy path is a file: NotADirectoryError before
    with pytest.raises(policy_mod.PolicyError, match="MODEL_CARD.md"):
        policy_mod.load(d / "MODEL_CARD.md")
    # policy.safetensors is a directory
    w = shipped_copy(tmp_path / "w")
    (w / "policy.safetensors").unlink()
    (w / "policy.safetensors").mkdir()
    with pytest.raises(policy_mod.PolicyError, match="policy.safetensors"):
        policy_mod.load(w)
    # policy.json is a directory: IsADirectoryError before
    (d / "policy.json").unlink()
    (d / "policy.json").mkdir()
    with pytest.raises(policy_mod.PolicyError, match="policy.json.*Is a directory"):
        policy_mod.load(d)
    # no permission (the tests may run as root, who reads anything: refuse the read itself)
    e = shipped_copy(tmp_path / "e")
    real_read_text = Path.read_text

    def denied(self, *args, **kwargs):
        if self.name == "policy.json":
            raise PermissionError(13, "Permission denied", str(self))
        return real_read_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "read_text", denied)
    with pytest.raises(policy_mod.PolicyError, match="policy.json.*Permission denied"):
        policy_mod.load(e)


@pytest.mark.parametrize("keys,value", [(("model", "phi"), [20, 1000000]), (("num_nets",), 10000000),
                                        (("model", "head"), [100, 5000000])])
def test_huge_dimensions_are_compared_with_the_header_before_any_model_is_built(tmp_path, monkeypatch, keys, value):
    """A config asking for GBs of parameters is refused by the safetensors header's shapes, allocating nothing."""
    import scene_decider.models as models

    real_build = models.build_model

    def build_model(config, n=2):
        widths = config.phi + config.rho + config.gcn + config.head
        if torch.get_default_device().type != "meta" and (n > 100 or max(widths) > 10000):
            pytest.fail(f"a model with {n} nets and widths {widths} was built with storage")
        return real_build(config, n)

    monkeypatch.setattr(models, "build_model", build_model)
    d = shipped_copy(tmp_path)
    edit_config(d, set_path(keys, value))
    with pytest.raises(policy_mod.PolicyError, match=r"policy.safetensors: tensor \S+ has shape"):
        policy_mod.load(d)


def test_a_policy_that_cannot_answer_a_scene_with_traffic_is_refused_at_load(tmp_path):
    """Finite weights that overflow on vehicles: fine on the empty probe scene, NaN/inf with traffic."""
    from safetensors.torch import save_file

    from scene_decider.deployed_policy import load_checked_policy, probe_scene, probe_scenes

    cfg = ModelConfig.paper("scene_sets")
    torch.manual_seed(3)
    model = build_model(cfg, 2)
    d = policy_mod.save(tmp_path / "p", model, cfg, metadata={"dataset": "fast_lanes"})
    state = {k: v.contiguous().clone() for k, v in model.state_dict().items()}
    state["enc.veh_body.layers.0.weight"] = torch.full_like(state["enc.veh_body.layers.0.weight"], 3e38)
    save_file(state, str(d / "policy.safetensors"))
    model.load_state_dict(state)
    with torch.no_grad():  # the old probe passes, a scene with vehicles does not
        assert np.isfinite(model(prepare_features([scene_features(probe_scene())], cfg)).numpy()).all()
        assert not np.isfinite(model(prepare_features([scene_features(probe_scenes()[1])], cfg)).numpy()).all()
    with pytest.raises(policy_mod.PolicyError, match=r"policy.json with policy.safetensors: probe scene 1 \(5 vehicles"):
        policy_mod.load(d)
    with pytest.raises(ValueError, match="probe scene 1"):
        load_checked_policy(d)


def test_shipped_and_saved_files_pass_the_strict_checks(tmp_path):
    """What save writes and every policy file in the repository (shipped, docs/results) still loads."""
    from pathlib import Path

    repo = Path(policy_mod.__file__).resolve().parents[1]
    files = sorted(repo.glob("scene_decider/policies/*/policy.json")) + sorted(repo.glob("docs/results/policies/*/policy.json"))
    assert len(files) >= 2
    for f in files:
        doc = json.loads(f.read_text())
        assert set(doc) <= policy_mod.CONFIG_KEYS and doc.get("q_reduction", "mean") == "mean"
        if (f.parent / "policy.safetensors").is_file():
            pol = policy_mod.load(f.parent)
            assert pol.feature_config == FeatureConfig(**doc["features"])
    cfg = ModelConfig.paper("gcn")
    d = policy_mod.save(tmp_path / "p", build_model(cfg, 3), cfg, FeatureConfig(d_max=60, v_allowed=12.5))
    assert set(json.loads((d / "policy.json").read_text())) == policy_mod.CONFIG_KEYS
    pol = policy_mod.load(d)
    assert pol.feature_config == FeatureConfig(d_max=60.0, v_allowed=12.5) and pol.last_outside == {}


def test_fixed_lane_slots_report_the_lanes_they_cannot_see(tmp_path):
    """Deep Sets with fixed lane slots (all_lanes: -3..3, closest_lanes: -1..1) cannot see a lane further
    away: the policy says so (what the decider puts on /diagnostics), and such a lane does not change it."""
    base = make_scene()
    six = dataclasses.replace(base, ego=dataclasses.replace(base.ego, lane_index=0),
                              lanes=tuple(Lane(index=i, passable=True) for i in range(6)))
    cut = dataclasses.replace(six, lanes=six.lanes[:4])
    for fields, unseen in (({"all_lanes": True}, 2), ({"closest_lanes": True}, 4), ({}, None)):
        cfg = ModelConfig.paper("deepsets", **fields)
        pol = policy_mod.load(policy_mod.save(tmp_path / str(sorted(fields)), build_model(cfg, 2), cfg,
                                              metadata={"dataset": "fast_lanes"}))
        _, q6 = pol(six)
        assert pol.last_outside.get("lane (no fixed slot: not seen)") == unseen
        _, q4 = pol(cut)
        if fields.get("all_lanes"):
            np.testing.assert_array_equal(q6, q4)  # lanes 4 and 5 to the left are not read
        assert "lane (no fixed slot: not seen)" not in pol.last_outside or fields.get("closest_lanes")


@pytest.mark.parametrize("name", SHIPPED)
def test_invalid_inputs_are_refused_naming_the_field(name):
    """The review's cases (finding 3): NaN/inf scenes gave NaN Q-values and KEEP or a real lane change,
    desired speed 0 a ZeroDivisionError, None an AttributeError, act([scene]) a broadcasting error."""
    from pathlib import Path

    from scene_decider.scene import SceneValidationError

    pol = policy_mod.load(Path(policy_mod.__file__).parent / "policies" / name)
    scene = sumo_like_scene(3)
    assert scene.vehicles
    v0 = scene.vehicles[0]
    nan, inf = float("nan"), float("inf")
    bad = {"ego.speed": dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, speed=nan)),
           "ego.s": dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, s=nan)),
           "ego.desired_speed": dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, desired_speed=0.0)),
           r"vehicles\[0\].speed": dataclasses.replace(scene, vehicles=(dataclasses.replace(v0, speed=nan),)
                                                       + scene.vehicles[1:]),
           r"vehicles\[0\].s ": dataclasses.replace(scene, vehicles=(dataclasses.replace(v0, s=inf),)
                                                    + scene.vehicles[1:])}
    for field, sc in bad.items():
        for call in (pol, pol.read, pol.features):
            with pytest.raises(SceneValidationError, match=field):
                call(sc)
    for not_a_scene in (None, scene_features(scene), "scene"):
        with pytest.raises(TypeError, match="Scene"):
            pol(not_a_scene)
    with pytest.raises(TypeError, match=r"features\[0\] must be a SceneFeatures, got Scene"):
        pol.act([scene])
    with pytest.raises(TypeError, match="list of SceneFeatures"):
        pol.q_values(scene_features(scene))
    f = scene_features(scene)
    with pytest.raises(ValueError, match=r"features\[1\].vehicles holds NaN"):
        pol.q_values([f, f._replace(vehicles=np.full((2, 4), np.nan, np.float32))])
    with pytest.raises(ValueError, match=r"features\[0\].static must be a float array \[3\]"):
        pol.q_values([f._replace(static=np.zeros(2, np.float32))])
    # a valid scene: the same answer with and without the check (validated=True: the decider's call)
    a, q = pol(scene)
    a2, q2 = pol(scene, validated=True)
    assert a == a2 and np.array_equal(q, q2)
    np.testing.assert_array_equal(pol.q_values([pol.features(scene)])[0], q)
    # more objects than the nodes' max_objects default (1000) is not an invalid scene for the policy
    many = dataclasses.replace(scene, vehicles=tuple(dataclasses.replace(v0, id=f"m{i}", s=v0.s + 500.0 + i * 0.01)
                                                     for i in range(1001)) + scene.vehicles)
    assert pol(many)[0] == a  # vehicles 500 m away are beyond d_max: the same scene for the network


@pytest.mark.parametrize("path", [5, None, 2.5, ["a"]])
def test_load_of_a_non_path_is_a_policy_error(path):
    with pytest.raises(policy_mod.PolicyError, match="policy path must be a str or os.PathLike"):
        policy_mod.load(path)


def test_onnx_runtime_backend_checks_scenes_like_the_policy(tmp_path):
    from scene_decider.deployed_policy import OnnxRuntimePolicy
    from scene_decider.scene import SceneValidationError

    cfg = ModelConfig.paper("scene_sets")
    torch.manual_seed(3)
    pol = policy_mod.load(policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg))
    ort_pol = OnnxRuntimePolicy(pol)
    scene = make_scene(4)
    bad = dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, speed=float("nan")))
    with pytest.raises(SceneValidationError, match="ego.speed"):
        ort_pol(bad)
    a, q = ort_pol(scene)
    a2, q2 = ort_pol(scene, validated=True)  # the decider's call: it validated the scene itself
    assert a == a2 and np.array_equal(q, q2)


@pytest.mark.parametrize("arch", ["gcn", "scene_sets"])
def test_onnx_feeds_are_the_sessions_inputs_by_name(tmp_path, arch, capsys):
    """export-onnx's help said "build the inputs with onnx_inputs": 8 tensors in INPUT_NAMES order, while a
    graph takes 4-5 named inputs; zipping them with the session's names fed the wrong tensors."""
    import onnxruntime as ort

    from scene_decider.export import INPUT_NAMES, export_onnx, main, onnx_feeds

    cfg = ModelConfig.paper(arch)
    torch.manual_seed(4)
    pol = policy_mod.load(policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg))
    sess = ort.InferenceSession(str(export_onnx(pol, tmp_path / "p.onnx")), providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    assert len(names) < len(INPUT_NAMES)
    feats = [pol.features(make_scene(s, n=3 + s)) for s in range(4)]
    for source in (sess, names):
        feeds = onnx_feeds(pol, feats, source)
        assert list(feeds) == names
        np.testing.assert_allclose(sess.run(None, feeds)[0], pol.q_values(feats), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="not inputs of an exported policy"):
        onnx_feeds(pol, feats, ["bogus"])
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "onnx_feeds(policy" in " ".join(capsys.readouterr().out.split())


def test_a_failed_policy_write_is_one_error_naming_the_directory(tmp_path, monkeypatch):
    """A full disk while the weights are written: an OSError naming the policy directory and the reason, no
    temporary file left (safetensors' save_file raised its own SafetensorError traceback, naming no file)."""
    import errno
    from pathlib import Path

    cfg = ModelConfig.paper("scene_sets")
    real = Path.write_bytes

    def full_disk(self, data):
        if self.name.startswith(policy_mod.WEIGHTS_FILE):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", full_disk)
    with pytest.raises(OSError) as err:
        policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg)
    assert err.value.errno == errno.ENOSPC
    assert str(tmp_path / "p") in str(err.value) and "No space left on device" in str(err.value)
    assert not list((tmp_path / "p").glob("*.tmp")) and not (tmp_path / "p" / policy_mod.WEIGHTS_FILE).exists()
    monkeypatch.setattr(Path, "write_bytes", real)
    d = policy_mod.save(tmp_path / "p", build_model(cfg, 2), cfg)  # and the same directory works afterwards
    assert policy_mod.load(d) is not None
