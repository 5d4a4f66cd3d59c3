"""Clipped double-Q trainer: converges on a tiny MDP, runs are independent, resume is exact, CLI."""
import dataclasses
import json
import os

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
    # one written before a config field existed (ModelConfig.all_lanes) resumes: the field takes its default
    path = tmp_path / "part" / CHECKPOINT
    st = torch.load(path, weights_only=True)
    saved = json.loads(st["config"])
    del saved["model"]["all_lanes"]
    st["config"] = json.dumps(saved)
    del st["digest"], st["dataset"], st["group"]  # entries added later than all_lanes
    torch.save(st, path)
    assert Trainer(ds, cfg, tmp_path / "part").step == 50
    saved["model"]["all_lanes"] = True  # a real difference is still refused
    st["config"] = json.dumps(saved)
    torch.save(st, path)
    with pytest.raises(ValueError, match="different config"):
        Trainer(ds, cfg, tmp_path / "part")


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
    from scene_decider.machine import machine_description
    m = machine_description()  # the report showed "training machine ?" for these policies
    assert pol.metadata["machine"] == f"{m['cpu']}, {m['cores']} cores"
    assert pol.model_config.vehicle_features == 3 and pol.model_config.graph.edges == "close_agent"
    assert pol.model_config.graph.edge_weights
    assert json.loads((tmp_path / "run" / "seed-0" / "metrics.json").read_text())["steps"] == 20
    args[args.index("--steps") + 1] = "30"
    assert main(args) == 0  # continues the finished run from its checkpoint
    assert json.loads((tmp_path / "run" / "seed-0" / "metrics.json").read_text())["steps_this_call"] == 10
    assert main(["train", "--dataset", str(tmp_path / "nothing"), "--arch", "gcn", "--out", str(tmp_path / "x")]) == 2


# ---- K seeds in one process -------------------------------------------------------------------------
def _solo(ds, cfg, seed, steps):
    tr = Trainer(ds, dataclasses.replace(cfg, seed=seed))
    tr.train(steps, progress=False)
    return tr


@pytest.mark.parametrize("arch", ["scene_sets", "gcn", "scene_graphs", "deepsets"])
def test_k_seeds_together_equal_each_seed_alone(tmp_path, arch):
    """Seed k of a 3-seed trainer equals seed k trained alone: parameters, targets, optimizer, losses."""
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper(arch), steps=300, batch_size=16, chunk_steps=64, log_every=20)
    seeds = [4, 1, 9]
    multi = Trainer(ds, cfg, seeds=seeds)
    multi.train(progress=False)
    for k, s in enumerate(seeds):
        solo = _solo(ds, cfg, s, 300)
        # float rounding differs (other matrix sizes), typically 1e-7; a ReLU at its kink may flip and
        # Adam then amplifies it, so a few tensors reach ~5e-4: far below the 1e-1..1 between seeds
        for module, ref in ((multi.online, solo.online), (multi.target, solo.target)):
            for name, a in multi.seed_state(module, k).items():
                b = ref.state_dict()[name]
                assert float((a - b).norm() / b.norm()) < 2e-3, (s, name)
        losses_multi = np.array([r["loss"] for r in multi.histories[k]])
        losses_solo = np.array([r["loss"] for r in solo.history])
        np.testing.assert_allclose(losses_multi, losses_solo, rtol=1e-4)
    # the seeds really differ, and they learned something (the comparison is not vacuous)
    assert not torch.equal(multi.seed_state(multi.online, 0)["head.mlp.layers.0.weight"],
                           multi.seed_state(multi.online, 1)["head.mlp.layers.0.weight"])
    assert not torch.equal(multi.seed_state(multi.online, 0)["head.mlp.layers.0.weight"],
                           Trainer(ds, dataclasses.replace(cfg, seed=4)).online.state_dict()["head.mlp.layers.0.weight"])


def test_k_seed_resume_is_exact_and_checkpoints_are_per_seed(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("gcn"), steps=50, batch_size=16, chunk_steps=16, checkpoint_every=7,
                      log_every=5, lr=1e-3, tau=0.01)
    full = Trainer(ds, cfg, tmp_path / "full", seeds=[0, 1])
    full.train(progress=False)
    part = Trainer(ds, cfg, tmp_path / "part", seeds=[0, 1])
    part.train(23, progress=False)  # mid-chunk, off the checkpoint grid
    part.save_checkpoint()
    again = Trainer(ds, cfg, tmp_path / "part", seeds=[0, 1])
    assert again.step == 23
    again.train(progress=False)
    for a, b in zip(full.online.state_dict().values(), again.online.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(full.target.state_dict().values(), again.target.state_dict().values()):
        assert torch.equal(a, b)
    # a seed's checkpoint is the one-seed format: seed 1 continues alone, exactly as beside seed 0
    assert sorted(p.name for p in (tmp_path / "part").iterdir()) == ["seed-0", "seed-1"]
    solo = Trainer(ds, dataclasses.replace(cfg, seed=1, steps=60), tmp_path / "part" / "seed-1")
    assert solo.step == 50
    both = Trainer(ds, dataclasses.replace(cfg, steps=60), tmp_path / "full", seeds=[0, 1])
    solo.train(progress=False)
    both.train(progress=False)
    for name, a in both.seed_state(both.online, 1).items():
        torch.testing.assert_close(a, solo.online.state_dict()[name], rtol=1e-5, atol=1e-6)
    # seeds at different steps cannot share a process
    with pytest.raises(ValueError, match="different steps"):
        Trainer(ds, cfg, seeds=[1, 2], out_dirs=[tmp_path / "part" / "seed-1", tmp_path / "fresh"])


@pytest.mark.parametrize("seeds", [[0], [0, 1]])
def test_logged_loss_after_an_off_grid_resume_equals_the_uninterrupted_run(tmp_path, seeds):
    """The review's case: 60 steps straight vs 30 (a finished run, or a time limit / Ctrl-C stop) then
    resumed to 60, log_every 1000: the same weights, and the same logged (final) loss."""
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("scene_sets"), steps=60, batch_size=16, chunk_steps=16,
                      checkpoint_every=30, lr=1e-3, tau=0.01)  # log_every: the default 1000
    full = Trainer(ds, cfg, tmp_path / "full", seeds=seeds)
    m_full = full.train(progress=False)
    first = Trainer(ds, cfg, tmp_path / "part", seeds=seeds)
    first.train(30, progress=False)  # ends (and logs) off the log grid
    again = Trainer(ds, cfg, tmp_path / "part", seeds=seeds)
    m_again = again.train(progress=False)
    for a, b in zip(full.online.state_dict().values(), again.online.state_dict().values()):
        assert torch.equal(a, b)
    assert [s["final_loss"] for s in m_again["seeds"]] == [s["final_loss"] for s in m_full["seeds"]]
    assert [h[-1]["loss"] for h in again.histories] == [h[-1]["loss"] for h in full.histories]
    # a stop in the middle of a log window (--max-minutes, Ctrl-C: no log at the stop) resumes the same way
    ref = Trainer(ds, dataclasses.replace(cfg, log_every=20), tmp_path / "ref", seeds=seeds)
    ref.train(progress=False)
    run = Trainer(ds, dataclasses.replace(cfg, log_every=20), tmp_path / "stop2", seeds=seeds)
    run.train(25, progress=False)
    run.stop_requested = True  # as Ctrl-C at step 25 of 60: the checkpoint holds the window 21..25
    run.train(progress=False)
    resumed = Trainer(ds, dataclasses.replace(cfg, log_every=20), tmp_path / "stop2", seeds=seeds)
    assert resumed.step == 25
    resumed.train(progress=False)
    assert [[r["loss"] for r in h if r["step"] > 25] for h in resumed.histories] == \
        [[r["loss"] for r in h if r["step"] > 25] for h in ref.histories]


def test_checkpoint_without_the_loss_window_still_resumes(tmp_path):
    """Checkpoints written before loss_sum/loss_steps existed resume to the same weights (the first log
    then averages the steps since the resume, as it did)."""
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("deepsets"), steps=40, batch_size=16, chunk_steps=16, log_every=10)
    full = Trainer(ds, cfg, tmp_path / "full")
    full.train(progress=False)
    part = Trainer(ds, cfg, tmp_path / "part")
    part.train(23, progress=False)
    path = tmp_path / "part" / CHECKPOINT
    st = torch.load(path, weights_only=True)
    assert st["loss_steps"] == 3 and st["loss_sum"].dim() == 0  # the window 21..23
    del st["loss_sum"], st["loss_steps"], st["digest"], st["dataset"], st["group"]  # entries added later
    torch.save(st, path)
    again = Trainer(ds, cfg, tmp_path / "part")
    assert again.step == 23
    again.train(progress=False)
    for a, b in zip(full.online.state_dict().values(), again.online.state_dict().values()):
        assert torch.equal(a, b)
    assert again.history[-1]["loss"] == full.history[-1]["loss"]  # step 40: the window 31..40, after the resume


def test_snapshots_cumulative_wall_time_and_noop_rerun(tmp_path):
    from scene_decider.policy import load

    data = synthetic_dataset(tmp_path / "data")
    cfg = TrainConfig(model=ModelConfig.paper("scene_sets"), steps=40, batch_size=8, chunk_steps=8, log_every=10)
    from scene_decider.training.trainer import seed_dirs, train_seeds
    dirs = seed_dirs(tmp_path / "run", [0, 1])
    first = train_seeds(data, dataclasses.replace(cfg, steps=20), [0, 1], dirs, progress=False, snapshot_every=10)
    second = train_seeds(data, cfg, [0, 1], dirs, progress=False, snapshot_every=10)
    assert first[0]["train_wall_s"] > 0
    assert second[1]["train_wall_s"] > first[1]["train_wall_s"] + 0.5 * second[1]["wall_time_this_call_s"]
    snaps = sorted((dirs[1] / "snapshots").iterdir())
    assert [p.name for p in snaps] == ["step_10", "step_20", "step_30", "step_40"]
    pol = load(snaps[1])
    assert pol.metadata["steps"] == 20
    q = pol.q_values([chain_features(2)])
    assert q.shape == (1, 3) and np.isfinite(q).all()
    # the final policy equals the step-40 snapshot
    np.testing.assert_array_equal(load(dirs[1] / "policy").q_values([chain_features(1)]),
                                  load(snaps[-1]).q_values([chain_features(1)]))
    # a no-op rerun keeps the cumulative time and the last losses
    before = json.loads((dirs[0] / "metrics.json").read_text())
    train_seeds(data, cfg, [0, 1], dirs, progress=False)
    after = json.loads((dirs[0] / "metrics.json").read_text())
    assert after["steps_this_call"] == 0
    assert after["train_wall_s"] == pytest.approx(before["train_wall_s"], abs=0.05)
    assert after["final_loss"] == before["final_loss"]


def test_ctrl_c_checkpoints_and_writes_the_policy(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    data = synthetic_dataset(tmp_path / "data")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "scene_decider.cli", "train", "--dataset", str(data), "--arch", "deepsets",
           "--steps", "1000000", "--seeds", "0..1", "--processes", "1", "--seeds-per-process", "2",
           "--out", str(out), "--no-progress", "--chunk-steps", "16", "--log-every", "10"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while not list(out.glob("seed-0/tb/*")) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stderr
    from scene_decider.policy import load
    for s in (0, 1):
        st = torch.load(out / f"seed-{s}" / CHECKPOINT, weights_only=True)
        assert 0 < st["step"] < 1_000_000
        assert load(out / f"seed-{s}" / "policy").metadata["steps"] == st["step"]


def test_cli_bad_data_gives_one_line_errors(tmp_path, capsys):
    from scene_decider.cli import main

    data = synthetic_dataset(tmp_path / "data")
    manifest = json.loads((data / "manifest.json").read_text())
    manifest["shards"] = {p: {"file": p, "transitions": 120, "states": 122}
                          for p in ("shard-00000.npz", "shard-00001.npz")}
    (data / "manifest.json").write_text(json.dumps(manifest))
    base = ["train", "--dataset", str(data), "--arch", "deepsets", "--steps", "5", "--out", str(tmp_path / "r"),
            "--no-progress", "--processes", "2", "--seeds", "0..1"]
    # a truncated shard: the worker's DatasetError comes back as one line naming the file
    raw = (data / "shard-00001.npz").read_bytes()
    (data / "shard-00001.npz").write_bytes(raw[: len(raw) // 2])
    assert main(base) == 2
    err = capsys.readouterr().err
    assert "shard-00001.npz" in err and "Traceback" not in err and len(err.strip().splitlines()) == 2
    # a deleted shard is an error, not training on fewer transitions
    (data / "shard-00001.npz").unlink()
    assert main(base) == 2
    err = capsys.readouterr().err
    assert "shard-00001.npz" in err and "missing" in err
    assert main(base[:1] + ["--dataset", str(tmp_path / "nothing")] + base[3:]) == 2


def test_layout_plan():
    from scene_decider.training.layout import Layout, plan_layout

    lay = plan_layout(10, "scene_sets", cores=2)
    assert lay.processes == 2 and sum(len(g) for g in lay.groups(range(10))) == 10
    assert plan_layout(10, "gcn", device="cuda", cores=2) == Layout(1, 10, 1, "cuda")
    assert plan_layout(1, "gcn", cores=2).processes == 1
    assert Layout(2, 4).groups(range(10)) == [(0, 1, 2, 3), (4, 5, 6), (7, 8, 9)] or \
        [len(g) for g in Layout(2, 4).groups(range(10))] == [4, 3, 3]
    assert plan_layout(3, "deepsets", cores=2, seeds_per_process=3).groups(range(3)) == [(0, 1, 2)]


def test_train_options_come_from_the_dataclass(capsys):
    from scene_decider.training.cli import build_parser
    from scene_decider.training.config import parse_int_list

    for f in dataclasses.fields(TrainConfig):
        if f.name not in ("model", "seed"):
            assert build_parser().parse_args(["--dataset", "d", "--arch", "gcn", "--out", "o"]).__dict__[f.name] == f.default
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    flat = " ".join(text.split())
    assert "(default: 1250000)" in flat and "shipped policies" in flat and "--snapshot-every" in flat
    # the shipped policies' budgets are not restated (they went stale: "0.49M steps in 50 min", "0.2-0.5M"):
    # the help points to the files that record them, and those exist
    import re
    from pathlib import Path
    assert not re.search(r"\d\.\d+M|\d+ min\b", flat.replace("1.25M", "")), flat  # the paper's 1.25M stays
    root = Path(__file__).resolve().parent.parent
    assert "scene_decider/policies/*/MODEL_CARD.md" in flat and len(list(root.glob("scene_decider/policies/*/MODEL_CARD.md"))) >= 2
    assert "docs/results/learning_curves/table.md" in flat and (root / "docs/results/learning_curves/table.md").exists()
    assert parse_int_list(["0..3", "7"]) == (0, 1, 2, 3, 7) and parse_int_list("2,5") == (2, 5)
    with pytest.raises(ValueError):
        parse_int_list("3..1")
    d = TrainConfig().to_dict()
    assert TrainConfig.from_dict(json.loads(json.dumps(d))) == TrainConfig()
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict(d | {"stpes": 3})


def test_device_option_uses_the_same_path(tmp_path):
    from scene_decider.cli import main

    data = synthetic_dataset(tmp_path / "data")
    args = ["train", "--dataset", str(data), "--arch", "gcn", "--steps", "6", "--seeds", "0..1", "--no-progress",
            "--out", str(tmp_path / "r"), "--device", "cpu", "--chunk-steps", "4", "--log-every", "3"]
    assert main(args) == 0
    if not torch.cuda.is_available():
        args[args.index("--device") + 1] = "cuda"
        assert main(args) == 2


def test_chunk_prepared_in_pieces_gives_the_same_run(tmp_path, monkeypatch):
    """Many seeds x a large batch prepare a chunk in pieces (memory); the minibatches stay the same."""
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("scene_graphs"), steps=30, batch_size=8, chunk_steps=16, log_every=10)
    whole = Trainer(ds, cfg, seeds=[0, 1])
    whole.train(progress=False)
    monkeypatch.setattr(Trainer, "PREPARE_STATES", 2 * 8 * 5)  # pieces of 5 steps, not dividing the chunk
    pieces = Trainer(ds, cfg, seeds=[0, 1])
    assert pieces._piece_steps() == 5
    pieces.train(progress=False)
    for a, b in zip(whole.online.state_dict().values(), pieces.online.state_dict().values()):
        assert torch.equal(a, b)


def test_a_checkpoint_with_changed_tensor_data_is_refused_as_corrupted(tmp_path):
    """Bytes of a weight changed inside a valid zip (the torch reader does not check tensor data): the
    checksum entry ``digest`` refuses it naming the file; without the entry (older checkpoints) it loads."""
    import io
    import zipfile

    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    cfg = TrainConfig(model=ModelConfig.paper("deepsets"), steps=10, batch_size=16, chunk_steps=16, log_every=5)
    Trainer(ds, cfg, tmp_path / "run").train(progress=False)
    path = tmp_path / "run" / CHECKPOINT
    zin = zipfile.ZipFile(path)
    biggest = max((n for n in zin.namelist() if "/data/" in n), key=lambda n: zin.getinfo(n).file_size)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == biggest:
                a = np.frombuffer(data, np.float32).copy()
                a[:4] += 0.25  # finite, plausible weights: only the checksum can tell
                data = a.tobytes()
            zout.writestr(info, data)
    path.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match=r"checkpoint\.pt: checkpoint is corrupted"):
        Trainer(ds, dataclasses.replace(cfg, steps=20), tmp_path / "run")
    st = torch.load(path, weights_only=True)
    del st["digest"]
    torch.save(st, path)
    assert Trainer(ds, dataclasses.replace(cfg, steps=20), tmp_path / "run").step == 10
