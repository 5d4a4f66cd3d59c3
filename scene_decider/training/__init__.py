"""Offline clipped double-Q training (``scene-decider train``).

From Python::

    from scene_decider.training import TrainConfig, train, train_many
    from scene_decider.models import ModelConfig
    metrics = train("data/fast_lanes", TrainConfig(model=ModelConfig.paper("scene_sets"), steps=100_000),
                    out_dir="runs/ds-q/seed-0")   # saves runs/ds-q/seed-0/policy
"""
from scene_decider.training.config import TrainConfig
from scene_decider.training.parallel import train_many
from scene_decider.training.trainer import Trainer, train

__all__ = ["TrainConfig", "Trainer", "train", "train_many"]
