"""bench/matmul_bound.py replays exactly the matrix products of a real training step.

The bound it prints (#12, docs/learning.md "Against the goals") is only a bound if the recorded
products are all of the step's products: the FLOPs of the replay, counted by torch's own flop
counter, must equal those of the step itself (dense and sparse products, forward and backward).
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
