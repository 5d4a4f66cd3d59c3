"""`train` with several worker processes: Ctrl-C while they start, a worker that dies, a full disk.

Oracles: the exit status and the one-line messages docs/learning.md promises (130 and "interrupted" for
Ctrl-C, 2 and a line naming the file for a failed write), no traceback, no leftover ``.tmp``, and that the
parent returns at all (each run is a subprocess with a timeout: a parent waiting forever fails the test).
"""
import errno
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

import scene_decider.training.trainer as trainer_mod
from scene_decider.training.trainer import CHECKPOINT
from test_training import synthetic_dataset

TEST_DIR = Path(__file__).resolve().parent


def _train_cmd(data, out, steps="1000000", processes="2"):
    return [sys.executable, "-m", "scene_decider.cli", "train", "--dataset", str(data), "--arch", "deepsets",
            "--steps", steps, "--seeds", "0", "1", "--processes", processes, "--seeds-per-process", "1",
            "--out", str(out), "--no-progress", "--chunk-steps", "16", "--log-every", "10",
            "--checkpoint-every", "20"]


def _start(cmd, **kw):
    """A process group of its own with SIGINT at its default (as in an interactive terminal)."""
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)


def _finish(proc, timeout=60):
    """(returncode, stdout, stderr); the whole group is killed where it has not ended within ``timeout``."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"still running after {timeout} s (the parent waits forever?):\n{err[-3000:]}")
    return proc.returncode, out, err


def _workers(pid):
    """Pids of ``pid``'s spawned multiprocessing workers (not the resource tracker)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (d / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmdline:
            found.append(int(d.name))
    return found


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return synthetic_dataset(tmp_path_factory.mktemp("interrupt") / "data")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_ctrl_c_while_the_workers_start_is_one_line_and_130(data, tmp_path):
    """SIGINT to the group the moment both workers exist (they are importing torch): before, each died
    with a KeyboardInterrupt traceback and the parent waited forever."""
    proc = _start(_train_cmd(data, tmp_path / "run"))
    deadline = time.time() + 60
    while len(_workers(proc.pid)) < 2 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert len(_workers(proc.pid)) == 2, "the workers did not start"
    os.killpg(proc.pid, signal.SIGINT)
    rc, out, err = _finish(proc)
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "interrupted" in err
    assert [line for line in out.splitlines() if line.startswith("seed ")], out


def test_ctrl_c_after_start_up_still_checkpoints_every_worker(data, tmp_path):
    """The workers start with SIGINT blocked; the trainer's own handler (checkpoint, policy, 130) still works."""
    out = tmp_path / "run"
    proc = _start(_train_cmd(data, out))
    deadline = time.time() + 90
    while not all(list(out.glob(f"seed-{s}/tb/*")) for s in (0, 1)) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    rc, stdout, err = _finish(proc)
    assert rc == 130, err
    assert "Traceback" not in err and "interrupted" in err
    from scene_decider.policy import load
    for s in (0, 1):
        st = torch.load(out / f"seed-{s}" / CHECKPOINT, weights_only=True)
        assert 0 < st["step"] < 1_000_000
        assert load(out / f"seed-{s}" / "policy").metadata["steps"] == st["step"]
        assert f"seed {s}: {st['step']}/1000000 steps (interrupted)" in stdout


DIE_AT_START = """
import os, sys
sys.path.insert(0, {test_dir!r})
from scene_decider.models import ModelConfig
from scene_decider.training import TrainConfig
from scene_decider.training.layout import Layout
from scene_decider.training.parallel import TrainingError, _run_processes, plan_jobs

class DieOnLoad:  # unpickled in the worker before it runs: the worker exits at start, sending nothing
    def __reduce__(self):
        return (os._exit, (3,))

cfgs = [TrainConfig(model=ModelConfig.paper("deepsets"), seed=s, steps=1000000, batch_size=16, chunk_steps=16,
                    checkpoint_every=20, log_every=10) for s in (0, 1)]
jobs, layout = plan_jobs({data!r}, cfgs, [{out!r} + "/seed-0", {out!r} + "/seed-1"],
                         Layout(seeds_per_process=1, processes=2, threads=1, device="cpu"), progress=False)
jobs[1]["die"] = DieOnLoad()
try:
    list(_run_processes(jobs, 2, 0))
except TrainingError as exc:
    print("TrainingError:", exc)
"""


def test_a_worker_that_dies_at_start_is_an_error_not_a_hang(data, tmp_path):
    """One worker exits (status 3) before it sends anything: the parent stops the other and says so."""
    script = DIE_AT_START.format(test_dir=str(TEST_DIR), data=str(data), out=str(tmp_path / "run"))
    proc = _start([sys.executable, "-c", textwrap.dedent(script)])
    rc, out, err = _finish(proc)
    assert rc == 0, err
    assert "TrainingError: the training process of seed(s) 1 ended without a result (exit status 3" in out, out + err
    assert "Traceback" not in err, err


def test_a_full_disk_during_a_checkpoint_is_one_line_naming_the_file(data, tmp_path, capsys, monkeypatch):
    """The checkpoint write fails half way with ENOSPC: exit 2, one line with the file and the reason, no .tmp."""
    from scene_decider.cli import main

    def full_disk(path, data_):
        with open(path, "wb") as f:
            f.write(bytes(data_[: len(data_) // 2]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    # raising=False: before the fix the trainer had no such function and torch.save wrote the file itself
    monkeypatch.setattr(trainer_mod, "write_checkpoint_bytes", full_disk, raising=False)
    out = tmp_path / "run"
    rc = main(_train_cmd(data, out, steps="40", processes="1")[3:])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [line for line in err.splitlines() if "checkpoint" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(out / "seed-0" / CHECKPOINT) in lines[0] and "No space left on device" in lines[0], err
    assert not list(out.rglob("*.tmp")), list(out.rglob("*.tmp"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE")
def test_a_checkpoint_too_large_to_write_in_a_worker_is_one_line(data, tmp_path):
    """A real failed write in the worker processes: files are limited to 600 kB (RLIMIT_FSIZE; Python ignores
    SIGXFSZ, so the write fails with EFBIG), the checkpoint is ~1.1 MB, the policy ~0.3 MB."""
    import resource

    def limit():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))

    out = tmp_path / "run"
    proc = subprocess.Popen(_train_cmd(data, out, steps="40"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=limit)
    rc, _, err = _finish(proc)
    assert rc == 2, err
    lines = [line for line in err.splitlines() if "checkpoint" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"{out}/seed-" in lines[0] and "File too large" in lines[0], err
    assert not list(out.rglob("*.tmp")), list(out.rglob("*.tmp"))
