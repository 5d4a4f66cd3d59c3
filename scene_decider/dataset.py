"""On-disk offline dataset: ragged object lists as flat arrays plus offsets, compressed shards.

A dataset is a directory::

    manifest.json            scenario, seeds, package versions, counts, feature names
    shard-00000.npz ...      np.savez_compressed, each holding whole episodes

Each shard stores S states and T transitions (T = S - number of episodes):

    veh        float32 [Nv, 4]   vehicle feature rows of all states (features.VEHICLE_FEATURES)
    veh_ptr    int64   [S + 1]   rows of state i are veh[veh_ptr[i]:veh_ptr[i+1]]
    lane       float32 [Nl, 4]   lane feature rows (features.LANE_FEATURES)
    lane_ptr   int64   [S + 1]
    static     float32 [S, 3]    static features
    state      int64   [T]       index (within the shard) of s_t
    next_state int64   [T]       index of s_{t+1}
    action     int64   [T]       0 keep, 1 left, 2 right (the requested action)
    speed_reward float32 [T]     1 - |v - v_des| / v_des after the action (method.md); the trainer
                                 subtracts the lane-change penalty p_lc for action != 0
    executed   bool    [T]       the requested lane change was executed (False for keep/refused)
    terminal   bool    [T]       s_{t+1} is terminal (a collision); time-limit ends are not terminal
    episode    int64   [T]       global episode number (seed offset) of the transition

Shards are written atomically (temporary file, then rename) so an interrupted collection never
leaves a half shard; a collector resumes by skipping the episodes already present.
:func:`load_dataset` concatenates the shards into one :class:`OfflineDataset` whose minibatches are
gathered by index with numpy, without a Python loop per transition.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from scene_decider import ragged
from scene_decider.atomic_write import write_atomically, write_text_atomically
from scene_decider.features import LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES, SceneFeatures
from scene_decider.scene import Action

FORMAT_VERSION = 1
SHARD_KEYS = ("veh", "veh_ptr", "lane", "lane_ptr", "static", "state", "next_state", "action",
              "speed_reward", "executed", "terminal", "episode")


class DatasetError(ValueError):
    """A dataset directory or shard is missing, corrupt or inconsistent; the message names the file."""


@dataclass
class Episode:
    """One collected episode: states s_0..s_T and the T transitions between them."""

    episode: int  # global episode number (the scenario seed is derived from it)
    states: list[SceneFeatures]
    actions: list[int]
    speed_rewards: list[float]
    executed: list[bool]
    terminated: bool = False  # the last state is terminal (collision)

    def __post_init__(self) -> None:
        t = len(self.actions)
        if len(self.states) != t + 1 or len(self.speed_rewards) != t or len(self.executed) != t:
            raise ValueError("an episode needs len(states) == len(actions) + 1 and one reward per action")


def _concat(parts: list[np.ndarray], dtype) -> np.ndarray:
    """np.concatenate(parts) as dtype; an empty 1-D array when there are no parts."""
    return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)


def pack_episodes(episodes: Sequence[Episode]) -> dict[str, np.ndarray]:
    """Flatten episodes into the arrays of one shard."""
    veh, lane, static, veh_len, lane_len = [], [], [], [], []
    state, next_state, action, reward, executed, terminal, episode_ids = [], [], [], [], [], [], []
    base = 0
    for ep in episodes:
        for f in ep.states:
            veh.append(f.vehicles)
            lane.append(f.lanes)
            static.append(f.static)
            veh_len.append(len(f.vehicles))
            lane_len.append(len(f.lanes))
        t = len(ep.actions)
        state.append(base + np.arange(t))
        next_state.append(base + 1 + np.arange(t))
        action.extend(ep.actions)
        reward.extend(ep.speed_rewards)
        executed.extend(ep.executed)
        term = np.zeros(t, dtype=bool)
        if ep.terminated and t:
            term[-1] = True
        terminal.append(term)
        episode_ids.append(np.full(t, ep.episode, dtype=np.int64))
        base += len(ep.states)
    return {
        "veh": _concat(veh, np.float32).reshape(-1, len(VEHICLE_FEATURES)),
        "veh_ptr": ragged.ptr_from_counts(veh_len),
        "lane": _concat(lane, np.float32).reshape(-1, len(LANE_FEATURES)),
        "lane_ptr": ragged.ptr_from_counts(lane_len),
        "static": np.array(static, dtype=np.float32).reshape(-1, len(STATIC_FEATURES)),
        "state": _concat(state, np.int64),
        "next_state": _concat(next_state, np.int64),
        "action": np.array(action, dtype=np.int64),
        "speed_reward": np.array(reward, dtype=np.float32),
        "executed": np.array(executed, dtype=bool),
        "terminal": _concat(terminal, bool),
        "episode": _concat(episode_ids, np.int64),
    }


def write_shard(path: str | Path, episodes: Sequence[Episode]) -> Path:
    """Write episodes to ``path`` (an .npz) atomically; returns the path."""
    arrays = pack_episodes(episodes)
    return write_atomically(path, lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".tmp.npz")


#: shard arrays of feature rows: (columns, what the rows are)
_FEATURE_ARRAYS = {"veh": (len(VEHICLE_FEATURES), "vehicle"), "lane": (len(LANE_FEATURES), "lane"),
                   "static": (len(STATIC_FEATURES), "static")}
_INDEX_ARRAYS = ("veh_ptr", "lane_ptr", "state", "next_state", "action", "episode")
_FLAG_ARRAYS = ("executed", "terminal")
NUM_ACTIONS = len(Action)  # keep, left, right (scene.Action)


def _check_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Shapes, dtypes and values of one shard's arrays; DatasetError naming the file and the array."""
    for key, (cols, what) in _FEATURE_ARRAYS.items():
        a = arrays[key]
        if a.ndim != 2 or a.shape[1] != cols:
            raise DatasetError(f"{path}: array {key} has shape {a.shape}, expected [rows, {cols}] "
                               f"({what} features)")
    for key in SHARD_KEYS:
        a = arrays[key]
        if key not in _FEATURE_ARRAYS and a.ndim != 1:
            raise DatasetError(f"{path}: array {key} has shape {a.shape}, expected one dimension")
        kinds = "iu" if key in _INDEX_ARRAYS else "biu" if key in _FLAG_ARRAYS else "fiu"
        if a.dtype.kind not in kinds:
            raise DatasetError(f"{path}: array {key} has dtype {a.dtype}, expected "
                               f"{'integers' if kinds == 'iu' else 'booleans' if kinds == 'biu' else 'numbers'}")
        if kinds == "fiu" and a.dtype.kind == "f" and not np.isfinite(a).all():
            raise DatasetError(f"{path}: array {key} holds {int(np.count_nonzero(~np.isfinite(a)))} "
                               f"non-finite value(s) (NaN or infinity)")
    for key in _FLAG_ARRAYS:
        if arrays[key].dtype.kind != "b" and not np.isin(arrays[key], (0, 1)).all():
            raise DatasetError(f"{path}: array {key} holds values other than 0 and 1")


def read_shard(path: str | Path) -> dict[str, np.ndarray]:
    """Read and check one shard (no pickle: ``allow_pickle=False``).

    Checked: every array present with its shape and dtype, finite features and rewards, offsets
    starting at 0 and non-decreasing, state indices within the shard, actions 0, 1 or 2; a
    :class:`DatasetError` names the file and what is wrong.
    """
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a single .npy array
            raise DatasetError(f"{path}: cannot read shard: not an .npz archive (a single array)")
        with z:
            arrays = {k: z[k] for k in SHARD_KEYS}
    except DatasetError:
        raise
    except KeyError as exc:
        raise DatasetError(f"{path}: missing array {exc}") from exc
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError
        raise DatasetError(f"{path}: cannot read shard: {exc}") from exc
    _check_arrays(path, arrays)
    s = len(arrays["static"])
    for key, rows in (("veh_ptr", "veh"), ("lane_ptr", "lane")):
        ptr = arrays[key]
        if len(ptr) != s + 1 or ptr[0] != 0 or ptr[-1] != len(arrays[rows]):
            raise DatasetError(f"{path}: offsets do not match the feature rows ({key}: {len(ptr)} offsets from "
                               f"{ptr[0] if len(ptr) else '-'} to {ptr[-1] if len(ptr) else '-'} for {s} states "
                               f"and {len(arrays[rows])} {rows} rows)")
        if (np.diff(ptr) < 0).any():
            raise DatasetError(f"{path}: offsets do not match the feature rows ({key} decreases)")
    t = len(arrays["action"])
    if any(len(arrays[k]) != t for k in ("state", "next_state", "speed_reward", "executed", "terminal", "episode")):
        raise DatasetError(f"{path}: transition arrays have different lengths")
    if t:
        for key in ("state", "next_state"):
            if arrays[key].min() < 0 or arrays[key].max() >= s:
                raise DatasetError(f"{path}: state index out of range ({key} from {arrays[key].min()} to "
                                   f"{arrays[key].max()}, {s} states)")
        if arrays["action"].min() < 0 or arrays["action"].max() >= NUM_ACTIONS:
            raise DatasetError(f"{path}: action out of range ({arrays['action'].min()} to {arrays['action'].max()}; "
                               f"0 keep, 1 left, 2 right)")
    return arrays


def write_manifest(directory: str | Path, manifest: dict) -> None:
    """Write manifest.json atomically."""
    write_text_atomically(Path(directory) / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True))


def read_manifest(directory: str | Path) -> dict:
    """A dataset directory's manifest.json; a :class:`DatasetError` where it is missing or broken.

    A dataset cannot be used without it (scenario, feature config, shard list), unlike a results
    table's manifest (:func:`scene_decider.evaluation.results.read_manifest_if_any`).
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise DatasetError(f"{directory}: not a directory (a dataset is a directory with manifest.json and "
                           f"shard-*.npz files)")
    path = directory / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: no manifest (not a dataset directory?)") from exc
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a text file: {exc}") from exc
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    shards = manifest.get("shards")
    if shards is not None and not isinstance(shards, dict):
        raise DatasetError(f"{path}: 'shards' must be an object (shard file -> its counts), got "
                           f"{type(shards).__name__}")
    return manifest


@dataclass
class OfflineDataset:
    """All shards of a dataset concatenated; state indices are global."""

    veh: np.ndarray
    veh_ptr: np.ndarray
    lane: np.ndarray
    lane_ptr: np.ndarray
    static: np.ndarray
    state: np.ndarray
    next_state: np.ndarray
    action: np.ndarray
    speed_reward: np.ndarray
    executed: np.ndarray
    terminal: np.ndarray
    episode: np.ndarray
    manifest: dict

    @property
    def num_transitions(self) -> int:
        return len(self.action)

    @property
    def num_states(self) -> int:
        return len(self.static)

    def reward(self, lane_change_penalty: float) -> np.ndarray:
        """r = speed_reward - p_lc * [action != keep] (method.md, Task)."""
        return self.speed_reward - np.float32(lane_change_penalty) * (self.action != 0)

    def gather_states(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flat rows of the states ``idx``: (veh rows, veh counts, lane rows, lane counts, static)."""
        idx = np.asarray(idx, dtype=np.int64)
        veh, veh_n = ragged.gather(self.veh, self.veh_ptr, idx)
        lane, lane_n = ragged.gather(self.lane, self.lane_ptr, idx)
        return veh, veh_n, lane, lane_n, self.static[idx]


def shard_paths(directory: str | Path) -> list[Path]:
    """The complete shards of a dataset (not the ``*.tmp.npz`` of a shard still being written)."""
    return sorted(p for p in Path(directory).glob("shard-*.npz") if not p.name.endswith(".tmp.npz"))


def check_dataset(directory: str | Path) -> tuple[dict, list[Path]]:
    """The manifest and shard paths of a dataset, checked against each other without reading the shards.

    A shard the manifest lists (key ``shards``) but the directory lacks, a shard file the manifest
    does not list, an empty shard file or no shard at all raise DatasetError naming the file.
    Manifests without a ``shards`` table (hand-made datasets) skip the comparison.
    """
    directory = Path(directory)
    manifest = read_manifest(directory)
    paths = shard_paths(directory)
    listed = manifest.get("shards") if isinstance(manifest, dict) else None
    if isinstance(listed, dict) and listed:
        names = {str(v.get("file", k)) if isinstance(v, dict) else str(k) for k, v in listed.items()}
        on_disk = {p.name for p in paths}
        missing = sorted(names - on_disk)
        if missing:
            raise DatasetError(f"{directory / missing[0]}: listed in manifest.json but missing "
                               f"({len(missing)} of {len(names)} shards missing)")
        extra = sorted(on_disk - names)
        if extra:
            raise DatasetError(f"{directory / extra[0]}: not listed in manifest.json (a collection still running, "
                               f"or a stray file)")
    if not paths:
        raise DatasetError(f"{directory}: no shard-*.npz files")
    for p in paths:
        if p.stat().st_size == 0:
            raise DatasetError(f"{p}: empty shard file")
    return manifest, paths


def _check_counts(path: Path, arrays: dict, manifest: dict) -> None:
    entry = (manifest.get("shards") or {}).get(path.name) if isinstance(manifest, dict) else None
    if not isinstance(entry, dict):
        return
    for key, n in (("transitions", len(arrays["action"])), ("states", len(arrays["static"]))):
        if key not in entry:
            continue
        want = entry[key]
        if isinstance(want, bool) or not isinstance(want, (int, float)):
            raise DatasetError(f"{path.parent / 'manifest.json'}: shards.{path.name}.{key} must be a number, "
                               f"got {want!r}")
        if want != n:
            raise DatasetError(f"{path}: {n} {key}, manifest.json says {want}")


def load_dataset(directory: str | Path) -> OfflineDataset:
    """Load every shard of a dataset directory (raises DatasetError naming the bad file).

    Shards are checked against the manifest (:func:`check_dataset`, and their transition and state
    counts against the manifest's).
    """
    directory = Path(directory)
    manifest, paths = check_dataset(directory)
    parts = []
    for p in paths:
        parts.append(read_shard(p))
        _check_counts(p, parts[-1], manifest)
    out: dict[str, np.ndarray] = {}
    s_base, v_base, l_base = 0, 0, 0
    cols = {k: [] for k in SHARD_KEYS}
    for a in parts:
        cols["veh"].append(a["veh"])
        cols["lane"].append(a["lane"])
        cols["static"].append(a["static"])
        cols["veh_ptr"].append(a["veh_ptr"][:-1] + v_base)
        cols["lane_ptr"].append(a["lane_ptr"][:-1] + l_base)
        cols["state"].append(a["state"] + s_base)
        cols["next_state"].append(a["next_state"] + s_base)
        for k in ("action", "speed_reward", "executed", "terminal", "episode"):
            cols[k].append(a[k])
        s_base += len(a["static"])
        v_base += len(a["veh"])
        l_base += len(a["lane"])
    for k, xs in cols.items():
        out[k] = np.concatenate(xs)
    out["veh_ptr"] = np.concatenate([out["veh_ptr"], [v_base]])
    out["lane_ptr"] = np.concatenate([out["lane_ptr"], [l_base]])
    return OfflineDataset(manifest=manifest, **out)
