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

Input checks: a scene given to ``Policy(scene)``, :meth:`Policy.read` or :meth:`Policy.features` is
checked with :func:`scene_decider.scene.validate_scene` (NaN or infinite numbers, speeds < 0, a
desired speed of 0, unknown classes, ...): a bad one raises SceneValidationError (a ValueError)
naming the field, never NaN Q-values or a decision; a non-Scene raises TypeError. The object-count
limit of validate_scene is a resource guard of the nodes and is not applied here. A caller that has
validated the scene itself passes ``validated=True`` (the decider, whose
:mod:`scene_decider.nodes.convert` validates every scene it builds), so the check runs once.
``q_values``/``act`` refuse an element that is not a SceneFeatures of finite float arrays of the
right shapes (TypeError/ValueError naming its index).
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import typing
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from scene_decider.atomic_write import write_atomically, write_text_atomically
from scene_decider.features import (CLIPPED_FEATURES, LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES, FeatureConfig,
                                    FeatureRangeError, FeatureRanges, SceneFeatures, is_finite_number, scene_features,
                                    sumo_training_ranges)
from scene_decider.scene import Scene, validate_scene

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
    from safetensors.torch import save as safetensors_bytes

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
    data = safetensors_bytes(state, metadata={"format": FORMAT})  # in memory: a failed write is an OSError
    try:
        write_atomically(w_path, lambda tmp: tmp.write_bytes(data))
        write_text_atomically(cfg_path, json.dumps(doc, indent=2, sort_keys=True))
    except OSError as exc:  # e.g. a full disk: one line naming the file, no temporary file left
        for f in (w_path, cfg_path):
            f.with_name(f.name + ".tmp").unlink(missing_ok=True)
        raise OSError(exc.errno, f"{cfg_path.parent}: cannot write the policy: {exc.strerror or exc}") from None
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

    def q_values(self, features: Sequence[SceneFeatures]) -> np.ndarray:
        """Q-values [B, 3] (float32) of B states given as SceneFeatures (clipped to the training range).

        TypeError/ValueError naming the element unless each is a SceneFeatures of finite arrays
        (vehicles [K, 4], lanes [L, 4], static [3])."""
        _check_features(features)
        return self._q_values(features)

    @torch.inference_mode()
    def _q_values(self, features: Sequence[SceneFeatures]) -> np.ndarray:
        from scene_decider.models import prepare_features

        if len(features) == 0:
            return np.zeros((0, 3), np.float32)
        clip = self.feature_ranges.clip
        x = prepare_features([clip(f) for f in features], self.model_config, self.feature_config)
        return self.model(x).mean(0).numpy()

    def act(self, features: Sequence[SceneFeatures]) -> tuple[np.ndarray, np.ndarray]:
        """Greedy actions [B] (int64) and Q-values [B, 3] of B states (checked as in :meth:`q_values`)."""
        q = self.q_values(features)
        return q.argmax(1).astype(np.int64), q

    def features(self, scene: Scene, *, validated: bool = False) -> SceneFeatures:
        """The scene's features as this policy reads them: ``scene_features``, clipped to the training range.

        The scene is checked first (module docstring, "Input checks") unless ``validated``."""
        if not validated:
            check_scene(scene)
        return self.feature_ranges.clip(scene_features(scene, self.feature_config))

    def read(self, scene: Scene, *, validated: bool = False) -> tuple[SceneFeatures, dict[str, int]]:
        """(:meth:`features`, how many values of each feature the network reads lay outside the training
        range: ``{"vehicle length": 1}`` for a value clipped into it, ``{"vehicle dl (not clipped)": 2}``
        for one the policy reads as it is (lane offsets beyond the training data's lanes); empty when
        none. A feature the network does not read, such as the length with 3 vehicle features or the
        lanes of Graph-Q, is not reported). A Deep Sets network with fixed lane slots (closest_lanes,
        all_lanes) also reports the lanes it cannot see, with no slot for their offset:
        ``{"lane (no fixed slot: not seen)": 2}``. The scene is checked first (module docstring, "Input
        checks") unless ``validated``: the caller has run ``validate_scene`` on it."""
        from scene_decider.models.inputs import fixed_lane_offsets

        if not validated:
            check_scene(scene)
        raw = scene_features(scene, self.feature_config)
        outside = {(k if k in _CLIPPED_NAMES else f"{k} (not clipped)"): v
                   for k, v in self.feature_ranges.outside(raw, clipped_only=False).items() if k in self._reads}
        slots = fixed_lane_offsets(self.model_config)
        if slots and len(raw.lanes):
            unseen = int((~np.isin(np.rint(raw.lanes[:, 3]), slots)).sum())
            if unseen:
                outside["lane (no fixed slot: not seen)"] = unseen
        return self.feature_ranges.clip(raw), outside

    def __call__(self, scene: Scene, *, validated: bool = False) -> tuple[int, np.ndarray]:
        """(action, q_values[3]) for one scene: 0 keep, 1 left, 2 right.

        A scene that fails ``validate_scene`` raises SceneValidationError naming the field, a
        non-Scene TypeError; ``validated=True`` skips that check for a caller that has made it (the
        decider). ``last_outside`` then holds the scene's values outside the training range
        (:meth:`read`): the decider reports them on /diagnostics.
        """
        f, self.last_outside = self.read(scene, validated=validated)
        q = self._q_values([f])
        return int(q[0].argmax()), q[0]

    def __repr__(self) -> str:
        return f"Policy(arch={self.model_config.arch!r}, source={self.source!r})"


def check_scene(scene) -> None:
    """TypeError unless ``scene`` is a Scene; SceneValidationError (a ValueError) naming the first bad field
    otherwise (:func:`scene_decider.scene.validate_scene`, without its object-count limit)."""
    if not isinstance(scene, Scene):
        raise TypeError(f"a policy takes a scene_decider.scene.Scene, got {type(scene).__name__}")
    validate_scene(scene, max_objects=sys.maxsize)


#: the arrays of SceneFeatures: name -> number of columns (None: a vector of len(STATIC_FEATURES))
_FEATURE_COLUMNS = {"vehicles": len(VEHICLE_FEATURES), "lanes": len(LANE_FEATURES), "static": None}


def _check_features(features) -> None:
    """TypeError/ValueError naming the element unless ``features`` is a sequence of SceneFeatures of finite
    float arrays: vehicles [K, 4], lanes [L, 4], static [3]."""
    if isinstance(features, SceneFeatures) or not isinstance(features, Sequence):
        raise TypeError(f"q_values/act take a list of SceneFeatures, got {type(features).__name__} "
                        f"(one scene: policy(scene))")
    for i, f in enumerate(features):
        if not isinstance(f, SceneFeatures):
            hint = " (a Scene: use policy(scene) or policy.features(scene))" if isinstance(f, Scene) else ""
            raise TypeError(f"features[{i}] must be a SceneFeatures, got {type(f).__name__}{hint}")
        for name, cols in _FEATURE_COLUMNS.items():
            a = getattr(f, name)
            shape = (len(STATIC_FEATURES),) if cols is None else (None, cols)
            if (not isinstance(a, np.ndarray) or a.ndim != len(shape) or a.dtype.kind != "f"
                    or any(w is not None and w != n for w, n in zip(shape, a.shape))):
                want = f"[{len(STATIC_FEATURES)}]" if cols is None else f"[N, {cols}]"
                got = f"{a.dtype} {list(a.shape)}" if isinstance(a, np.ndarray) else type(a).__name__
                raise ValueError(f"features[{i}].{name} must be a float array {want}, got {got}")
            if not np.isfinite(a).all():
                raise ValueError(f"features[{i}].{name} holds NaN or infinite values")


#: the top-level keys of policy.json (what ``save`` writes); any other key is refused
CONFIG_KEYS = frozenset({"format", "version", "model", "features", "feature_ranges", "num_nets", "q_reduction",
                         "metadata"})
#: how the stacked nets' Q-values are combined: ``Policy.q_values`` (and the ONNX export) take their mean
Q_REDUCTIONS = ("mean",)


def load(path: str | Path) -> Policy:
    """Load a policy directory (or its policy.json); raises PolicyError naming the bad file and the reason.

    Model files are only read, never executed (JSON + safetensors). Refused, naming policy.json: a
    file that cannot be read (missing, a directory, no permission) or is not JSON; a ``format``
    other than ``scene_decider.policy``; a ``version`` that is not the integer 1; a top-level key
    outside :data:`CONFIG_KEYS`; a ``model`` or ``features`` entry of the wrong JSON type (an int
    field takes an integer, not 2.9, "2" or true; a float field a finite number; a bool field
    true/false; a nested config an object) or an unknown key; FeatureConfig values that are not
    finite and > 0; a graph ``min_distance`` or ``ego_length`` that is not finite and > 0; a
    ``num_nets`` that is not an integer >= 1; a ``q_reduction`` other than "mean"; ``metadata``
    that is not an object; bad ``feature_ranges`` (unknown keys, a range that is not two numbers,
    lo > hi). Refused, naming policy.safetensors: a missing or unreadable file, tensors missing,
    extra or of another shape than the config needs (compared with the file's header before the
    model is built, so a config asking for huge layers allocates nothing), another dtype, NaN or
    inf. Finally the policy must answer the probe scenes (``deployed_policy.probe_scenes``: one
    without vehicles, two with traffic) with finite Q-values.

    Missing keys take defaults: ``model``/``features`` fields those of ModelConfig/FeatureConfig,
    ``q_reduction`` "mean", ``metadata`` {}; ``feature_ranges`` are derived for the SUMO scenario of
    ``metadata['dataset']`` (refused when that names none). ``format``, ``version``, ``model``,
    ``features`` and ``num_nets`` are required.
    """
    from scene_decider.models import build_model

    if not isinstance(path, (str, os.PathLike)):
        raise PolicyError(f"policy path must be a str or os.PathLike (a policy directory or its {CONFIG_FILE}), "
                          f"got {type(path).__name__} {path!r}")
    cfg_path, w_path = _paths(path)
    given = Path(path)
    if given.is_file() and given.name not in (CONFIG_FILE, WEIGHTS_FILE):
        raise PolicyError(f"{given}: a file, not a policy directory (with {CONFIG_FILE} and {WEIGHTS_FILE}) "
                          f"or its {CONFIG_FILE}")
    doc = _read_config(cfg_path)
    try:
        model_config, feature_config, n = _parse_config(doc)
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
        raise PolicyError(f"{cfg_path}: invalid config: {exc}") from exc
    feature_ranges = _feature_ranges(doc, feature_config, cfg_path)
    try:  # the shapes the config needs, without allocating them (meta tensors have no storage)
        with torch.device("meta"):
            expected = {k: (tuple(v.shape), v.dtype) for k, v in build_model(model_config, n).state_dict().items()}
    except Exception as exc:  # whatever a malformed config makes the constructors raise
        raise PolicyError(f"{cfg_path}: the model config cannot be built: {exc!r}") from exc
    state = _read_weights(w_path, cfg_path, expected)
    with torch.random.fork_rng(devices=[]):  # the initial values are overwritten: leave the caller's RNG alone
        torch.manual_seed(0)
        model = build_model(model_config, n)
    model.load_state_dict(state)
    metadata = doc.get("metadata", {})
    pol = Policy(model, model_config, feature_config, metadata, str(cfg_path.parent), feature_ranges)
    _probe(pol, cfg_path, w_path)
    return pol


def _read_config(cfg_path: Path) -> dict:
    """policy.json as a dict with the right format and version; PolicyError naming it otherwise."""
    try:
        text = cfg_path.read_text()
    except FileNotFoundError as exc:
        raise PolicyError(f"{cfg_path}: policy config not found") from exc
    except UnicodeDecodeError as exc:
        raise PolicyError(f"{cfg_path}: not valid JSON: {exc}") from exc
    except OSError as exc:  # a directory, no permission, a path through a file, I/O errors
        raise PolicyError(f"{cfg_path}: cannot read the policy config: {exc.strerror or exc}") from exc
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise PolicyError(f"{cfg_path}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PolicyError(f"{cfg_path}: not a scene_decider policy (format field {doc.get('format') if isinstance(doc, dict) else None!r})")
    version = doc.get("version")
    if not _is_int(version) or version != VERSION:
        raise PolicyError(f"{cfg_path}: policy format version {version!r}, this code reads {VERSION} (an integer)")
    unknown = sorted(set(doc) - CONFIG_KEYS)
    if unknown:
        raise PolicyError(f"{cfg_path}: unknown top-level key(s) {unknown} (a policy file has {sorted(CONFIG_KEYS)})")
    return doc


def _parse_config(doc: dict) -> tuple:
    """(ModelConfig, FeatureConfig, num_nets) of policy.json; ValueError naming the field."""
    from scene_decider.dataclass_dict import from_dict
    from scene_decider.models import ModelConfig

    for key in ("model", "features"):
        if key not in doc:
            raise ValueError(f"no {key!r} entry")
    _check_json_types(ModelConfig, doc["model"], "model")
    model_config = ModelConfig.from_dict(doc["model"])  # GraphConfig checks min_distance, ego_length itself
    _check_json_types(FeatureConfig, doc["features"], "features")
    feature_config = from_dict(FeatureConfig, doc["features"])  # validates the values (FeatureConfig.__post_init__)
    if "num_nets" not in doc:
        raise ValueError("no 'num_nets' entry")
    n = doc["num_nets"]
    if not _is_int(n) or n < 1:
        raise ValueError(f"num_nets must be an integer >= 1, got {n!r}")
    reduction = doc.get("q_reduction", "mean")
    if reduction not in Q_REDUCTIONS:
        raise ValueError(f"q_reduction {reduction!r}: this code combines the nets' Q-values by {Q_REDUCTIONS[0]!r} only")
    if not isinstance(doc.get("metadata", {}), dict):
        raise ValueError(f"metadata must be a JSON object, got {type(doc['metadata']).__name__}")
    return model_config, feature_config, n


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_json_types(cls, d, where: str) -> None:
    """Check a JSON object against the field types of the dataclass ``cls`` (the keys it has; unknown keys
    are left to ``from_dict``, which names them). ValueError naming the field otherwise: an int field
    takes an integer (not a bool, 2.9 or "2"), a float field a finite number, a bool field a bool, a str
    field a string, a tuple field a list of such values, a dataclass field an object."""
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    for key, value in d.items():
        if key in hints:
            _check_json_value(hints[key], value, f"{where}.{key}")


def _check_json_value(tp, value, where: str) -> None:
    if dataclasses.is_dataclass(tp):
        _check_json_types(tp, value, where)
        return
    origin = typing.get_origin(tp)
    if origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"{where} must be a JSON list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(args) != len(value):
            raise ValueError(f"{where} must have {len(args)} elements, got {value!r}")
        for i, (a, v) in enumerate(zip(args, value)):
            _check_json_value(a, v, f"{where}[{i}]")
        return
    ok = {int: _is_int, float: is_finite_number, bool: lambda v: isinstance(v, bool), str: lambda v: isinstance(v, str)}.get(tp)
    if ok is None:
        raise TypeError(f"{where}: no JSON check for field type {tp!r}")  # a new field type: extend this function
    if not ok(value):
        kind = {int: "an integer", float: "a finite number", bool: "true or false", str: "a string"}[tp]
        raise ValueError(f"{where} must be {kind}, got {value!r}")


def _read_weights(w_path: Path, cfg_path: Path, expected: dict) -> dict:
    """The tensors of policy.safetensors, checked against ``expected`` ({name: (shape, dtype)}) by the file's
    header before any tensor is read; PolicyError naming the file and the tensor otherwise."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(w_path), framework="pt") as f:
            shapes = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except FileNotFoundError as exc:
        raise PolicyError(f"{w_path}: policy weights not found") from exc
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise PolicyError(f"{w_path}: cannot read safetensors weights: {exc}") from exc
    missing = sorted(set(expected) - set(shapes))
    unexpected = sorted(set(shapes) - set(expected))
    if missing or unexpected:
        raise PolicyError(f"{w_path}: weights do not match the config in {cfg_path.name} "
                          f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    for k, (shape, _) in expected.items():
        if shapes[k] != shape:
            raise PolicyError(f"{w_path}: tensor {k} has shape {shapes[k]}, the config in {cfg_path.name} needs {shape}")
    try:
        state = load_file(str(w_path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise PolicyError(f"{w_path}: cannot read safetensors weights: {exc}") from exc
    for k, (shape, dtype) in expected.items():
        if tuple(state[k].shape) != shape or state[k].dtype != dtype:
            raise PolicyError(f"{w_path}: tensor {k} has shape {tuple(state[k].shape)} {state[k].dtype}, "
                              f"the config in {cfg_path.name} needs {shape} {dtype}")
        if not torch.isfinite(state[k]).all():
            raise PolicyError(f"{w_path}: tensor {k} holds NaN or inf")
    return state


def _probe(pol: Policy, cfg_path: Path, w_path: Path) -> None:
    """PolicyError unless the policy answers every probe scene (with and without traffic) with 3 finite Q-values."""
    from scene_decider.deployed_policy import probe_scenes

    for i, scene in enumerate(probe_scenes()):
        what = f"probe scene {i} ({len(scene.vehicles)} vehicles, {len(scene.lanes)} lanes)"
        try:
            _, q = pol(scene)
        except Exception as exc:  # any failure: the files describe no working policy
            raise PolicyError(f"{cfg_path} with {w_path.name}: the policy fails on {what}: {exc!r}") from exc
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (3,) or not np.isfinite(q).all():
            raise PolicyError(f"{cfg_path} with {w_path.name}: {what} gives Q-values {q.tolist()}, "
                              f"not 3 finite values")
    pol.last_outside = {}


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
