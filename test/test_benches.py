"""The benches of #12 measure what they say.

bench/matmul_bound.py replays exactly the matrix products of a real training step: the bound it
prints (docs/learning.md "Against the goals") is only a bound if the recorded products are all of the
step's products, so the FLOPs of the replay, counted by torch's own flop counter, must equal those of
the step itself (dense and sparse products, forward and backward). bench/train_device.py runs.
"""
import sys
from pathlib import Path

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from scene_decider.dataset import load_dataset
from scene_decider.models import ModelConfig
from scene_decider.training import TrainConfig, Trainer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from matmul_bound import capture  # noqa: E402
import train_device  # noqa: E402
from test_training import synthetic_dataset  # noqa: E402


@pytest.mark.parametrize("arch", ["deepsets", "scene_graphs"])
def test_replay_has_the_steps_flops(tmp_path, arch):
    ds = load_dataset(synthetic_dataset(tmp_path / "data"))
    tr = Trainer(ds, TrainConfig(model=ModelConfig.paper(arch), batch_size=16, chunk_steps=4, threads=1))
    with FlopCounterMode(display=False) as step_flops:
        steps = capture(tr, 0, 3)
    assert len(steps) == 3 and all(steps)
    with FlopCounterMode(display=False) as replay_flops, torch.no_grad():
        for calls in steps:
            for func, args, kwargs in calls:
                func(*args, **kwargs)
    assert step_flops.get_total_flops() > 0
    assert replay_flops.get_total_flops() == step_flops.get_total_flops()


def test_train_device_runs_the_k_seed_trainer_and_refuses_a_missing_gpu(capsys):
    """bench/train_device.py (the GPU measurement, prepared for a task lent a GPU) runs the same code path
    on the CPU here and prints one row per (arch, K); a CUDA device that is not there is a one-line error."""
    assert train_device.main(["--device", "cpu", "--archs", "scene_graphs", "--seeds", "1", "2",
                              "--seconds", "0.2"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| scene_graphs |")]
    assert [r.split("|")[2].strip() for r in rows] == ["1", "2"]
    assert all(float(r.split("|")[3].replace(",", "")) > 0 for r in rows)
    for bad in (["--seeds", "0"], ["--seconds", "nan"], ["--seconds", "-1"]):  # one-line errors, nothing run
        assert train_device.main(["--device", "cpu", *bad]) == 2
        assert "must be positive" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert train_device.main(["--device", "cuda"]) == 2
        assert "no CUDA device" in capsys.readouterr().err
