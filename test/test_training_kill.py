"""The trainer survives a hard kill at any point: the K checkpoints of a stacked process stay one set.

Oracle: the uninterrupted run of the same seeds (weights, Adam state, logged losses, TensorBoard
scalars). The kills are simulated deterministically at every write of a checkpoint round (the
trainer's own file writes raise a BaseException there, as SIGKILL leaves no chance to clean up), and
once for real (SIGKILL of `scene-decider train`, timed right after a seed's checkpoint was replaced).
"""
import dataclasses
import glob
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

import scene_decider.training.trainer as trainer_mod
from scene_decider.dataset import load_dataset
from scene_decider.models import ModelConfig
from scene_decider.training import TrainConfig, Trainer
from scene_decider.training.parallel import _groups
from scene_decider.training.trainer import CHECKPOINT, PREVIOUS
from test_training import synthetic_dataset

SEEDS = [0, 1, 2]


class Killed(BaseException):
    """What the simulated kill raises (not an Exception: nothing may catch it and write on)."""


def _cfg(steps=30):
    return TrainConfig(model=ModelConfig.paper("deepsets"), steps=steps, batch_size=16, chunk_steps=16,
                       checkpoint_every=10, log_every=5, lr=1e-3, tau=0.01)


def _tb(seed_dir):
    """TensorBoard scalars of a seed dir as TensorBoard shows them: {tag: {step: value}}.

    The event files are read in the order they were written (their first event's wall time: several
    files of one second may sort otherwise by name), and a session start at step p (a writer's
    ``purge_step``) drops what earlier files logged from step p on, as TensorBoard does."""
    from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader

    files = []
    for f in glob.glob(str(seed_dir / "tb" / "events.*")):
        events = list(LegacyEventFileLoader(f).Load())
        files.append((events[0].wall_time if events else 0.0, events))
    out: dict[str, dict[int, float]] = {}
    for _, events in sorted(files, key=lambda x: x[0]):
        for e in events:
            if e.HasField("session_log") and e.session_log.status == e.session_log.START:
                for series in out.values():
                    for step in [k for k in series if k >= e.step]:
                        del series[step]
            for v in e.summary.value:
                if v.tag != "train/steps_per_s":
                    out.setdefault(v.tag, {})[e.step] = v.simple_value
    return out


def _state(path):
    st = torch.load(path, weights_only=True)
    skip = ("train_wall_s", "group", "dataset", "torch_rng", "digest")
    return {k: v for k, v in st.items() if k not in skip}


def _assert_same(a, b, where=""):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, str) and where.endswith("last_log"):
        ja, jb = json.loads(a), json.loads(b)
        ja.pop("steps_per_s", None)
        jb.pop("steps_per_s", None)
        assert ja == jb, where
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def _assert_runs_equal(ref, run, seeds):
    for s in seeds:
        a, b = ref / f"seed-{s}", run / f"seed-{s}"
        _assert_same(_state(a / CHECKPOINT), _state(b / CHECKPOINT), f"seed {s}")
        tb_a, tb_b = _tb(a), _tb(b)
        assert set(tb_a) == set(tb_b)
        for tag in tb_a:
            assert tb_a[tag] == tb_b[tag], (s, tag)
        for name in ("final_loss", "final_mean_q", "steps"):
            ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
            assert ma[name] == mb[name], (s, name)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return synthetic_dataset(tmp_path_factory.mktemp("kill") / "data")


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    trainer_mod.train_seeds(data, _cfg(), SEEDS, trainer_mod.seed_dirs(out, SEEDS), progress=False)
    return out


def _kill_at(monkeypatch, n):
    """Raise Killed just before the n-th file operation of the checkpoint rounds (0-based)."""
    count = {"i": 0}

    def wrap(fn):
        def inner(*a, **kw):
            if count["i"] == n:
                raise Killed(n)
            count["i"] += 1
            return fn(*a, **kw)
        return inner

    monkeypatch.setattr(trainer_mod, "write_atomically", wrap(trainer_mod.write_atomically))
    monkeypatch.setattr(trainer_mod, "keep_previous", wrap(trainer_mod.keep_previous))
    return count


def _run(data, out, steps=None):
    cfg = _cfg() if steps is None else dataclasses.replace(_cfg(), steps=steps)
    return trainer_mod.train_seeds(data, cfg, SEEDS, trainer_mod.seed_dirs(out, SEEDS), progress=False)


# the file operations of the checkpoint rounds: round 1 (step 10) writes seeds 0-2 (ops 0-2); round 2
# (step 20) keeps each seed's previous checkpoint, then writes it (ops 3-8: keep 0, write 0, keep 1, ...);
# round 3 (step 30, the end) likewise (ops 9-14). A kill just before each op of rounds 1-2 and a few of 3.
KILL_POINTS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 13, 14]


@pytest.mark.parametrize("n", KILL_POINTS)
def test_a_kill_at_any_write_of_a_stacked_checkpoint_set_resumes_exactly(data, reference, tmp_path, monkeypatch, n):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        _kill_at(m, n)
        with pytest.raises(Killed):
            _run(data, out)
    steps = [trainer_mod.read_checkpoint_step(out / f"seed-{s}") for s in SEEDS]
    # the seeds may stand at different steps now (that is the case under test) but train as one set
    assert len(_groups([dataclasses.replace(_cfg(), seed=s) for s in SEEDS], [out / f"seed-{s}" for s in SEEDS])) == 1
    tr = Trainer(load_dataset(data), _cfg(), seeds=SEEDS, out_dirs=trainer_mod.seed_dirs(out, SEEDS))
    assert tr.step == min(steps)
    del tr
    _run(data, out)
    _assert_runs_equal(reference, out, SEEDS)


@pytest.mark.parametrize("first, second", [(5, 5), (7, 1)])
def test_two_kills_in_a_row_resume_exactly(data, reference, tmp_path, monkeypatch, first, second):
    """A second kill in the round that repeats the one a kill interrupted (a seed is then still ahead)."""
    out = tmp_path / "run"
    for n in (first, second):
        with monkeypatch.context() as m:
            _kill_at(m, n)
            with pytest.raises(Killed):
                _run(data, out)
    _run(data, out)
    _assert_runs_equal(reference, out, SEEDS)


def test_a_checkpoint_set_of_the_previous_format_resumes(data, reference, tmp_path):
    """Checkpoints written before the group / dataset entries (all at one step) resume as before."""
    out = tmp_path / "run"
    _run(data, out, steps=20)
    for s in SEEDS:
        p = out / f"seed-{s}" / CHECKPOINT
        st = torch.load(p, weights_only=True)
        del st["group"], st["dataset"], st["digest"]
        torch.save(st, p)
        (out / f"seed-{s}" / PREVIOUS).unlink()
    _run(data, out)
    _assert_runs_equal(reference, out, SEEDS)


def test_seeds_of_different_runs_at_different_steps_are_still_refused(data, tmp_path):
    """A checkpoint ahead that was not written by this very set is no kill's leftover: refused as before."""
    out = tmp_path / "run"
    trainer_mod.train_seeds(data, _cfg(20), [0, 1], trainer_mod.seed_dirs(out, [0, 1]), progress=False)
    trainer_mod.train_seeds(data, _cfg(10), [2], trainer_mod.seed_dirs(out, [2]), progress=False)
    with pytest.raises(ValueError, match="different steps"):
        Trainer(load_dataset(data), _cfg(), seeds=SEEDS, out_dirs=trainer_mod.seed_dirs(out, SEEDS))


def test_real_sigkill_loop_of_a_stacked_train_command_resumes_exactly(data, tmp_path):
    """SIGKILL of `scene-decider train` (2 seeds stacked) right after seed 0's checkpoint is replaced."""
    seeds = [0, 1]
    cmd = [sys.executable, "-m", "scene_decider.cli", "train", "--dataset", str(data), "--arch", "deepsets",
           "--steps", "800", "--seeds", "0", "1", "--processes", "1", "--seeds-per-process", "2",
           "--checkpoint-every", "50", "--log-every", "25", "--chunk-steps", "16", "--batch-size", "16",
           "--lr", "1e-3", "--tau", "0.01", "--no-progress"]
    ref, run = tmp_path / "ref", tmp_path / "run"
    assert subprocess.run(cmd + ["--out", str(ref)], capture_output=True, timeout=120).returncode == 0
    ckpt0 = run / "seed-0" / CHECKPOINT
    split = 0
    for _ in range(2):
        proc = subprocess.Popen(cmd + ["--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        before = ckpt0.stat().st_ino if ckpt0.exists() else None
        deadline = time.time() + 60
        while proc.poll() is None and time.time() < deadline:
            try:
                ino = ckpt0.stat().st_ino
            except FileNotFoundError:
                ino = None
            if ino is not None and ino != before:  # seed 0's new checkpoint is in place: kill before seed 1's
                os.killpg(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.0002)
        proc.wait(timeout=60)
        steps = {trainer_mod.read_checkpoint_step(run / f"seed-{s}") for s in seeds}
        split += len(steps) > 1
    done = subprocess.run(cmd + ["--out", str(run)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    print(f"kills that left the seeds at different steps: {split} of 2")
    _assert_runs_equal(ref, run, seeds)
    assert not glob.glob(str(run / "seed-*" / "*.tmp"))
