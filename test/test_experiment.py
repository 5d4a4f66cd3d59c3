"""`scene-decider experiment`: fixed trial lists, a tiny experiment on a local Ray, resume after Ctrl-C."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scene_decider.dataset import Episode, write_manifest, write_shard
from scene_decider.evaluation import experiment
from scene_decider.evaluation.groups import VARIANTS, group_of
from scene_decider.features import SceneFeatures
from scene_decider.models.config import ModelConfig

REPO = Path(__file__).resolve().parent.parent


def tiny_dataset(path: Path, scenario: str = "highway", episodes: int = 2, length: int = 40) -> Path:
    """Random scenes in the dataset format (the experiment machinery, not learning, is under test)."""
    rng = np.random.default_rng(0)
    eps = []
    for e in range(episodes):
        states = []
        for _ in range(length + 1):
            k = int(rng.integers(0, 10))
            veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)]
            veh = veh[np.lexsort((veh[:, 2], veh[:, 0]))].astype(np.float32)
            lanes = np.c_[np.zeros(3), np.ones(3), np.ones(3), np.arange(3) - 1].astype(np.float32)
            states.append(SceneFeatures(veh, lanes, rng.uniform(0, 1, 3).astype(np.float32)))
        eps.append(Episode(e, states, [int(a) for a in rng.integers(0, 3, length)],
                           [float(r) for r in rng.uniform(0, 1, length)], [True] * length))
    path.mkdir(parents=True)
    write_shard(path / "shard-00000.npz", eps)
    write_manifest(path, {"scenario": scenario})
    return path


def _cfg(tmp_path, **kw) -> experiment.ExperimentConfig:
    base = dict(dataset=str(tmp_path / "data"), scenario="fast_lanes",
                variants=("deep_scene_sets", "deep_scene_sets_separate"), seeds=(0, 1), samples=20,
                storage=str(tmp_path / "exp"))
    base.update(kw)
    return experiment.ExperimentConfig(**base)


def test_trial_list_is_fixed_and_covers_variants_x_samples_x_seeds(tmp_path):
    cfg = _cfg(tmp_path)
    trials = experiment.trial_list(cfg)
    assert trials == experiment.trial_list(cfg)  # the same command always gives the same trials
    assert len(trials) == 2 * 20 * 2
    for t in trials:
        model = ModelConfig.from_dict(t["train_config"]["model"])
        assert group_of(model) == t["variant"]  # the variant's defining field is forced on every sample
        assert model.vehicle_features == 4
        assert t["train_config"]["seed"] == t["seed"]
    models = {json.dumps(t["train_config"]["model"], sort_keys=True) for t in trials
              if t["variant"] == "deep_scene_sets"}
    assert len(models) > 5  # random search: the draws differ
    other = experiment.trial_list(_cfg(tmp_path, search_seed=1))
    assert [t["train_config"] for t in other] != [t["train_config"] for t in trials]
    paper = experiment.trial_list(_cfg(tmp_path, configs="paper", scenario="highway",
                                       variants=("graph_q_all_close", "graph_q_agent_only"), seeds=(0,)))
    assert [t["name"] for t in paper] == ["graph_q_all_close-c00-seed0", "graph_q_agent_only-c00-seed0"]
    assert ModelConfig.from_dict(paper[1]["train_config"]["model"]).graph.edges == "close_agent"
    assert ModelConfig.from_dict(paper[0]["train_config"]["model"]).vehicle_features == 3


def test_every_paper_variant_maps_back_to_its_group():
    for variant, (arch, _, _) in VARIANTS.items():
        from scene_decider.evaluation.groups import apply_variant

        assert group_of(apply_variant(variant, ModelConfig.paper(arch))) == variant
    with pytest.raises(ValueError, match="unknown network variant"):
        apply_variant("nope", ModelConfig.paper("gcn"))


def _done(exp_dir: Path) -> dict[str, dict]:
    return {p.parent.name: json.loads(p.read_text()) for p in exp_dir.glob("runs/*/trial.json")}


def _command(tmp_path, data) -> list[str]:
    return [sys.executable, "-m", "scene_decider.cli", "experiment", "--dataset", str(data),
            "--variants", "deepsets,vbin", "--configs", "paper", "--seeds", "0,1", "--steps", "400",
            "--checkpoint-every", "100", "--n", "30", "--scenarios", "2", "--episode-steps", "3", "--num-cpus", "2", "--max-concurrent", "1",
            "--storage", str(tmp_path / "exp"), "--name", "tiny"]


@pytest.mark.timeout(300)
def test_tiny_experiment_runs_on_local_ray_and_resumes_after_interrupt(tmp_path):
    data = tiny_dataset(tmp_path / "data")
    exp_dir = tmp_path / "exp" / "tiny"
    env = dict(os.environ, PYTHONUNBUFFERED="1", RAY_DEDUP_LOGS="0")
    cmd = _command(tmp_path, data)
    # 1) start, interrupt with Ctrl-C (SIGINT) once the first trial has finished
    log1 = open(tmp_path / "run1.log", "w")
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log1, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 150
    while time.time() < deadline and not _done(exp_dir) and proc.poll() is None:
        time.sleep(0.1)
    assert _done(exp_dir), (tmp_path / "run1.log").read_text()[-3000:]
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    assert proc.returncode == 130, (tmp_path / "run1.log").read_text()[-3000:]  # interrupted: not 0
    before = _done(exp_dir)
    assert 1 <= len(before) < 4, "the experiment should have been interrupted part-way"
    # 2) the same command continues where it stopped
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=150)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    after = _done(exp_dir)
    assert sorted(after) == sorted(t["name"] for t in json.loads((exp_dir / "experiment.json").read_text())["trials"])
    for name, info in before.items():  # finished trials were not run again
        assert after[name]["metrics"]["attempts"] == 1 == info["metrics"]["attempts"]
    trials = pd.read_csv(exp_dir / "trials.csv")
    assert len(trials) == 4 and set(trials["variant"]) == {"deepsets", "vbin"} and (trials["steps"] == 400).all()
    for name in after:  # every trial saved a loadable policy of its variant
        from scene_decider.policy import load

        pol = load(exp_dir / "runs" / name / "policy")
        assert group_of(pol.model_config) == after[name]["variant"]
    # each trial evaluated its policy on the (reduced) protocol; results.csv feeds the report
    res = pd.read_csv(exp_dir / "results.csv")
    assert len(res) == 4 * 2 and set(res["training_run"]) == set(after) and (res["steps"] == 3).all()
    assert trials["eval_mean_speed"].notna().all()
    from scene_decider.evaluation import report

    assert report.main([str(exp_dir), "--out", str(tmp_path / "r.md"), "--figures", str(tmp_path / "f")]) == 0
    assert "REDUCED protocol" in (tmp_path / "r.md").read_text()
    # 3) once more: nothing is redone
    mtimes = {p: p.stat().st_mtime_ns for p in exp_dir.glob("runs/*/trial.json")}
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=150)
    assert out.returncode == 0, out.stderr[-3000:]
    assert {p: p.stat().st_mtime_ns for p in exp_dir.glob("runs/*/trial.json")} == mtimes
    # 4) a different trial list under the same name is refused, not mixed in
    bad = subprocess.run(cmd[:-1] + ["tiny"] + ["--seeds", "0"], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=150)
    assert bad.returncode == 2 and "different trial list" in bad.stderr


def test_a_stored_evaluation_written_before_seed_base_existed_still_resumes():
    """experiment.json of an experiment started before EvaluationProtocol.seed_base: the same protocol."""
    from scene_decider.evaluation.experiment import same_evaluation
    from scene_decider.evaluation.protocol import EvaluationProtocol

    full = EvaluationProtocol("highway").to_dict()
    old = {k: v for k, v in full.items() if k != "seed_base"}
    assert same_evaluation(old, full) and same_evaluation(None, None)
    assert not same_evaluation(old, EvaluationProtocol.validation("highway", EvaluationProtocol().vehicle_counts,
                                                                   20).to_dict())
    assert not same_evaluation(None, full) and not same_evaluation(full, None)


def test_selection_picks_the_fastest_finished_run_on_validation_rows(tmp_path):
    """selection: the finished runs of the variant only, scored per run; the fastest wins, a tie
    goes to the lower refused share, then the name; an empty experiment is a SelectionError."""
    import json

    import pandas as pd

    from scene_decider.evaluation.selection import SelectionError, choose_run, finished_runs, score_runs

    exp = tmp_path / "exp"
    with pytest.raises(SelectionError, match="experiment.json"):
        finished_runs(exp, "deepsets")
    (exp / "runs").mkdir(parents=True)
    (exp / "experiment.json").write_text("{}")
    for name, variant, done in (("a-seed0", "deepsets", True), ("a-seed1", "deepsets", True),
                                ("a-seed2", "deepsets", False), ("v-seed0", "vbin", True)):
        d = exp / "runs" / name
        (d / "policy").mkdir(parents=True)
        (d / "policy" / "policy.json").write_text("{}")
        if done:
            (d / "trial.json").write_text(json.dumps({"name": name, "variant": variant, "seed": 0, "metrics": {}}))
    assert [r["name"] for r in finished_runs(exp, "deepsets")] == ["a-seed0", "a-seed1"]
    with pytest.raises(SelectionError, match="no finished run"):
        finished_runs(exp, "social_cnn")

    def rows(run, speeds, requests, refused):
        return [{"training_run": run, "mean_speed": s, "lane_change_requests": requests, "refused_lane_changes": refused,
                 "collisions": 0} for s in speeds]

    df = pd.DataFrame(rows("a-seed0", [8.0, 9.0], 10, 5) + rows("a-seed1", [9.0, 8.0], 10, 1)
                      + rows("a-seed2", [8.0, 9.0], 0, 0))
    scores = score_runs(df)
    assert scores.loc["a-seed0", "mean_speed"] == pytest.approx(8.5) and scores.loc["a-seed0", "refused_share"] == 0.5
    assert pd.isna(scores.loc["a-seed2", "refused_share"])  # no requests at all
    assert choose_run(scores) == "a-seed2"  # 8.5 for all three: no requests (0 refused) beats 10 % and 50 %
    assert choose_run(scores.drop("a-seed2")) == "a-seed1"
    assert choose_run(score_runs(pd.DataFrame(rows("b", [9.0], 1, 1) + rows("a", [9.0], 1, 1)))) == "a"
    with pytest.raises(SelectionError):
        score_runs(df.iloc[:0])


def test_ship_from_selection_copies_the_run_and_writes_a_card_with_its_selection(tmp_path):
    """ship_from_selection.py: the chosen run's policy, metrics and cumulative wall time into the
    package, the checkpoint outside it, provenance + a model card with the validation scores; a
    selection whose run lacks files is refused naming them."""
    import importlib.util
    import json
    from pathlib import Path

    from node_harness import make_policy

    from scene_decider.evaluation.protocol import EvaluationProtocol
    from scene_decider.policy import load

    tools = Path(__file__).resolve().parents[1] / "docs" / "results" / "shipped"
    spec = importlib.util.spec_from_file_location("ship_from_selection", tools / "ship_from_selection.py")
    ship_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ship_mod)
    run = tmp_path / "exp" / "runs" / "deep_scene_sets-c00-seed3"
    make_policy(run / "policy", seed=3)
    pol = json.loads((run / "policy" / "policy.json").read_text())
    pol["metadata"]["dataset_path"] = "/somewhere/else/data/fast_lanes"
    pol["metadata"]["train_config"] = {"seed": 3, "batch_size": 64, "lr": 1e-4, "gamma": 0.99,
                                       "lane_change_penalty": 0.05, "tau": 1e-3, "model": pol["model"]}
    (run / "policy" / "policy.json").write_text(json.dumps(pol))
    (run / "checkpoint.pt").write_bytes(b"ckpt")
    (run / "trial.json").write_text(json.dumps({"name": run.name, "seed": 3, "metrics": {
        "step": 200000, "loss": 0.3, "mean_q": 80.0, "train_wall_s": 5400.0, "seeds_in_process": 4}}))
    proto = EvaluationProtocol.validation("fast_lanes").to_dict()
    sel = {"variant": "deep_scene_sets", "experiment": str(tmp_path / "exp"), "chosen": run.name,
           "policy": str(run / "policy"), "protocol": proto,
           "scores": {run.name: {"episodes": 28, "mean_speed": 8.4, "refused_share": 0.7, "collisions": 0},
                      "deep_scene_sets-c00-seed1": {"episodes": 28, "mean_speed": 8.1, "refused_share": None,
                                                    "collisions": 0},
                      "reference:old": {"episodes": 28, "mean_speed": 8.2, "refused_share": 0.72, "collisions": 0}},
           "references": {"reference:old": "/p/old"}, "beats_references": {"reference:old": True}}
    (tmp_path / "selection.json").write_text(json.dumps(sel))
    ship_root, keep_root = tmp_path / "policies", tmp_path / "keep"
    assert ship_mod.main(["new_policy", "--selection", str(tmp_path / "selection.json"),
                          "--ship-root", str(ship_root), "--keep-root", str(keep_root)]) == 0
    dest = ship_root / "new_policy"
    assert load(dest).model_config == load(run / "policy").model_config
    assert json.loads((dest / "policy.json").read_text())["metadata"]["dataset_path"] == "data/fast_lanes"
    assert json.loads((dest / "train_wall.json").read_text())["wall_s"] == 5400.0
    assert (keep_root / "new_policy" / "train_checkpoint.pt").read_bytes() == b"ckpt"
    card = (dest / "MODEL_CARD.md").read_text()
    assert "**90.0 min summed over every call and resume**" in card and "4 seed(s) stacked" in card
    assert "**steps: 200,000**" in card and "final mean Q 80.00" in card
    assert f"| {run.name} (shipped) | 8.400 | 70.0% | 28 |" in card and "| reference:old (reference) | 8.200 |" in card
    assert "700000 + 100 * n_vehicles + index" in card and "reference:old (beaten)" in card
    assert "proposing through the plain argmax" in card  # a selection.json without "mask" (older select_policy)
    assert "A later rerun" not in card  # no other selection of this experiment and variant
    # a later rerun of the selection over more runs (same experiment, variant, protocol) goes into the card;
    # one of another variant, or on another protocol, does not
    make_card = importlib.util.spec_from_file_location("make_model_card", tools / "make_model_card.py")
    card_mod = importlib.util.module_from_spec(make_card)
    make_card.loader.exec_module(card_mod)
    selections = tmp_path / "selections"
    rerun = {**sel, "chosen": "deep_scene_sets-c00-seed5",
             "scores": {**sel["scores"], "deep_scene_sets-c00-seed5": {"episodes": 28, "mean_speed": 8.6,
                                                                       "refused_share": 0.05, "collisions": 0}}}
    for name, s in {"rerun": rerun, "other_variant": {**rerun, "variant": "deepsets"},
                    "other_protocol": {**rerun, "protocol": {**proto, "seed_base": 1}}}.items():
        (selections / name).mkdir(parents=True)
        (selections / name / "selection.json").write_text(json.dumps(s))
    assert card_mod.main("new_policy", shipped=ship_root, selections=selections) == 0
    card = (dest / "MODEL_CARD.md").read_text()
    assert card.count("A later rerun") == 1 and "over 3 finished runs" in card, card
    assert "chose **another run, `deep_scene_sets-c00-seed5`** (not re-shipped)" in card
    assert "| deep_scene_sets-c00-seed5 (chosen) | 8.600 | 5.0% | 28 |" in card
    assert f"| {run.name} (shipped) | 8.400 | 70.0% | 28 |" in card  # the selection it was shipped from stays
    (run / "checkpoint.pt").unlink()
    assert ship_mod.main(["again", "--selection", str(tmp_path / "selection.json"),
                          "--ship-root", str(ship_root), "--keep-root", str(keep_root)]) == 2


@pytest.mark.timeout(300)
def test_runs_trained_ahead_of_the_queue_are_taken_over_by_the_experiment(tmp_path):
    """paper_experiment/run.py --ahead trains and evaluates a variant's runs outside Ray into their run
    directories; the experiment then neither retrains nor re-evaluates them (same rows), and runs the rest."""
    data = tiny_dataset(tmp_path / "data")
    exp_dir = tmp_path / "exp" / "tiny"
    env = dict(os.environ, PYTHONUNBUFFERED="1", RAY_DEDUP_LOGS="0")
    cmd = _command(tmp_path, data)
    dry = subprocess.run(cmd + ["--dry-run"], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert dry.returncode == 0 and "4 runs in" in dry.stdout, dry.stdout + dry.stderr
    assert (exp_dir / "experiment.json").is_file() and not list(exp_dir.glob("runs/*"))
    runner = REPO / "docs" / "results" / "paper_experiment" / "run.py"
    # interrupted (SIGINT) while training: a checkpoint, but no policy and no evaluation of a half-trained run
    first = subprocess.Popen([sys.executable, str(runner), "--storage", str(tmp_path / "exp"), "--ahead",
                              "tiny:deepsets"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    run0 = exp_dir / "runs" / "deepsets-c00-seed0"
    deadline = time.time() + 120
    while time.time() < deadline and not (run0 / "checkpoint.pt").exists() and first.poll() is None:
        time.sleep(0.05)
    first.send_signal(signal.SIGINT)
    text, _ = first.communicate(timeout=120)
    if "interrupted at step" in text:  # (a fast machine may have finished the 400 steps first)
        assert first.returncode == 130, text
        assert not (run0 / "policy").exists() and not (run0 / "eval").exists(), text
    ahead = subprocess.run([sys.executable, str(runner), "--storage", str(tmp_path / "exp"), "--ahead", "tiny:deepsets"],
                           cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert ahead.returncode == 0, ahead.stdout[-3000:] + ahead.stderr[-3000:]
    early = {}
    for s in (0, 1):
        run = exp_dir / "runs" / f"deepsets-c00-seed{s}"
        assert (run / "checkpoint.pt").is_file() and (run / "eval" / "results.csv").is_file()
        early[s] = pd.read_csv(run / "eval" / "results.csv")
    assert not (exp_dir / "runs" / "vbin-c00-seed0").exists()
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=200)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    done = _done(exp_dir)
    assert sorted(done) == ["deepsets-c00-seed0", "deepsets-c00-seed1", "vbin-c00-seed0", "vbin-c00-seed1"]
    for s in (0, 1):
        later = pd.read_csv(exp_dir / "runs" / f"deepsets-c00-seed{s}" / "eval" / "results.csv")
        pd.testing.assert_frame_equal(later, early[s])  # the same episodes, not recomputed (wall_s included)
        assert done[f"deepsets-c00-seed{s}"]["metrics"]["step"] == 400
    # a second --ahead skips what the experiment finished
    again = subprocess.run([sys.executable, str(runner), "--storage", str(tmp_path / "exp"), "--ahead", "tiny:deepsets"],
                           cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "skipped" in again.stdout, again.stdout + again.stderr
    for bad, says in (("tiny", "expected NAME:VARIANT"), ("tiny:deepsets:x", "expected NAME:VARIANT"),
                      ("nope:deepsets", "does not exist")):
        res = subprocess.run([sys.executable, str(runner), "--storage", str(tmp_path / "exp"), "--ahead", bad],
                             cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
        assert res.returncode == 1 and says in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_stash_copies_finished_runs_and_the_experiment_records(tmp_path, monkeypatch):
    """run.py --stash: a finished run's evaluation and trial record land in the stash; a running
    evaluation does not; an experiment that has no finished run yet still gets its experiment.json."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("paper_run", REPO / "docs" / "results" / "paper_experiment" / "run.py")
    run_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_mod)
    storage, here = tmp_path / "storage", tmp_path / "stash"
    first, second = run_mod.EXPERIMENTS[0][0], run_mod.EXPERIMENTS[1][0]
    for name in (first, second):
        (storage / name).mkdir(parents=True)
        (storage / name / "experiment.json").write_text(json.dumps({"name": name}))
    done, running = (storage / first / "runs" / r / "eval" for r in ("a-seed0", "a-seed1"))
    for ev, finished in ((done, True), (running, False)):
        ev.mkdir(parents=True)
        (ev / "results.csv").write_text("agent,mean_speed\na,8.0\n")
        (ev / "manifest.json").write_text(json.dumps({"agents": [], **({"finished": "now"} if finished else {})}))
    (done.parent / "trial.json").write_text(json.dumps({"name": "a-seed0", "metrics": {"mean_q": 70.0}}))
    monkeypatch.setattr(run_mod, "STORAGE", storage)
    monkeypatch.setattr(run_mod, "HERE", here)
    assert run_mod.stash() == 0
    assert (here / first / "a-seed0" / "results.csv").is_file() and (here / first / "a-seed0" / "trial.json").is_file()
    assert not (here / first / "a-seed1").exists()
    assert json.loads((here / second / "experiment.json").read_text()) == {"name": second}
    assert [d.name for d in run_mod.stashed_runs()] == ["a-seed0"]


def test_post_hoc_table_leaves_out_only_the_diverged_runs():
    import importlib.util

    spec = importlib.util.spec_from_file_location("paper_run", REPO / "docs" / "results" / "paper_experiment" / "run.py")
    run_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_mod)
    rows = {("e", "a"): [(6.0, False), (6.2, False), (4.4, True)], ("e", "b"): [(5.0, False), (5.4, False)]}
    text = "\n".join(run_mod.posthoc_without_diverged(rows))
    assert "| e | a | 3 | 1 | 5.533 | 6.100 |" in text and "| e | b | 2 | 0 | 5.200 | 5.200 |" in text
    from scipy.stats import ttest_ind

    p = ttest_ind([6.0, 6.2], [5.0, 5.4], equal_var=False).pvalue
    assert f"e: a vs b without the diverged runs: 6.100 vs 5.200 m/s (2 vs 2 runs), Welch p = {p:.2g}" in text


def _paper_run_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("paper_run", REPO / "docs" / "results" / "paper_experiment" / "run.py")
    run_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_mod)
    return run_mod


def test_divergence_range_has_both_ends():
    """Rewards lie in [-p_lc, 1]: returns in [-p_lc / (1 - gamma), 1 / (1 - gamma)]; a mean Q below as well as
    above is a divergence."""
    run_mod = _paper_run_module()
    lo, hi = run_mod.q_bounds({"gamma": 0.99, "lane_change_penalty": 0.05})
    assert lo == pytest.approx(-5.0) and hi == pytest.approx(100.0)
    assert run_mod.q_bounds({"gamma": 0.9, "lane_change_penalty": 0.1}) == pytest.approx((-1.0, 10.0))
    assert run_mod.q_bounds({}) == pytest.approx((-5.0, 100.0))  # the recipe's values when not recorded


def test_status_lines_name_running_and_pending_runs(tmp_path, monkeypatch):
    run_mod = _paper_run_module()
    first = run_mod.EXPERIMENTS[0][0]
    trials = [{"name": f"a-seed{i}"} for i in range(3)]
    (tmp_path / first).mkdir()
    (tmp_path / first / "experiment.json").write_text(json.dumps({"trials": trials}))
    (tmp_path / first / "runs" / "a-seed0").mkdir(parents=True)
    (tmp_path / first / "runs" / "a-seed0" / "trial.json").write_text("{}")
    monkeypatch.setattr(run_mod, "STORAGE", tmp_path)
    lines = run_mod.status_lines()
    assert lines[0] == f"{first}: 1/3 runs finished; pending: a-seed1, a-seed2"
    assert all("not started" in ln for ln in lines[1:])
    assert any("State of the experiment" in ln for ln in run_mod.experiment_state())
    monkeypatch.setattr(run_mod, "STORAGE", tmp_path / "absent")
    assert "not found" in run_mod.experiment_state()[-1]


def test_a_stored_spec_from_before_a_new_config_field_still_resumes(tmp_path):
    """experiment.json written before a ModelConfig field existed (e.g. all_lanes) is the same experiment:
    the stored configs read back with the field's default. A real difference is still refused."""
    (tmp_path / "data").mkdir()
    cfg = _cfg(tmp_path, variants=("deepsets",), seeds=(0, 1))
    trials = experiment.write_spec(cfg)
    spec = cfg.resolve().path / experiment.EXPERIMENT_FILE
    stored = json.loads(spec.read_text())
    for t in stored["trials"]:
        del t["train_config"]["model"]["all_lanes"]  # as written before 2026-12-15
    spec.write_text(json.dumps(stored))
    assert experiment.write_spec(cfg) == trials
    stored["trials"][0]["train_config"]["steps"] += 1
    spec.write_text(json.dumps(stored))
    with pytest.raises(experiment.ExperimentError, match="different trial list"):
        experiment.write_spec(cfg)
    stored["trials"][0]["train_config"]["steps"] -= 1
    del stored["trials"][0]["train_config"]["model"]["closest_lanes"]  # not a field added later: a difference
    spec.write_text(json.dumps(stored))
    with pytest.raises(experiment.ExperimentError, match="different trial list"):
        experiment.write_spec(cfg)


@pytest.mark.timeout(180)
def test_errored_trials_exit_3_naming_each_and_keep_the_finished_results(tmp_path):
    """A trial that errors (here: a run whose checkpoint is garbage, the other run is fine) makes the
    command exit 3 with one line per errored trial naming it and its error; the finished trial's row is
    in trials.csv. Before 2026-12-15 the command exited 0 (Ray logs the traceback, nothing else)."""
    data = tiny_dataset(tmp_path / "data")
    exp_dir = tmp_path / "exp" / "brk"
    env = dict(os.environ, PYTHONUNBUFFERED="1", RAY_DEDUP_LOGS="0")
    cmd = [sys.executable, "-m", "scene_decider.cli", "experiment", "--dataset", str(data), "--variants", "vbin",
           "--configs", "paper", "--seeds", "0,1", "--steps", "50", "--checkpoint-every", "50", "--no-eval",
           "--num-cpus", "1", "--storage", str(tmp_path / "exp"), "--name", "brk"]
    dry = subprocess.run(cmd + ["--dry-run"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert dry.returncode == 0 and dry.stdout.splitlines()[:2] == ["vbin-c00-seed0", "vbin-c00-seed1"], dry.stdout
    bad = exp_dir / "runs" / "vbin-c00-seed1" / "checkpoint.pt"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a checkpoint")
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=150)
    assert out.returncode == experiment.EXIT_TRIALS_ERRORED == 3, out.stdout[-3000:] + out.stderr[-3000:]
    lines = [ln for ln in out.stderr.splitlines() if "errored:" in ln]
    assert len(lines) == 1, out.stderr[-3000:]
    assert lines[0].startswith("scene-decider experiment: trial vbin-c00-seed1 errored: ")
    assert str(bad) in lines[0] and "Traceback" not in lines[0], lines[0]
    trials = pd.read_csv(exp_dir / "trials.csv")
    assert list(trials["trial"]) == ["vbin-c00-seed0"] and (trials["steps"] == 50).all()
    manifest = json.loads((exp_dir / "manifest.json").read_text())
    assert manifest["trials_finished"] == 1 and len(manifest["errors"]) == 1


def test_storage_that_cannot_be_written_is_one_line_exit_2(tmp_path):
    """--storage on a file, under /proc, or a directory that refuses new files: one line naming the path
    and the reason, exit 2, before Ray starts (was a 15-line PermissionError traceback)."""
    data = tiny_dataset(tmp_path / "data")
    (tmp_path / "file").write_text("x")
    for storage, says in ((tmp_path / "file", "Not a directory"), (Path("/proc/1/x"), "")):
        res = subprocess.run([sys.executable, "-m", "scene_decider.cli", "experiment", "--dataset", str(data),
                              "--variants", "vbin", "--configs", "paper", "--no-eval", "--storage", str(storage),
                              "--name", "e", "--dry-run"], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and str(storage) in lines[0] and says in lines[0], res.stderr
    exp_dir = tmp_path / "exp" / "e"
    exp_dir.mkdir(parents=True)
    cfg = _cfg(tmp_path, variants=("vbin",), configs="paper", seeds=(0,), storage=str(tmp_path / "exp"), name="e")
    (tmp_path / "data2").mkdir()

    def refuse(*args, **kwargs):
        raise PermissionError(1, "Operation not permitted", str(exp_dir / ".write-test-x"))

    import tempfile

    orig = tempfile.NamedTemporaryFile
    tempfile.NamedTemporaryFile = refuse  # an immutable directory (chattr +i) refuses even root
    try:
        with pytest.raises(experiment.ExperimentError, match=f"cannot write into {exp_dir}: Operation not permitted"):
            experiment.write_spec(cfg)
    finally:
        tempfile.NamedTemporaryFile = orig


def test_a_failed_write_in_a_trial_names_the_file_and_the_reason(tmp_path, monkeypatch):
    """A trial's OSError is 'file: reason'; torch.save's RuntimeError on a full disk ('unexpected pos', no file,
    no reason) gets the run directories and the free space of their file system."""
    import errno
    import shutil
    from collections import namedtuple

    run = tmp_path / "runs" / "a-seed0"
    run.mkdir(parents=True)
    (run / "checkpoint.pt.tmp").write_bytes(b"x" * 4096)
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(run / "checkpoint.pt.tmp"))
    assert experiment.write_failure(full, [run]).startswith(f"{run / 'checkpoint.pt.tmp'}: No space left on device")
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(1 << 30, 1 << 30, 1000))
    torch_says = RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 4160 vs 4096\n  frame #0")
    line = experiment.write_failure(torch_says, [run])
    assert line.startswith(f"{run / 'checkpoint.pt.tmp'}: RuntimeError: [enforce fail") and "\n" not in line
    assert "1000 bytes free: no space left on the device?" in line
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(1 << 30, 0, 1 << 30))
    assert "free" not in experiment.write_failure(torch_says, [run])
    (run / "checkpoint.pt.tmp").unlink()  # no file left behind: the run directory is named
    assert experiment.write_failure(torch_says, [run]).startswith(f"{run}: RuntimeError")


def test_stash_keeps_the_repository_copy_of_an_evaluation_it_already_holds(tmp_path, monkeypatch):
    """A stashed evaluation may have been recounted in the repository (restate_stopped_at_lane_end.py): a
    later --stash of the same evaluation (same start and finish) keeps it; a new evaluation replaces it."""
    run_mod = _paper_run_module()
    name = run_mod.EXPERIMENTS[0][0]
    ev = tmp_path / "storage" / name / "runs" / "a-seed0" / "eval"
    ev.mkdir(parents=True)
    manifest = {"started": "2026-12-15T10:00:00+0000", "finished": "2026-12-15T10:05:00+0000", "agents": []}
    (ev / "manifest.json").write_text(json.dumps(manifest))
    (ev / "results.csv").write_text("as evaluated\n")
    here = tmp_path / "repo"
    monkeypatch.setattr(run_mod, "STORAGE", tmp_path / "storage")
    monkeypatch.setattr(run_mod, "HERE", here)
    assert run_mod.stash() == 0
    dst = here / name / "a-seed0"
    assert (dst / "results.csv").read_text() == "as evaluated\n"
    (dst / "results.csv").write_text("restated\n")
    assert run_mod.stash() == 0
    assert (dst / "results.csv").read_text() == "restated\n"  # the same evaluation: kept
    (ev / "manifest.json").write_text(json.dumps({**manifest, "finished": "2026-12-15T11:00:00+0000"}))
    assert run_mod.stash() == 0
    assert (dst / "results.csv").read_text() == "as evaluated\n"  # evaluated again: replaced
