"""The trainer's checkpoint files: reading one safely, what it records, and how a K-seed set stays one set.

A seed's checkpoint is ``<seed dir>/checkpoint.pt`` (scene_decider.training.trainer writes it with
:meth:`Trainer.state_dict`), read with ``torch.load(weights_only=True)`` (no code runs) and checked to
be one (:func:`read_checkpoint`). Entries beyond the weights and the Adam state: ``group`` (the seeds of the
process that wrote it and the step of their last complete set: :func:`keep_previous` keeps that one as
``checkpoint.prev.pt`` while the next set is written), ``dataset`` (:func:`dataset_identity`) and
``digest`` (:func:`checkpoint_digest`). Older checkpoints lack them and load as before.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from scene_decider.dataset import OfflineDataset
from scene_decider.features import FeatureConfig

CHECKPOINT = "checkpoint.pt"
#: a seed's checkpoint of the last complete set of a K-seed process, kept while the next set is written
PREVIOUS = "checkpoint.prev.pt"


def read_checkpoint_step(out_dir: str | Path) -> int:
    """The step of ``out_dir/checkpoint.pt`` (0 when there is none)."""
    return read_checkpoint_head(out_dir)[0]


def read_checkpoint_head(out_dir: str | Path) -> tuple[int, list[int] | None, int | None]:
    """(step, seeds of the set that wrote it, step of that set's last complete checkpoint) of
    ``out_dir/checkpoint.pt``: (0, None, None) when there is none, (step, None, None) for a checkpoint
    without a ``group`` entry (module docstring)."""
    path = Path(out_dir) / CHECKPOINT
    if not path.exists():
        return 0, None, None
    st = read_checkpoint(path)
    group = group_of(st)
    return int(st["step"]), (group["seeds"] if group else None), (group["prev_step"] if group else None)


def group_of(st: dict) -> dict | None:
    """A checkpoint's ``group`` entry {"seeds": [int], "prev_step": int}, None where absent or malformed."""
    try:
        group = json.loads(st.get("group", "null"))
    except (TypeError, json.JSONDecodeError):
        return None
    ok = (isinstance(group, dict) and isinstance(group.get("seeds"), list)
          and all(isinstance(x, int) and not isinstance(x, bool) for x in group["seeds"])
          and isinstance(group.get("prev_step"), int) and not isinstance(group.get("prev_step"), bool))
    return group if ok else None


def dataset_identity(dataset: OfflineDataset, features: FeatureConfig, path: str | Path | None = None) -> dict:
    """What a checkpoint records of its training dataset: the manifest's scenario and base seed, the
    transition and state counts, the feature scaling, a hash of the arrays (and the path, which is not
    compared: a moved or copied dataset is the same dataset)."""
    m = dataset.manifest if isinstance(dataset.manifest, dict) else {}
    return {"scenario": m.get("scenario"), "base_seed": m.get("base_seed"), "transitions": dataset.num_transitions,
            "states": dataset.num_states, "feature_config": dataclasses.asdict(features),
            "content": dataset_fingerprint(dataset), "path": None if path is None else str(path)}


def dataset_fingerprint(dataset: OfflineDataset) -> str:
    """BLAKE2b (16 bytes, hex) of the dataset's arrays (states, transitions, rewards): two collections with
    equal manifests but other scenes differ (~0.1 s per 100k states)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for name in ("veh", "veh_ptr", "lane", "lane_ptr", "static", "state", "next_state", "action", "speed_reward",
                 "executed", "terminal"):
        a = np.ascontiguousarray(getattr(dataset, name))
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.data)
    return h.hexdigest()


def describe_dataset(d: dict) -> str:
    fc = d.get("feature_config") or {}
    scaling = ", ".join(f"{k} {v}" for k, v in sorted(fc.items())) if isinstance(fc, dict) else fc
    where = f"{d['path']}: " if d.get("path") else ""
    return (f"{where}scenario {d.get('scenario')}, base seed {d.get('base_seed')}, {d.get('transitions')} transitions, "
            f"{d.get('states')} states, features {scaling}, content {str(d.get('content'))[:8]}")


def checkpoint_digest(st: dict) -> str:
    """BLAKE2b (16 bytes, hex) of a checkpoint's entries but ``digest``: every tensor's dtype, shape and
    bytes, every other value's repr, in key order. Stored as ``digest``; a mismatch on loading is a
    corrupted file (the zip reader does not check the tensor data)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)

    def feed(x) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous().reshape(-1)
            h.update(f"T{x.dtype}{tuple(x.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=repr):
                h.update(repr(k).encode())
                feed(x[k])
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(b"[")
            for v in x:
                feed(v)
            h.update(b"]")
        else:
            h.update(repr(x).encode())

    feed({k: v for k, v in st.items() if k != "digest"})
    return h.hexdigest()


#: the entries of a checkpoint (Trainer.state_dict); torch_rng, train_wall_s, last_log, loss_sum and
#: loss_steps are optional (older checkpoints lack the last two)
CHECKPOINT_KEYS = ("online", "target", "opt", "step", "config")


def first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (its type where it has none)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else f"{type(exc).__name__} (an empty or truncated file?)"


def read_checkpoint(path: Path) -> dict:
    """A checkpoint read with ``weights_only=True`` (no code runs) and checked to be one; ValueError naming it."""
    import pickle

    path = Path(path)
    try:
        st = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as exc:  # weights_only refused an object: never retried unrestricted
        why = next((line.strip() for line in str(exc).splitlines() if "unsupported" in line.lower()), first_line(exc))
        raise ValueError(f"{path}: cannot read checkpoint: it holds objects other than tensors and plain data, "
                         f"which are not loaded ({why})") from None
    except Exception as exc:
        raise ValueError(f"{path}: cannot read checkpoint: {first_line(exc)}") from None
    if not isinstance(st, dict):
        raise ValueError(f"{path}: not a training checkpoint (a {type(st).__name__}, not a dict)")
    missing = [k for k in CHECKPOINT_KEYS if k not in st]
    if missing:
        raise ValueError(f"{path}: not a training checkpoint (missing {missing})")
    step = st["step"]
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"{path}: checkpoint step must be an integer >= 0, got {step!r}")
    for key in ("online", "target"):
        if not isinstance(st[key], dict) or not all(isinstance(t, torch.Tensor) for t in st[key].values()):
            raise ValueError(f"{path}: checkpoint entry {key!r} is not a state dict of tensors")
    opt = st["opt"]
    if not (isinstance(opt, dict) and isinstance(opt.get("state"), dict) and isinstance(opt.get("param_groups"), list)
            and all(isinstance(v, dict) for v in opt["state"].values())):
        raise ValueError(f"{path}: checkpoint entry 'opt' is not an optimizer state")
    try:
        config = json.loads(st["config"]) if isinstance(st["config"], str) else None
    except json.JSONDecodeError:
        config = None
    if not isinstance(config, dict):
        raise ValueError(f"{path}: checkpoint entry 'config' is not a JSON object of TrainConfig")
    return st


def checkpoint_bytes(state: dict) -> memoryview:
    """``state`` as torch.save writes it, in memory: the file is written by :func:`write_checkpoint_bytes`,
    so that a failed write (a full disk) is an OSError naming its reason, not torch's "unexpected pos"."""
    import io

    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getbuffer()


def write_checkpoint_bytes(path: Path, data: memoryview) -> None:
    """Write ``data`` to ``path`` (the temporary file of an atomic write)."""
    with open(path, "wb") as f:
        f.write(data)


def write_failed(path: Path, exc: OSError, suffix: str = ".tmp") -> OSError:
    """The one-line OSError (errno kept) for a checkpoint ``path`` that could not be written; removes the
    temporary file ``path + suffix`` of the write. The previous checkpoint, if any, is left as it was."""
    Path(path).with_name(Path(path).name + suffix).unlink(missing_ok=True)
    err = OSError(f"{path}: cannot write the checkpoint: {exc.strerror or exc} (the previous checkpoint, if any, "
                  f"is kept)")
    err.errno = exc.errno
    return err


def keep_previous(path: Path) -> None:
    """Make ``path``'s current file also ``checkpoint.prev.pt`` beside it, atomically (a hard link, a copy
    where the file system has none), so that replacing ``path`` afterwards keeps the old state."""
    import os
    import shutil

    prev = path.with_name(PREVIOUS)
    tmp = prev.with_name(prev.name + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        shutil.copyfile(path, tmp)
    os.replace(tmp, prev)
