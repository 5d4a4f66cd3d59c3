"""The trainer refuses what would give a wrong run silently: another dataset on resume, a corrupted
optimizer state, a diverging loss, a second trainer in one output directory."""
import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from scene_decider.dataset import load_dataset, write_manifest
from scene_decider.models import ModelConfig
from scene_decider.training import TrainConfig, Trainer, train
from scene_decider.training.trainer import CHECKPOINT
from test_training import synthetic_dataset


def _cfg(**kw):
    base = dict(model=ModelConfig.paper("deepsets"), steps=20, batch_size=16, chunk_steps=16, checkpoint_every=10,
                log_every=5, lr=1e-3, tau=0.01)
    return TrainConfig(**(base | kw))


def _one_line_error(capsys):
    """The last stderr line (the error), after checking that stderr holds no traceback."""
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err, err
    return err.splitlines()[-1]


# ---- F3: resuming on another dataset ----------------------------------------------------------------
def _with_manifest(src, dst, **changes):
    import shutil

    shutil.copytree(src, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest.update(changes)
    write_manifest(dst, manifest)
    return dst


def test_resume_on_another_dataset_is_refused_naming_both(tmp_path, capsys):
    from scene_decider.cli import main

    data = synthetic_dataset(tmp_path / "data")
    run = tmp_path / "run"
    args = ["train", "--arch", "deepsets", "--steps", "10", "--checkpoint-every", "5", "--log-every", "5",
            "--chunk-steps", "16", "--out", str(run), "--no-progress", "--processes", "1"]
    assert main(args + ["--dataset", str(data)]) == 0
    capsys.readouterr()
    others = {
        "scenario": _with_manifest(data, tmp_path / "other_scenario", scenario="highway"),
        "feature scaling": _with_manifest(data, tmp_path / "other_scaling",
                                          feature_config={"d_max": 40.0, "length_scale": 10.0,
                                                          "unknown_distance_km": 1.0, "v_allowed": 10.0}),
        "scenes": synthetic_dataset(tmp_path / "other_scenes", seed=1),  # the same manifest, other scenes
    }
    for what, other in others.items():
        assert main(args[:4] + ["20"] + args[5:] + ["--dataset", str(other)]) == 2, what
        last = _one_line_error(capsys)
        assert "another dataset" in last and str(run / "seed-0" / CHECKPOINT) in last, what
        assert str(data) in last and str(other) in last, (what, last)
    # the dataset copied elsewhere is the same dataset; the run continues
    import shutil
    shutil.copytree(data, tmp_path / "moved")
    assert main(args[:4] + ["20"] + args[5:] + ["--dataset", str(tmp_path / "moved")]) == 0


def test_a_checkpoint_without_the_dataset_entry_resumes(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    Trainer(ds, _cfg(steps=10), tmp_path / "run").train(progress=False)
    path = tmp_path / "run" / CHECKPOINT
    st = torch.load(path, weights_only=True)
    assert json.loads(st["dataset"])["transitions"] == ds.num_transitions
    del st["dataset"], st["digest"]  # as a checkpoint written before both entries
    torch.save(st, path)
    assert Trainer(ds, _cfg(), tmp_path / "run").step == 10


# ---- F4: a corrupted optimizer state, a diverging loss ---------------------------------------------------
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_optimizer_state_is_refused_naming_the_file(tmp_path, value):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    Trainer(ds, _cfg(steps=10), tmp_path / "run").train(progress=False)
    path = tmp_path / "run" / CHECKPOINT
    st = torch.load(path, weights_only=True)
    first = next(iter(st["opt"]["state"].values()))
    first["exp_avg_sq"].view(-1)[3] = value
    torch.save(st, path)
    with pytest.raises(ValueError, match=r"checkpoint\.pt: checkpoint optimizer state exp_avg_sq .* NaN or infinite"):
        Trainer(ds, _cfg(), tmp_path / "run")


def test_non_finite_wall_time_is_refused(tmp_path):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    Trainer(ds, _cfg(steps=10), tmp_path / "run").train(progress=False)
    path = tmp_path / "run" / CHECKPOINT
    st = torch.load(path, weights_only=True)
    st["train_wall_s"] = math.nan
    torch.save(st, path)
    with pytest.raises(ValueError, match="train_wall_s"):
        Trainer(ds, _cfg(), tmp_path / "run")


@pytest.mark.parametrize("seeds", [["0"], ["0", "1"]])
def test_a_diverging_loss_stops_the_run_without_writing_it(tmp_path, capsys, seeds):
    from scene_decider.cli import main

    data = synthetic_dataset(tmp_path / "data")
    run = tmp_path / "run"
    # lr 1e25: the weights overflow float32 within a few steps (inf, then NaN losses)
    args = ["train", "--dataset", str(data), "--arch", "deepsets", "--steps", "40", "--lr", "1e25",
            "--checkpoint-every", "5", "--log-every", "5", "--chunk-steps", "16", "--out", str(run), "--no-progress",
            "--processes", "1", "--seeds", *seeds]
    assert main(args) == 2
    last = _one_line_error(capsys)
    assert "NaN or infinite" in last and "training stopped" in last, last
    for s in seeds:
        assert not (run / f"seed-{s}" / "policy").exists()
        assert not (run / f"seed-{s}" / "metrics.json").exists()
        if (run / f"seed-{s}" / CHECKPOINT).exists():  # a checkpoint written before, if any, is finite
            st = torch.load(run / f"seed-{s}" / CHECKPOINT, weights_only=True)
            assert all(torch.isfinite(t).all() for t in st["online"].values())


def test_a_finite_run_is_not_stopped(tmp_path):
    """The check does not fire on an ordinary run (it would stop every training)."""
    m = train(load_dataset(synthetic_dataset(tmp_path / "data")), _cfg(steps=30), tmp_path / "run", progress=False)
    assert m["steps"] == 30 and math.isfinite(m["final_loss"])


# ---- F5: one trainer per output directory -------------------------------------------------------------
def test_a_second_trainer_in_one_output_directory_is_refused(tmp_path, capsys):
    import fcntl

    from scene_decider.cli import main

    data = synthetic_dataset(tmp_path / "data")
    run = tmp_path / "run"
    run.mkdir()
    args = ["train", "--dataset", str(data), "--arch", "deepsets", "--steps", "10", "--out", str(run),
            "--no-progress", "--processes", "1", "--chunk-steps", "16"]
    with open(run / "train.lock", "a") as held:  # another trainer holds the directory
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "another trainer is running" in err[0] and str(run) in err[0]
        assert not (run / "command.json").exists() and not (run / "seed-0").exists()
    assert main(args) == 0  # released: trains
    assert main(args) == 0  # and its own lock is released when it ends


def test_two_train_commands_at_once_one_is_refused(tmp_path):
    data = synthetic_dataset(tmp_path / "data")
    cmd = [sys.executable, "-m", "scene_decider.cli", "train", "--dataset", str(data), "--arch", "deepsets",
           "--steps", "1000000", "--out", str(tmp_path / "run"), "--no-progress", "--processes", "1",
           "--chunk-steps", "16", "--log-every", "10"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 90
        while not list((tmp_path / "run").glob("seed-0/tb/*")) and time.time() < deadline:
            time.sleep(0.2)
        second = subprocess.run(cmd[:9] + ["10"] + cmd[10:], capture_output=True, text=True, timeout=90)
        assert second.returncode == 2
        assert "another trainer is running" in second.stderr and "Traceback" not in second.stderr
        assert first.poll() is None
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
