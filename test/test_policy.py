"""Saved policies: round trip, Scene -> (action, Q) equals the network on scene_features, load errors."""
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
