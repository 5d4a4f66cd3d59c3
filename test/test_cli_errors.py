"""Bad input to the offline CLI: one line naming the file or option and the reason, exit status 2.

Nothing here trains more than a few steps or drives SUMO: every bad input is refused before the work.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from scene_decider.cli import main
from scene_decider.dataset import Episode, write_manifest, write_shard
from scene_decider.features import SceneFeatures


def _dataset(path, episodes=2, length=12, seed=0):
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(episodes):
        states = [SceneFeatures(rng.random((int(rng.integers(0, 4)), 4), dtype=np.float32),
                                rng.random((3, 4), dtype=np.float32), rng.random(3, dtype=np.float32))
                  for _ in range(length + 1)]
        eps.append(Episode(e, states, [int(a) for a in rng.integers(0, 3, length)],
                           [float(r) for r in rng.random(length)], [False] * length))
    path.mkdir(parents=True, exist_ok=True)
    write_shard(path / "shard-00000.npz", eps)
    write_manifest(path, {"scenario": "test"})
    return path


def _error(capsys, argv, *needles) -> str:
    """Run the CLI; assert exit status 2 and a last stderr line holding every needle, no traceback."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("scene-decider"), err
    for needle in needles:
        assert str(needle) in last, err
    return last


@pytest.fixture
def data(tmp_path):
    return _dataset(tmp_path / "data")


def _train(data, out, *extra):
    return ["train", "--dataset", str(data), "--arch", "deepsets", "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--chunk-steps", "2", "--no-progress", "--processes", "1", *extra]


# ---- train: options ---------------------------------------------------------------------------

@pytest.mark.parametrize("option, value, needle", [
    ("--lr", "inf", "lr"),                              # trained to NaN with exit 0
    ("--lane-change-penalty", "nan", "lane_change_penalty"),  # NaN rewards, exit 0
    ("--workers", "0", "--workers"),                    # silently one process
    ("--processes", "-1", "--processes"),               # "-1 processes", exit 0
    ("--seeds-per-process", "0", "--seeds-per-process"),  # silently the default
    ("--max-minutes", "-1", "--max-minutes"),           # stopped at once, exit 0
    ("--max-minutes", "nan", "--max-minutes"),          # silently no limit
    ("--device", "foo", "--device 'foo'"),              # RuntimeError traceback
    ("--model-json", '{"graph": 5}', "graph"),          # TypeError traceback
    ("--seeds", "-1", "--seeds: seeds must be integers in [0, 2**63), got [-1]"),  # after writing files
    ("--seeds", "0,-3", "--seeds"),
    ("--seeds", str(2 ** 64), "--seeds"),               # torch.manual_seed overflow
])
def test_train_refuses_bad_options_before_any_work(data, tmp_path, capsys, option, value, needle):
    _error(capsys, _train(data, tmp_path / "out", option, value), needle)
    assert not (tmp_path / "out").exists()


def test_train_config_refuses_seeds_numpy_or_torch_cannot_take():
    from scene_decider.training import TrainConfig

    for seed in (-1, 2 ** 63, 1.5, True):
        with pytest.raises(ValueError, match="TrainConfig.seed must be an integer in"):
            TrainConfig(seed=seed)
    assert TrainConfig(seed=2 ** 63 - 1).seed == 2 ** 63 - 1


def test_train_refuses_a_file_for_a_directory(data, tmp_path, capsys):
    _error(capsys, _train(data / "manifest.json", tmp_path / "out"), "manifest.json", "not a directory")
    afile = tmp_path / "afile"
    afile.write_text("x")
    _error(capsys, _train(data, afile), "afile", "not a directory")


def test_train_refuses_a_dataset_with_nan_rewards(data, tmp_path, capsys):
    shard = data / "shard-00000.npz"
    arrays = dict(np.load(shard))
    arrays["speed_reward"][3] = np.nan
    np.savez(shard, **arrays)
    _error(capsys, _train(data, tmp_path / "out"), "shard-00000.npz", "speed_reward", "non-finite")


# ---- train: checkpoints -----------------------------------------------------------------------

@pytest.fixture
def trained(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train(data, out)) == 0
    capsys.readouterr()
    return out, out / "seed-0" / "checkpoint.pt"


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("touch ran-code",))


def _edit(path, fn):
    st = torch.load(path, weights_only=True)
    fn(st)
    torch.save(st, path)


@pytest.mark.parametrize("corrupt, needle", [
    (lambda p: p.write_bytes(b""), "cannot read checkpoint: EOFError (an empty or truncated file?)"),
    (lambda p: p.write_bytes(p.read_bytes()[:300]), "cannot read checkpoint"),
    (lambda p: torch.save([1, 2], p), "not a training checkpoint"),
    (lambda p: torch.save({"step": 3}, p), "not a training checkpoint (missing"),
    (lambda p: _edit(p, lambda st: st.pop("opt")), "missing ['opt']"),
    (lambda p: _edit(p, lambda st: st.update(step=-7)), "step"),
    (lambda p: _edit(p, lambda st: st.update(config="{bad")), "config"),
    (lambda p: _edit(p, lambda st: st["online"].update({k: torch.zeros(3, 3) for k in list(st["online"])[:1]})),
     "has shape (3, 3)"),
    (lambda p: _edit(p, lambda st: st["online"].update(extra=torch.zeros(2))), "do not fit the network"),
    (lambda p: _edit(p, lambda st: [t.fill_(float("nan")) for t in list(st["online"].values())[:1]]), "NaN"),
])
def test_a_broken_checkpoint_is_named_when_resuming(trained, capsys, corrupt, needle):
    out, ckpt = trained
    corrupt(ckpt)
    args = _train(out.parent / "data", out)
    args[args.index("--steps") + 1] = "4"
    _error(capsys, args, ckpt, needle)


def test_a_checkpoint_with_code_is_refused_without_running_it(trained, capsys, monkeypatch):
    out, ckpt = trained
    monkeypatch.chdir(out)
    torch.save({"x": _RunsCode()}, ckpt)
    args = _train(out.parent / "data", out)
    args[args.index("--steps") + 1] = "4"
    last = _error(capsys, args, ckpt, "not loaded", "posix.system")
    assert not (out / "ran-code").exists()
    assert "weights_only` set to `False`" not in last  # torch's advice to load it unrestricted is not passed on


# ---- evaluate ---------------------------------------------------------------------------------

def _evaluate(out, *extra):
    return ["evaluate", "--scenario", "highway", "--agent", "keep", "--n", "30", "--scenarios", "1",
            "--episode-steps", "1", "--workers", "1", "--out", str(out), *extra]


def test_evaluate_into_a_dataset_directory_leaves_it_alone(data, capsys):
    before = (data / "manifest.json").read_bytes()
    _error(capsys, _evaluate(data), "manifest.json", "not the manifest of an evaluation")
    assert (data / "manifest.json").read_bytes() == before  # was overwritten by the evaluation's manifest
    assert sorted(p.name for p in data.iterdir()) == ["manifest.json", "shard-00000.npz"]


@pytest.mark.parametrize("name, text, needle", [
    ("manifest.json", "[1]", "not a JSON object"),
    ("manifest.json", "{bad", "cannot read the manifest"),
    ("manifest.json", json.dumps({"kind": "experiment", "protocol": {"scenario": "highway"}}), "'experiment'"),
    ("partial.jsonl", '{"a": 1}\n', "line 1 is not a row of an evaluation"),
])
def test_evaluate_refuses_an_out_directory_with_other_content(tmp_path, capsys, name, text, needle):
    out = tmp_path / "ev"
    out.mkdir()
    (out / name).write_text(text)
    _error(capsys, _evaluate(out), name, needle)


def test_evaluate_refuses_bad_workers_and_a_file_as_out(tmp_path, capsys):
    _error(capsys, _evaluate(tmp_path / "ev", "--workers", "0"), "--workers")
    assert not (tmp_path / "ev").exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    _error(capsys, _evaluate(afile), "afile", "not a directory")


def test_gate_params_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "gate.yaml"
    bad.write_text("? [a, b]\n: {ros__parameters: {}}\n")
    _error(capsys, _evaluate(tmp_path / "ev", "--gate-params", str(bad)), "gate.yaml", "not YAML", "line 1")
    bad.write_bytes(b"\xff\xfe\x00")
    _error(capsys, _evaluate(tmp_path / "ev", "--gate-params", str(bad)), "gate.yaml", "not a text file")


# ---- report -----------------------------------------------------------------------------------

@pytest.fixture
def table(tmp_path):
    import pandas as pd
    from test_report import _rows

    from scene_decider.evaluation.results import write_table

    d = tmp_path / "table"
    d.mkdir()
    write_table(pd.DataFrame(_rows("deepsets", "highway", ["d1"], 8.0, np.random.default_rng(0), ns=(30,), k=2)),
                d / "results.csv")
    return d


def test_report_refuses_bad_output_paths_and_a_manifest_that_is_no_object(table, tmp_path, capsys):
    args = ["report", str(table), "--out", str(tmp_path / "rep" / "r.md"), "--figures", str(tmp_path / "rep" / "f")]
    (tmp_path / "outdir").mkdir()
    _error(capsys, args[:2] + ["--out", str(tmp_path / "outdir")] + args[4:], "outdir", "is a directory")
    afile = tmp_path / "afile"
    afile.write_text("x")
    _error(capsys, args[:4] + ["--figures", str(afile)], "afile", "not a directory")
    (table / "manifest.json").write_text("[1]")
    _error(capsys, args, "manifest.json", "JSON object")


# ---- experiment -------------------------------------------------------------------------------

def _experiment(data, storage, *extra):
    return ["experiment", "--dataset", str(data), "--scenario", "highway", "--storage", str(storage),
            "--dry-run", "--configs", "paper", "--name", "x", *extra]


@pytest.mark.parametrize("extra, needle", [
    (("--configs", "search", "--samples", "0"), "--samples"),  # 0 runs, exit 0
    (("--seeds", ""), "--seeds"),                              # 0 runs, exit 0
    (("--device", "foo"), "--device"),                         # traceback
    (("--num-cpus", "0"), "--num-cpus"),
    (("--cpus-per-trial", "nan"), "--cpus-per-trial"),
    (("--max-concurrent", "0"), "--max-concurrent"),
    (("--lane-change-penalty", "nan"), "lane_change_penalty"),
])
def test_experiment_refuses_bad_options(data, tmp_path, capsys, extra, needle):
    _error(capsys, _experiment(data, tmp_path / "exps", *extra), needle)
    assert not (tmp_path / "exps").exists()


def test_experiment_names_a_broken_spec_trials_table_or_dataset_file(data, tmp_path, capsys):
    spec = tmp_path / "exps" / "x" / "experiment.json"
    spec.parent.mkdir(parents=True)
    for text in ("{bad", "{}"):
        spec.write_text(text)
        _error(capsys, _experiment(data, tmp_path / "exps"), spec, "not the spec of an experiment")
    best = tmp_path / "best"
    best.mkdir()
    (best / "trials.csv").write_text("variant,sample,eval_mean_speed,model_config\ndeepsets,0,1.0,{bad}\n")
    _error(capsys, _experiment(data, tmp_path / "e2", "--configs", f"best:{best}", "--variants", "deepsets"),
           "trials.csv", "not JSON")
    (best / "trials.csv").write_text("")
    _error(capsys, _experiment(data, tmp_path / "e2", "--configs", f"best:{best}"), "trials.csv", "cannot read")
    args = _experiment(data / "manifest.json", tmp_path / "e3")
    del args[args.index("--scenario"):args.index("--scenario") + 2]
    _error(capsys, args, "manifest.json", "not a directory")


# ---- the valid path is unchanged ----------------------------------------------------------------

def test_valid_training_still_runs_and_resumes(data, tmp_path, capsys):
    out = tmp_path / "ok"
    assert main(_train(data, out, "--lane-change-penalty", "-0.1", "--max-minutes", "5")) == 0
    args = _train(data, out)
    args[args.index("--steps") + 1] = "4"
    assert main(args + ["--lane-change-penalty", "-0.1"]) == 0
    assert torch.load(out / "seed-0" / "checkpoint.pt", weights_only=True)["step"] == 4


def test_export_onnx_refuses_bad_tolerance_and_output_paths(tmp_path, capsys):
    policy = "scene_decider/policies/graph_q_highway"
    for bad in ("nan", "-1", "inf"):
        with pytest.raises(SystemExit) as exc:
            main(["export-onnx", policy, "--out", str(tmp_path / "q.onnx"), "--tolerance", bad])
        assert exc.value.code == 2 and "--tolerance must be a finite number >= 0" in capsys.readouterr().err
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out, needle in ((tmp_path, "a directory"), (blocker / "q.onnx", "its parent is not a directory")):
        with pytest.raises(SystemExit) as exc:
            main(["export-onnx", policy, "--out", str(out)])
        assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert not (tmp_path / "q.onnx").exists()
    assert main(["export-onnx", policy, "--out", str(tmp_path / "q.onnx"), "--tolerance", "0.001"]) == 0
    assert (tmp_path / "q.onnx").is_file()


def test_collect_refuses_a_file_or_a_path_under_one_as_out(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _error(capsys, ["collect", "--scenario", "highway", "--out", str(blocker), "--transitions", "10", "--no-progress"],
           "--out", "a file, not a dataset directory")
    _error(capsys, ["collect", "--scenario", "highway", "--out", str(blocker / "sub"), "--transitions", "10",
                    "--no-progress"], "cannot write the dataset", "Not a directory")
    assert blocker.read_text() == "x"
