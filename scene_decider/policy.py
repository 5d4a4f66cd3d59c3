"""Saved policies: safetensors weights + a JSON config; ``load(path)`` gives a callable Policy.

A policy directory holds::

    policy.json          format/version, model config (models.ModelConfig), feature config
                         (features.FeatureConfig), feature ranges (features.FeatureRanges: the
                         training range of every feature), number of stacked Q-networks, free
                         metadata
    policy.safetensors   the online Q-networks' weights (no pickle: loading runs no code)

Feature ranges: the policy clips its input features into the range it was trained on
(:meth:`scene_decider.features.FeatureRanges.clip`; values in range pass unchanged), so a map's
lane ending 9 km ahead reads like the 1 km horizon of the training data. ``save`` records the
ranges it is given (``FeatureRanges.of_arrays`` of the training dataset) or, when given none, the
ranges derived for the SUMO scenario named in ``metadata['dataset']`` (the widest SUMO scenario,
Fast Lanes, when none is named), and says so in the ranges' ``source``. ``load`` of a file
without ranges (policies saved before ranges existed, such as the shipped ones) derives them the
same way from ``metadata['dataset']`` when that names a SUMO scenario and raises
:class:`PolicyError` otherwise: a policy whose training range is unknown is refused, not run.

``Policy(scene) -> (action, q_values)`` computes the features with
:func:`scene_decider.features.scene_features` (the code that built the training data), so what the
decider sees online is what the network saw offline. The Q-values are the mean of the two online
Q-networks of clipped double Q; the action is their argmax (0 keep, 1 left, 2 right).
``Policy.q_values(list of SceneFeatures)`` is the batched entry point for fast evaluation.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from scene_decider.atomic_write import write_atomically, write_text_atomically
from scene_decider.features import (CLIPPED_FEATURES, LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES, FeatureConfig,
                                    FeatureRangeError, FeatureRanges, SceneFeatures, scene_features,
                                    sumo_training_ranges)
from scene_decider.scene import Scene

FORMAT = "scene_decider.policy"
_CLIPPED_NAMES = frozenset(f"{g} {n}" for g, names in CLIPPED_FEATURES.items() for n in names)
VERSION = 1
CONFIG_FILE = "policy.json"
SUMO_SCENARIOS = ("highway", "fast_lanes")
WEIGHTS_FILE = "policy.safetensors"


class PolicyError(ValueError):
    """A policy file is missing, corrupt or does not match its config; the message names the file."""


def _paths(path: str | Path) -> tuple[Path, Path]:
    path = Path(path)
    directory = path.parent if path.name in (CONFIG_FILE, WEIGHTS_FILE) else path
    return directory / CONFIG_FILE, directory / WEIGHTS_FILE


def save(path: str | Path, model: nn.Module, model_config, feature_config: FeatureConfig = FeatureConfig(),
         metadata: dict | None = None, feature_ranges: FeatureRanges | None = None) -> Path:
    """Write ``model`` (built by ``models.build_model(model_config, n)``) to the directory ``path``.

    ``feature_ranges``: the training range of the features (``FeatureRanges.of_arrays`` of the
    dataset's arrays); None records the ranges derived for the SUMO scenario of
    ``metadata['dataset']`` (Fast Lanes when that names none). Files are written atomically
    (temporary name, then rename). Returns the directory.
    """
    from safetensors.torch import save_file

    cfg_path, w_path = _paths(path)
    cfg_path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    n = _num_nets(state)
    if feature_ranges is None:
        scenario = (metadata or {}).get("dataset")
        feature_ranges = sumo_training_ranges(scenario if scenario in SUMO_SCENARIOS else "fast_lanes",
                                              feature_config)
    doc = {"format": FORMAT, "version": VERSION, "model": model_config.to_dict(),
           "features": dataclasses.asdict(feature_config), "feature_ranges": feature_ranges.to_dict(),
           "num_nets": n, "q_reduction": "mean", "metadata": metadata or {}}
    write_atomically(w_path, lambda tmp: save_file(state, str(tmp), metadata={"format": FORMAT}))
    write_text_atomically(cfg_path, json.dumps(doc, indent=2, sort_keys=True))
    return cfg_path.parent


def _num_nets(state: dict) -> int:
    sizes = {v.shape[0] for k, v in state.items() if v.dim() >= 1 and not k.startswith("convs")}
    if len(sizes) != 1:
        raise PolicyError(f"cannot tell the number of stacked nets from parameter shapes {sorted(sizes)}")
    return sizes.pop()


class Policy:
    """A loaded policy: call it with a Scene, or ``q_values`` with feature arrays."""

    def __init__(self, model: nn.Module, model_config, feature_config: FeatureConfig, metadata: dict,
                 source: str = "<memory>", feature_ranges: FeatureRanges | None = None) -> None:
        self.model = model.eval()
        self.model_config = model_config
        self.feature_config = feature_config
        self.metadata = metadata
        self.source = source
        self.feature_ranges = feature_ranges or sumo_training_ranges("fast_lanes", feature_config)
        self.last_outside: dict[str, int] = {}
        #: "<group> <feature>" of every feature the network reads (what :meth:`read` reports)
        self._reads = frozenset([f"vehicle {n}" for n in VEHICLE_FEATURES[:model_config.vehicle_features]]
                                + [f"static {n}" for n in STATIC_FEATURES]
                                + ([f"lane {n}" for n in LANE_FEATURES] if model_config.uses_lanes else []))

    @torch.inference_mode()
    def q_values(self, features: Sequence[SceneFeatures]) -> np.ndarray:
        """Q-values [B, 3] (float32) of B states given as SceneFeatures (clipped to the training range)."""
        from scene_decider.models import prepare_features

        if len(features) == 0:
            return np.zeros((0, 3), np.float32)
        clip = self.feature_ranges.clip
        x = prepare_features([clip(f) for f in features], self.model_config, self.feature_config)
        return self.model(x).mean(0).numpy()

    def act(self, features: Sequence[SceneFeatures]) -> tuple[np.ndarray, np.ndarray]:
        """Greedy actions [B] (int64) and Q-values [B, 3] of B states."""
        q = self.q_values(features)
        return q.argmax(1).astype(np.int64), q

    def features(self, scene: Scene) -> SceneFeatures:
        """The scene's features as this policy reads them: ``scene_features``, clipped to the training range."""
        return self.feature_ranges.clip(scene_features(scene, self.feature_config))

    def read(self, scene: Scene) -> tuple[SceneFeatures, dict[str, int]]:
        """(:meth:`features`, how many values of each feature the network reads lay outside the training
        range: ``{"vehicle length": 1}`` for a value clipped into it, ``{"vehicle dl (not clipped)": 2}``
        for one the policy reads as it is (lane offsets beyond the training data's lanes); empty when
        none. A feature the network does not read, such as the length with 3 vehicle features or the
        lanes of Graph-Q, is not reported)."""
        raw = scene_features(scene, self.feature_config)
        outside = {(k if k in _CLIPPED_NAMES else f"{k} (not clipped)"): v
                   for k, v in self.feature_ranges.outside(raw, clipped_only=False).items() if k in self._reads}
        return self.feature_ranges.clip(raw), outside

    def __call__(self, scene: Scene) -> tuple[int, np.ndarray]:
        """(action, q_values[3]) for one scene: 0 keep, 1 left, 2 right.

        ``last_outside`` then holds the scene's values outside the training range (:meth:`read`): the
        decider reports them on /diagnostics.
        """
        f, self.last_outside = self.read(scene)
        a, q = self.act([f])
        return int(a[0]), q[0]

    def __repr__(self) -> str:
        return f"Policy(arch={self.model_config.arch!r}, source={self.source!r})"


def load(path: str | Path) -> Policy:
    """Load a policy directory (or its policy.json); raises PolicyError naming the bad file."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from scene_decider.models import ModelConfig, build_model

    cfg_path, w_path = _paths(path)
    try:
        doc = json.loads(cfg_path.read_text())
    except FileNotFoundError as exc:
        raise PolicyError(f"{cfg_path}: policy config not found") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyError(f"{cfg_path}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PolicyError(f"{cfg_path}: not a scene_decider policy (format field {doc.get('format') if isinstance(doc, dict) else None!r})")
    if doc.get("version") != VERSION:
        raise PolicyError(f"{cfg_path}: policy format version {doc.get('version')!r}, this code reads {VERSION}")
    try:
        model_config = ModelConfig.from_dict(doc["model"])
        fnames = {f.name for f in dataclasses.fields(FeatureConfig)}
        if set(doc["features"]) - fnames:
            raise ValueError(f"unknown feature field(s) {sorted(set(doc['features']) - fnames)}")
        feature_config = FeatureConfig(**doc["features"])
        n = int(doc["num_nets"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"{cfg_path}: invalid config: {exc!r}") from exc
    feature_ranges = _feature_ranges(doc, feature_config, cfg_path)
    try:
        state = load_file(str(w_path))
    except FileNotFoundError as exc:
        raise PolicyError(f"{w_path}: policy weights not found") from exc
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyError(f"{w_path}: cannot read safetensors weights: {exc}") from exc
    with torch.random.fork_rng(devices=[]):  # the initial values are overwritten: leave the caller's RNG alone
        torch.manual_seed(0)
        model = build_model(model_config, n)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise PolicyError(f"{w_path}: weights do not match the config in {cfg_path.name} "
                          f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape) or state[k].dtype != v.dtype:
            raise PolicyError(f"{w_path}: tensor {k} has shape {tuple(state[k].shape)} {state[k].dtype}, "
                              f"the config in {cfg_path.name} needs {tuple(v.shape)} {v.dtype}")
        if not torch.isfinite(state[k]).all():
            raise PolicyError(f"{w_path}: tensor {k} holds NaN or inf")
    model.load_state_dict(state)
    return Policy(model, model_config, feature_config, doc.get("metadata", {}), str(cfg_path.parent), feature_ranges)


def _feature_ranges(doc: dict, feature_config: FeatureConfig, cfg_path: Path) -> FeatureRanges:
    """The recorded feature ranges, or those derived for the SUMO dataset named in the metadata."""
    if "feature_ranges" in doc:
        try:
            return FeatureRanges.from_dict(doc["feature_ranges"])
        except FeatureRangeError as exc:
            raise PolicyError(f"{cfg_path}: invalid feature_ranges: {exc}") from exc
    metadata = doc.get("metadata") if isinstance(doc.get("metadata"), dict) else {}
    scenario = metadata.get("dataset")
    if scenario in SUMO_SCENARIOS:
        return sumo_training_ranges(scenario, feature_config)
    raise PolicyError(f"{cfg_path}: the training range of the features is unknown: no 'feature_ranges' and "
                      f"metadata.dataset is {scenario!r}, not a SUMO scenario {SUMO_SCENARIOS} to derive them "
                      f"from; save the policy again with policy.save(..., feature_ranges="
                      f"FeatureRanges.of_arrays(ds.veh, ds.lane, ds.static, source))")


def ranges_markdown(policy: Policy) -> str:
    """A model-card section listing the policy's feature ranges and which features are clipped."""
    doc = policy.feature_ranges.to_dict()
    lines = ["## Feature ranges (inputs are clipped to these)", "",
             f"Source: {doc['source'] or 'not stated'}. Clipped: " +
             ", ".join(f"{g} {'/'.join(n)}" for g, n in CLIPPED_FEATURES.items()) +
             "; lane offsets (dl) and 0/1 flags pass unclipped.", "",
             "| group | feature | lo | hi |", "|---|---|---|---|"]
    for group in ("vehicle", "lane", "static"):
        for name, (lo, hi) in doc[group].items():
            lines.append(f"| {group} | {name} | {lo:g} | {hi:g} |")
    return "\n".join(lines) + "\n"
