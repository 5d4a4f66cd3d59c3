"""`scene-decider collect`: dataset round trip, determinism across runs, resume after interruption."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scene_decider.dataset import SHARD_KEYS, DatasetError, load_dataset, read_shard
from sumo_bridge import collect as col
from sumo_bridge.agents import RandomLaneChangeAgent
from sumo_bridge.env import SceneDeciderEnv

pytestmark = pytest.mark.filterwarnings("ignore:a second SumoSimulation takes over libsumo")

SMALL = col.CollectConfig(scenario="highway", base_seed=500, episode_length=6, episodes_per_shard=2)


@pytest.fixture(scope="module", autouse=True)
def _cache(sumo_cache):
    """Generated SUMO networks go to a per-module temporary cache (conftest.sumo_cache)."""


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted collection of 3 shards (36 transitions)."""
    out = tmp_path_factory.mktemp("reference")
    manifest = col.collect(out, 36, SMALL, workers=1, progress=False)
    return out, manifest


def _assert_same_data(a: Path, b: Path) -> None:
    da, db = load_dataset(a), load_dataset(b)
    for key in SHARD_KEYS:
        np.testing.assert_array_equal(getattr(da, key), getattr(db, key), err_msg=key)


def test_round_trip_matches_a_direct_rollout(reference):
    out, manifest = reference
    ds = load_dataset(out)
    assert manifest["complete"] and manifest["totals"]["transitions"] == 36 == ds.num_transitions
    assert ds.num_states == 36 + 6  # one extra state per episode
    assert sorted(set(ds.episode.tolist())) == list(range(6))
    assert manifest["scenario"] == "highway" and manifest["base_seed"] == 500
    assert set(manifest["versions"]) >= {"eclipse-sumo", "libsumo", "numpy", "gymnasium", "python"}
    assert all(30 <= n <= 60 for s in manifest["shards"].values() for n in s["n_vehicles"])
    assert manifest["totals"]["actions"] == np.bincount(ds.action, minlength=3).tolist()

    # episode 4 again, directly: the stored features, actions and rewards are exactly these
    env = SceneDeciderEnv("highway")
    try:
        ep, summary = col.collect_episode(env, RandomLaneChangeAgent(), 4, SMALL.episode_seed(4), 6)
    finally:
        env.close()
    idx = np.flatnonzero(ds.episode == 4)
    states = np.concatenate([ds.state[idx], ds.next_state[idx][-1:]])
    veh, veh_n, lane, lane_n, static = ds.gather_states(states)
    np.testing.assert_array_equal(veh, np.concatenate([f.vehicles for f in ep.states]))
    np.testing.assert_array_equal(veh_n, [len(f.vehicles) for f in ep.states])
    np.testing.assert_array_equal(lane, np.concatenate([f.lanes for f in ep.states]))
    np.testing.assert_array_equal(lane_n, [len(f.lanes) for f in ep.states])
    np.testing.assert_array_equal(static, np.stack([f.static for f in ep.states]))
    np.testing.assert_array_equal(ds.action[idx], ep.actions)
    np.testing.assert_allclose(ds.speed_reward[idx], ep.speed_rewards, rtol=1e-6)
    np.testing.assert_array_equal(ds.executed[idx], ep.executed)
    assert summary["n_vehicles"] in manifest["shards"]["shard-00002.npz"]["n_vehicles"]
    # reward with the trainer's lane-change penalty
    np.testing.assert_allclose(ds.reward(0.1), ds.speed_reward - 0.1 * (ds.action != 0), rtol=1e-6)
    # every executed change was requested, and the speed reward is in [0, 1]
    assert not np.any(ds.executed & (ds.action == 0))
    assert 0.0 <= ds.speed_reward.min() and ds.speed_reward.max() <= 1.0


def test_resume_after_interruption_loses_and_duplicates_nothing(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "ds"
    partial = col.collect(out, 36, SMALL, workers=1, progress=False, max_shards=2)
    assert not partial["complete"] and partial["totals"]["shards"] == 2
    # a crash: shard 1 lost, shard 0 on disk but not in the manifest, a half-written temporary file
    (out / "shard-00001.npz").unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["shards"]["shard-00000.npz"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "shard-00002.npz.tmp.npz").write_bytes(b"half a shard")
    # the loader refuses the crashed directory (the manifest lists a shard that is gone), naming the shard;
    # the half-written temporary file is not what it complains about
    with pytest.raises(DatasetError, match=r"shard-00001\.npz: listed in manifest.json but missing"):
        load_dataset(out)
    mtime0 = (out / "shard-00000.npz").stat().st_mtime_ns
    done = col.collect(out, 36, SMALL, workers=1, progress=False)
    assert done["complete"] and done["totals"]["transitions"] == 36
    assert (out / "shard-00000.npz").stat().st_mtime_ns == mtime0  # kept, not recomputed
    assert not list(out.glob("*.tmp.npz"))
    _assert_same_data(ref, out)
    # asking for more extends the same sequence of episodes
    more = col.collect(out, 48, SMALL, workers=1, progress=False)
    assert more["totals"]["episodes"] == 8 and sorted(set(load_dataset(out).episode.tolist())) == list(range(8))


def test_loader_ignores_a_shard_being_written(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "copy"
    out.mkdir()
    for p in ref.iterdir():
        (out / p.name).write_bytes(p.read_bytes())
    (out / "shard-00003.npz.tmp.npz").write_bytes(b"partial")
    _assert_same_data(ref, out)


def test_resume_refuses_a_different_collection(reference):
    out, _ = reference
    other = col.CollectConfig(scenario="highway", base_seed=501, episode_length=6, episodes_per_shard=2)
    with pytest.raises(DatasetError, match="base_seed"):
        col.collect(out, 36, other, workers=1, progress=False)


def test_cli_errors_are_one_line_with_exit_status_2(reference, capsys):
    out, _ = reference
    base = ["--scenario", "highway", "--transitions", "36", "--out", str(out), "--episode-length", "6",
            "--episodes-per-shard", "2", "--workers", "1", "--no-progress"]
    for extra, reason in ((["--seed", "501"], "belongs to a different collection (base_seed: 500 there, 501 now)"),
                          (["--seed", "500", "--workers", "0"], "must be >= 1")):
        assert col.main(base + extra) == 2
        err = capsys.readouterr().err
        assert err.startswith("scene-decider collect: ") and reason in err and err.count("\n") == 1, err


def test_cli_two_workers_interrupted_and_resumed(reference, tmp_path):
    """The real command with 2 worker processes, stopped by SIGINT mid-run, then rerun."""
    ref, _ = reference
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "scene_decider.cli", "collect", "--scenario", "highway", "--transitions", "240",
           "--out", str(out), "--workers", "2", "--seed", "500", "--episode-length", "6",
           "--episodes-per-shard", "2", "--no-progress"]
    env = dict(os.environ)
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(out.glob("shard-*.npz"))) < 3 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    interrupted = len([p for p in out.glob("shard-*.npz") if not p.name.endswith(".tmp.npz")])
    if proc.returncode == 0:  # finished before the signal arrived: nothing to resume, still a valid check
        assert interrupted == 20
    else:
        assert "resume" in err and interrupted < 20
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ds = load_dataset(out)
    assert ds.num_transitions == 240
    episodes, counts = np.unique(ds.episode, return_counts=True)
    assert episodes.tolist() == list(range(40)) and set(counts.tolist()) == {6}
    # shards are identical to the in-process reference, whichever worker wrote them
    for name in ("shard-00000.npz", "shard-00001.npz", "shard-00002.npz"):
        a, b = read_shard(ref / name), read_shard(out / name)
        for key in SHARD_KEYS:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}:{key}")
    assert "transitions/s" in res.stdout


def test_bad_base_seeds_are_refused_naming_the_option_before_anything_is_written(tmp_path, capsys):
    """--seed -1 failed deep in the workers ("expected non-negative integer", no option named) after the
    manifest was written; --seed 903000 collected training data on the evaluation seeds."""
    out = tmp_path / "data"
    base = ["--scenario", "highway", "--transitions", "120", "--out", str(out), "--episode-length", "6",
            "--episodes-per-shard", "2", "--workers", "1", "--no-progress"]
    for seed, reason in (("-1", "base seed (--seed) must be an integer >= 0, got -1"),
                         ("903000", "meet the evaluation seeds"),
                         ("999990", "meet the evaluation seeds"),  # 20 episodes: 999,990 .. 1,000,009
                         ("699990", "meet the validation seeds")):
        assert col.main(base + ["--seed", seed]) == 2
        err = capsys.readouterr().err
        assert err.startswith("scene-decider collect: ") and reason in err and err.count("\n") == 1, err
        assert "--seed" in err
        assert not out.exists()
    # the API: the same checks (the loop repeats the range check for shards beyond the first estimate)
    with pytest.raises(ValueError, match=r"base seed \(--seed\) must be an integer >= 0"):
        col.CollectConfig(base_seed=-1)
    edge = col.CollectConfig(base_seed=899_990, episodes_per_shard=2)
    edge.check_episode_seeds(10)  # seeds 899,990 .. 899,999
    with pytest.raises(ValueError, match="899,990..900,000"):
        edge.check_episode_seeds(11)
    with pytest.raises(ValueError, match="evaluation seeds"):
        col.collect(out, 10, col.CollectConfig(base_seed=900_000, episode_length=5, episodes_per_shard=1),
                    workers=1, progress=False)
    assert not out.exists()
    # every seed the protocols can produce lies in the reserved blocks
    from scene_decider.evaluation.protocol import MAX_SCENARIOS_PER_COUNT, EvaluationProtocol
    counts = tuple(range(1, 200))  # more vehicles than either scenario holds (at most 143)
    for proto in (EvaluationProtocol("highway", counts, MAX_SCENARIOS_PER_COUNT),
                  EvaluationProtocol.validation("fast_lanes", counts, MAX_SCENARIOS_PER_COUNT)):
        reserved = col.RESERVED_SEEDS["evaluation" if proto.seed_base == 900_000 else "validation"]
        assert all(sc.seed in reserved for sc in proto.scenarios())


def test_every_option_has_a_help_text():
    """--episodes-per-shard had none."""
    for action in col._parser()._actions:
        assert action.help and action.help.strip(), action.option_strings
