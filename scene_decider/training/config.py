"""Typed configuration of one offline clipped double-Q training run, and the CLI options derived from it."""
from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
from dataclasses import dataclass, field

from scene_decider.dataclass_dict import from_dict
from scene_decider.models.config import ModelConfig


def _f(default, help: str):
    return field(default=default, metadata={"help": help})


#: seeds are integers in [0, MAX_SEED): numpy's seed streams take no negative seed, torch.manual_seed none >= 2**64
MAX_SEED = 2 ** 63


def valid_seed(seed) -> bool:
    """An integer (not bool) in [0, MAX_SEED): what TrainConfig.seed and `train --seeds` accept."""
    return not isinstance(seed, bool) and isinstance(seed, numbers.Integral) and 0 <= seed < MAX_SEED


@dataclass(frozen=True)
class TrainConfig:
    """One run: network, optimization and data sampling (method.md, Learning)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = _f(1_250_000, "optimization steps (the paper's 1.25M; the shipped policies' budgets and training "
                               "times are in scene_decider/policies/*/MODEL_CARD.md)")
    batch_size: int = _f(64, "transitions per minibatch")
    lr: float = _f(1e-4, "Adam learning rate")
    tau: float = _f(1e-4, "soft target update theta' <- tau theta + (1 - tau) theta' (the paper's 1e-4; "
                          "the shipped policies used 1e-3 with their shorter budget)")
    gamma: float = _f(0.99, "discount per decision (2 s)")
    lane_change_penalty: float = _f(0.05, "p_lc subtracted from the reward of a requested lane change")
    seed: int = _f(0, "network initialization and minibatch sampling")
    chunk_steps: int = _f(256, "minibatches prepared (gathered + graphs built) in one vectorized pass")
    checkpoint_every: int = _f(25_000, "steps between checkpoints (and at the end)")
    log_every: int = _f(1_000, "steps between TensorBoard scalars / log lines")
    threads: int = _f(1, "torch intra-op threads per process")

    def __post_init__(self) -> None:
        if not valid_seed(self.seed):
            raise ValueError(f"TrainConfig.seed must be an integer in [0, 2**63), got {self.seed!r}")
        for name in ("batch_size", "chunk_steps", "checkpoint_every", "log_every", "threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)}")
        if self.steps < 0:
            raise ValueError(f"TrainConfig.steps must be >= 0, got {self.steps}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError("TrainConfig.gamma must be in [0, 1)")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError("TrainConfig.tau must be in (0, 1]")
        if not (self.lr > 0.0 and math.isfinite(self.lr)):
            raise ValueError(f"TrainConfig.lr must be a finite number > 0, got {self.lr}")
        if not math.isfinite(self.lane_change_penalty):
            raise ValueError(f"TrainConfig.lane_change_penalty must be a finite number, got {self.lane_change_penalty}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """Inverse of to_dict; unknown keys raise ValueError (scene_decider.dataclass_dict)."""
        return from_dict(cls, d)


#: config fields added after experiments and checkpoints were first written, with the value every older
#: file meant: ``with_added_fields`` fills exactly these into a stored TrainConfig dict, nothing else
ADDED_FIELDS: dict[tuple[str, ...], object] = {("model", "all_lanes"): False}  # 2026-12-15


def with_added_fields(stored: dict) -> dict:
    """A copy of a stored TrainConfig dict (experiment.json, checkpoint) with the ADDED_FIELDS it lacks, so
    that a file written before a field existed compares equal to the same config now; any other
    difference stays a difference."""
    import copy

    out = copy.deepcopy(stored)
    for path, value in ADDED_FIELDS.items():
        node = out
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict) and path[-1] not in node:
            node[path[-1]] = value
    return out


#: TrainConfig fields that are not command-line options of their own (--arch/--model-json, --seeds)
NOT_OPTIONS = ("model", "seed")


def add_train_config_arguments(parser: argparse.ArgumentParser, exclude: tuple[str, ...] = ()) -> None:
    """One ``--field-name`` option per TrainConfig field (type, default and help from the dataclass)."""
    for f in dataclasses.fields(TrainConfig):
        if f.name in NOT_OPTIONS or f.name in exclude:
            continue
        kind = {"int": int, "float": float}[f.type if isinstance(f.type, str) else f.type.__name__]
        parser.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=kind, default=f.default,
                            help=f.metadata.get("help", ""))


def train_config_kwargs(ns: argparse.Namespace, exclude: tuple[str, ...] = ()) -> dict:
    """The TrainConfig fields set by :func:`add_train_config_arguments` options."""
    return {f.name: getattr(ns, f.name) for f in dataclasses.fields(TrainConfig)
            if f.name not in NOT_OPTIONS and f.name not in exclude and hasattr(ns, f.name)}


def parse_int_list(text: str | list[str]) -> tuple[int, ...]:
    """``"0..9"``, ``"0,1,5"``, ``"0..2,7"`` or a list of such tokens -> the integers, in order."""
    tokens = text if isinstance(text, (list, tuple)) else [text]
    out: list[int] = []
    for token in tokens:
        for part in str(token).split(","):
            part = part.strip()
            try:
                if ".." in part:
                    a, b = part.split("..")
                    if int(b) < int(a):
                        raise ValueError
                    out.extend(range(int(a), int(b) + 1))
                elif part:
                    out.append(int(part))
            except ValueError:
                raise ValueError(f"not an integer list: {token!r} (use e.g. 0..9 or 0,1,2)") from None
    return tuple(out)
