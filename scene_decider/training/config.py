"""Typed configuration of one offline clipped double-Q training run."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from scene_decider.models.config import ModelConfig


@dataclass(frozen=True)
class TrainConfig:
    """One run: network, optimization and data sampling (method.md, Learning)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = 1_250_000  # optimization steps
    batch_size: int = 64  # transitions per minibatch
    lr: float = 1e-4  # Adam learning rate
    tau: float = 1e-4  # soft target update theta' <- tau theta + (1 - tau) theta'
    gamma: float = 0.99  # discount per decision (2 s)
    lane_change_penalty: float = 0.05  # p_lc subtracted from the reward of a requested lane change
    seed: int = 0  # network initialization and minibatch sampling
    chunk_steps: int = 256  # minibatches prepared (gathered + graphs built) in one vectorized pass
    checkpoint_every: int = 25_000  # steps between checkpoints (and at the end)
    log_every: int = 1_000  # steps between TensorBoard scalars / log lines
    threads: int = 1  # torch intra-op threads of this run

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "chunk_steps", "checkpoint_every", "log_every", "threads"):
            if getattr(self, name) <= 0 if name != "steps" else getattr(self, name) < 0:
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError("TrainConfig.gamma must be in [0, 1)")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError("TrainConfig.tau must be in (0, 1]")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        model = ModelConfig.from_dict(d.pop("model"))
        names = {f.name for f in dataclasses.fields(cls)}
        if set(d) - names:
            raise ValueError(f"TrainConfig: unknown field(s) {sorted(set(d) - names)}")
        return cls(model=model, **d)
