"""Clipped double-Q trainer: converges on a tiny MDP, runs are independent, resume is exact, CLI."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from scene_decider.dataset import Episode, load_dataset, write_manifest, write_shard
from scene_decider.features import SceneFeatures
from scene_decider.models import ModelConfig
from scene_decider.training import TrainConfig, Trainer, train, train_many
from scene_decider.training.trainer import CHECKPOINT


def synthetic_dataset(path, episodes=4, length=60, seed=0):
    """Random scenes (vehicles on 3-5 lanes) with random actions and rewards, in the dataset format."""
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(episodes):
        states = []
        for _ in range(length + 1):
            k = int(rng.integers(0, 15))
            veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)]
            veh = veh[np.lexsort((veh[:, 2], veh[:, 0]))].astype(np.float32)
            n_l = int(rng.integers(3, 6))
            lanes = np.c_[np.zeros(n_l), np.ones(n_l), np.ones(n_l), np.arange(n_l) - 1].astype(np.float32)
            states.append(SceneFeatures(veh, lanes, rng.uniform(0, 1, 3).astype(np.float32)))
        eps.append(Episode(e, states, [int(a) for a in rng.integers(0, 3, length)],
                           [float(r) for r in rng.uniform(0, 1, length)], [True] * length, terminated=e == 0))
    path.mkdir(parents=True, exist_ok=True)
    write_shard(path / "shard-00000.npz", eps[: episodes // 2])
    write_shard(path / "shard-00001.npz", eps[episodes // 2:])
    write_manifest(path, {"scenario": "synthetic"})
    return path


# ---- tiny MDP with known optimal Q -----------------------------------------------------------------
N_CHAIN, GAMMA, P_LC = 5, 0.8, 0.1


def chain_features(i):
    """State i of a 5-lane chain: the agent on lane i, one vehicle beside it, the lanes of the road."""
    veh = np.array([[0.5, 0.0, 0.0, 0.45]], np.float32)
    lanes = np.c_[np.zeros(N_CHAIN), np.ones(N_CHAIN), np.ones(N_CHAIN), np.arange(N_CHAIN) - i].astype(np.float32)
    return SceneFeatures(veh, lanes, np.array([i / (N_CHAIN - 1), i < N_CHAIN - 1, i > 0], np.float32))


def chain_step(i, a):
    return min(i + 1, N_CHAIN - 1) if a == 1 else max(i - 1, 0) if a == 2 else i


def chain_optimal_q():
    q = np.zeros((N_CHAIN, 3))
    for _ in range(500):
        v = q.max(1)
        q = np.array([[chain_step(i, a) / (N_CHAIN - 1) - P_LC * (a != 0) + GAMMA * v[chain_step(i, a)]
                       for a in range(3)] for i in range(N_CHAIN)])
    return q


def chain_dataset(path, seed=0):
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(4):
        s = [int(rng.integers(N_CHAIN))]
        acts = [int(a) for a in rng.integers(0, 3, 300)]
        for a in acts:
            s.append(chain_step(s[-1], a))
        eps.append(Episode(e, [chain_features(i) for i in s], acts, [s[t + 1] / (N_CHAIN - 1) for t in range(300)],
                           [s[t + 1] != s[t] for t in range(300)]))
    path.mkdir(parents=True, exist_ok=True)
    write_shard(path / "shard-00000.npz", eps)
    write_manifest(path, {"scenario": "chain"})
    return path


@pytest.mark.parametrize("arch", ["scene_sets", "deepsets"])
def test_tiny_mdp_converges_to_optimal_q(tmp_path, arch):
    ds = load_dataset(chain_dataset(tmp_path / "chain"))
    model = ModelConfig.paper(arch, phi=(32, 32), rho=(32,), head=(64,))
    cfg = TrainConfig(model=model, steps=2500, lr=3e-3, tau=0.02, gamma=GAMMA, lane_change_penalty=P_LC,
                      log_every=500, chunk_steps=128)
    tr = Trainer(ds, cfg)
    tr.train(progress=False)
    from scene_decider.policy import Policy
    pol = Policy(tr.online, model, tr.features, {})
    q = pol.q_values([chain_features(i) for i in range(N_CHAIN)])
    q_star = chain_optimal_q()
    assert np.abs(q - q_star).max() < 0.15 * np.abs(q_star).max(), (q, q_star)
    np.testing.assert_array_equal(q.argmax(1), q_star.argmax(1))


# ---- independence, determinism, resume ------------------------------------------------------------
def _params(trainer_or_dir):
    st = torch.load(trainer_or_dir / CHECKPOINT, weights_only=True)
    return {k: v for k, v in st["online"].items()} | {"t." + k: v for k, v in st["target"].items()}


@pytest.mark.parametrize("arch", ["scene_sets", "gcn"])
def test_side_by_side_equals_alone(tmp_path, arch):
    data = synthetic_dataset(tmp_path / "data")
    cfgs = [TrainConfig(model=ModelConfig.paper(arch), steps=40, seed=s, chunk_steps=16, log_every=10,
                        lr=1e-3, tau=0.01) for s in (0, 1)]
    together = [tmp_path / "par" / f"s{s}" for s in (0, 1)]
    alone = [tmp_path / "seq" / f"s{s}" for s in (0, 1)]
    train_many(data, cfgs, together, workers=2, progress=False)
    for c, o in zip(cfgs, alone):
        train(data, c, o, progress=False)
    for a, b in zip(together, alone):
        pa, pb = _params(a), _params(b)
        for k in pa:
            torch.testing.assert_close(pa[k], pb[k], rtol=1e-6, atol=1e-7)
    # the two seeds really differ (the comparison above is not vacuous)
    assert not torch.equal(_params(together[0])["head.mlp.layers.0.weight"], _params(together[1])["head.mlp.layers.0.weight"])


def test_checkpoint_resume_continues_identically(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("scene_graphs"), steps=50, chunk_steps=16, checkpoint_every=7,
                      log_every=5, lr=1e-3, tau=0.01)
    full = Trainer(ds, cfg, tmp_path / "full")
    full.train(progress=False)
    # interrupted after 23 steps (mid-chunk, off the checkpoint grid), resumed in a new trainer
    first = Trainer(ds, cfg, tmp_path / "part")
    first.train(23, progress=False)
    first.save_checkpoint(tmp_path / "part" / CHECKPOINT)
    second = Trainer(ds, cfg, tmp_path / "part")
    assert second.step == 23
    second.train(progress=False)
    for (k, a), b in zip(full.online.state_dict().items(), second.online.state_dict().values()):
        assert torch.equal(a, b), k
    for a, b in zip(full.target.state_dict().values(), second.target.state_dict().values()):
        assert torch.equal(a, b)
    sa, sb = full.opt.state_dict()["state"], second.opt.state_dict()["state"]
    for i in sa:
        assert torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"])
    # a checkpoint of another config is refused with the file name
    other = dataclasses.replace(cfg, lr=5e-4)
    with pytest.raises(ValueError, match="checkpoint.pt"):
        Trainer(ds, other, tmp_path / "part")


def test_time_limit_stops_with_a_checkpoint(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("deepsets"), steps=1000, chunk_steps=8, log_every=10)
    tr = Trainer(ds, cfg, tmp_path / "run")
    m = tr.train(progress=False, max_seconds=0.0)
    assert m["stopped_by_time_limit"] and m["steps"] == 0 and m["target_steps"] == 1000
    assert (tmp_path / "run" / CHECKPOINT).exists()


def test_training_is_seeded(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("vbin"), steps=30, chunk_steps=8, log_every=10)
    a, b = Trainer(ds, cfg), Trainer(ds, cfg)
    a.train(progress=False), b.train(progress=False)
    for x, y in zip(a.online.parameters(), b.online.parameters()):
        assert torch.equal(x, y)
    c = Trainer(ds, dataclasses.replace(cfg, seed=3))
    assert not torch.equal(next(iter(c.online.parameters())), next(iter(a.online.parameters())))


def test_cli_trains_resumes_and_saves_policy(tmp_path):
    from scene_decider.cli import main
    from scene_decider.policy import load

    data = synthetic_dataset(tmp_path / "data")
    args = ["train", "--dataset", str(data), "--arch", "gcn", "--steps", "20", "--seeds", "0",
            "--out", str(tmp_path / "run"), "--workers", "1", "--log-every", "10", "--no-progress",
            "--vehicle-features", "3", "--edges", "close_agent", "--edge-weights"]
    assert main(args) == 0
    pol = load(tmp_path / "run" / "seed-0" / "policy")
    assert pol.model_config.vehicle_features == 3 and pol.model_config.graph.edges == "close_agent"
    assert pol.model_config.graph.edge_weights
    assert json.loads((tmp_path / "run" / "seed-0" / "metrics.json").read_text())["steps"] == 20
    args[args.index("--steps") + 1] = "30"
    assert main(args) == 0  # continues the finished run from its checkpoint
    assert json.loads((tmp_path / "run" / "seed-0" / "metrics.json").read_text())["steps_this_call"] == 10
    assert main(["train", "--dataset", str(tmp_path / "nothing"), "--arch", "gcn", "--out", str(tmp_path / "x")]) == 2
