"""The offline dataset format: round trip, vectorized gathering, and clear errors for bad files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scene_decider.dataset import (DatasetError, Episode, load_dataset, read_shard, write_manifest,
                                   write_shard)
from scene_decider.features import SceneFeatures


def _features(rng, k):
    return SceneFeatures(rng.random((k, 4), dtype=np.float32), rng.random((3, 4), dtype=np.float32),
                         rng.random(3, dtype=np.float32))


def _episodes(seed=0, n=3, t=4):
    rng = np.random.default_rng(seed)
    return [Episode(i, [_features(rng, int(rng.integers(0, 6))) for _ in range(t + 1)],
                    [int(a) for a in rng.integers(0, 3, t)], [float(r) for r in rng.random(t)],
                    [bool(b) for b in rng.integers(0, 2, t)], terminated=(i == 1)) for i in range(n)]


@pytest.fixture
def dataset_dir(tmp_path):
    eps = _episodes()
    write_shard(tmp_path / "shard-00000.npz", eps[:2])
    write_shard(tmp_path / "shard-00001.npz", eps[2:])
    write_manifest(tmp_path, {"scenario": "test"})
    return tmp_path, eps


def test_round_trip_and_gather_match_the_episodes(dataset_dir):
    path, eps = dataset_dir
    ds = load_dataset(path)
    states = [f for ep in eps for f in ep.states]
    assert ds.num_states == len(states) and ds.num_transitions == sum(len(ep.actions) for ep in eps)
    assert ds.manifest == {"scenario": "test"}
    np.testing.assert_array_equal(ds.action, np.concatenate([ep.actions for ep in eps]))
    np.testing.assert_array_equal(ds.next_state - ds.state, 1)
    assert ds.terminal.sum() == 1 and ds.terminal[2 * len(eps[0].actions) - 1]
    idx = np.array([len(states) - 1, 0, 7, 7])
    veh, veh_n, lane, lane_n, static = ds.gather_states(idx)
    np.testing.assert_array_equal(veh, np.concatenate([states[i].vehicles for i in idx]).reshape(-1, 4))
    np.testing.assert_array_equal(veh_n, [len(states[i].vehicles) for i in idx])
    np.testing.assert_array_equal(lane, np.concatenate([states[i].lanes for i in idx]))
    np.testing.assert_array_equal(static, np.stack([states[i].static for i in idx]))
    np.testing.assert_allclose(ds.reward(0.1), ds.speed_reward - 0.1 * (ds.action != 0), rtol=1e-6)


def test_episode_with_inconsistent_lengths_is_rejected():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="len\\(states\\)"):
        Episode(0, [_features(rng, 1)], [0], [0.5], [False])


def test_missing_manifest_names_the_file(tmp_path):
    write_shard(tmp_path / "shard-00000.npz", _episodes(n=1))
    with pytest.raises(DatasetError, match="manifest.json"):
        load_dataset(tmp_path)


def test_invalid_manifest_and_no_shards_are_reported(tmp_path):
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="invalid JSON"):
        load_dataset(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({}))
    with pytest.raises(DatasetError, match="no shard"):
        load_dataset(tmp_path)


def test_corrupt_or_inconsistent_shards_name_the_file(dataset_dir):
    path, _ = dataset_dir
    bad = path / "shard-00001.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(DatasetError, match="shard-00001.npz: cannot read"):
        load_dataset(path)
    arrays = dict(np.load(path / "shard-00000.npz"))
    arrays["veh_ptr"] = arrays["veh_ptr"][:-1]
    np.savez(bad, **arrays)
    with pytest.raises(DatasetError, match="shard-00001.npz: offsets"):
        read_shard(bad)
    arrays = dict(np.load(path / "shard-00000.npz"))
    del arrays["action"]
    np.savez(bad, **arrays)
    with pytest.raises(DatasetError, match="missing array"):
        read_shard(bad)
    arrays = dict(np.load(path / "shard-00000.npz"))
    arrays["next_state"] = arrays["next_state"] + 1000
    np.savez(bad, **arrays)
    with pytest.raises(DatasetError, match="out of range"):
        read_shard(bad)


def test_shards_are_read_without_pickle(tmp_path):
    np.savez(tmp_path / "shard-00000.npz", **{k: np.array([object()], dtype=object) for k in ("veh",)})
    with pytest.raises(DatasetError, match="cannot read shard.*pickle"):
        read_shard(tmp_path / "shard-00000.npz")


def _mutated(arrays, key, fn):
    out = dict(arrays)
    out[key] = fn(out[key].copy())
    return out


def _set(i, value):
    def fn(a):
        a = a.astype(np.result_type(a, np.asarray(value)))
        a.flat[i] = value
        return a
    return fn


@pytest.mark.parametrize("key, fn, message", [
    ("action", _set(1, 7), "action out of range"),                     # IndexError traceback in training
    ("action", _set(1, -1), "action out of range"),
    ("action", lambda a: a.astype(np.float32) + 0.5, "action has dtype float32"),  # silently truncated
    ("next_state", _set(1, -1), "state index out of range"),           # silently wrapped to the last state
    ("state", _set(1, 10**6), "state index out of range"),             # IndexError traceback
    ("speed_reward", _set(0, np.nan), "speed_reward holds 1 non-finite"),  # silently NaN losses
    ("veh", _set(0, np.inf), "veh holds 1 non-finite"),
    ("veh", lambda a: a[:, :3], "veh has shape"),                      # a reshape error naming no file
    ("static", lambda a: np.float32(3), "static has shape ()"),        # TypeError traceback
    ("episode", lambda a: a.reshape(-1, 1), "episode has shape"),      # silently accepted
    ("veh_ptr", _set(1, -1), "veh_ptr decreases"),                    # silently wrong rows per state
    ("executed", lambda a: a.astype(np.int64) * 5, "executed holds values other than 0 and 1"),
])
def test_shards_with_bad_values_or_shapes_name_the_file_and_the_array(dataset_dir, key, fn, message):
    path, _ = dataset_dir
    shard = path / "shard-00000.npz"
    arrays = dict(np.load(shard))
    bad = _mutated(arrays, key, fn)
    if key == "veh_ptr":  # offsets 0, last row, ...: the second state's rows run backwards
        bad["veh_ptr"][1] = arrays["veh_ptr"][-1]
        assert arrays["veh_ptr"][2] < arrays["veh_ptr"][-1]
    np.savez(shard, **bad)
    with pytest.raises(DatasetError, match="shard-00000.npz: .*" + message.replace("(", r"\(").replace(")", r"\)")):
        load_dataset(path)


def test_a_single_npy_array_is_not_a_shard(dataset_dir):
    path, _ = dataset_dir
    with open(path / "shard-00000.npz", "wb") as fh:
        np.save(fh, np.zeros(3))
    with pytest.raises(DatasetError, match="shard-00000.npz: cannot read shard: not an .npz archive"):
        load_dataset(path)


@pytest.mark.parametrize("manifest, message", [
    ("[1, 2]", "expected a JSON object, got list"),                                   # was loaded as a dataset
    (json.dumps({"shards": ["shard-00000.npz"]}), "'shards' must be an object"),     # AttributeError traceback
    (json.dumps({"shards": {"shard-00000.npz": {"transitions": "many"}}}),
     "shards.shard-00000.npz.transitions must be a number"),                          # int() error naming no file
    (b"\xff\xfe\x00", "not a text file"),                                           # UnicodeDecodeError, no file
])
def test_broken_manifests_name_the_file(dataset_dir, manifest, message):
    path, _ = dataset_dir
    (path / "shard-00001.npz").unlink()
    m = path / "manifest.json"
    m.write_bytes(manifest if isinstance(manifest, bytes) else manifest.encode())
    with pytest.raises(DatasetError, match="manifest.json: " + message.replace("(", r"\(")):
        load_dataset(path)


def test_a_file_or_a_manifest_directory_is_not_a_dataset(dataset_dir):
    path, _ = dataset_dir
    with pytest.raises(DatasetError, match="shard-00000.npz: not a directory"):
        load_dataset(path / "shard-00000.npz")  # NotADirectoryError traceback
    (path / "manifest.json").unlink()
    (path / "manifest.json").mkdir()
    with pytest.raises(DatasetError, match="manifest.json: cannot read"):
        load_dataset(path)  # IsADirectoryError traceback
