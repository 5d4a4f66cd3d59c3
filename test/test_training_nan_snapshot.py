"""A run whose weights become NaN between two logs writes no snapshot policy with them (review s10 M3: the
snapshot was written before the finiteness check) and does not claim a checkpoint that does not exist."""
from __future__ import annotations

import dataclasses

import pytest
import torch

import scene_decider.training.trainer as tm
from test_training import synthetic_dataset
from test_training_kill import _cfg


def test_no_snapshot_with_nan_weights(tmp_path, monkeypatch):
    data = synthetic_dataset(tmp_path / "data")
    real = tm.Trainer.update

    def update(self, *args, **kwargs):
        out = real(self, *args, **kwargs)
        if self.step >= 2:  # the weights become NaN in the third update
            with torch.no_grad():
                for p in self.online.parameters():
                    p.fill_(float("nan"))
        return out

    monkeypatch.setattr(tm.Trainer, "update", update)
    cfg = dataclasses.replace(_cfg(30), log_every=10, checkpoint_every=10)
    with pytest.raises(tm.TrainingDiverged) as err:
        tm.train_seeds(data, cfg, [0], tm.seed_dirs(tmp_path / "run", [0]), progress=False, snapshot_every=4)
    assert "by step 4" in str(err.value) and "is kept" not in str(err.value)  # no checkpoint was written yet
    assert not (tmp_path / "run" / "seed-0" / "snapshots").exists() or not any(
        (tmp_path / "run" / "seed-0" / "snapshots").iterdir())
