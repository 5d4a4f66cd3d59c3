"""Offline clipped double-Q learning (method.md, Learning) of K seeds at once on an OfflineDataset.

Each seed has two online Q-networks and their two target networks; the K seeds' networks are stacked
into one module (2K stacked nets, scene_decider.models.layers), fed each seed's own minibatch side by
side (scene_decider.models.grouped), so every layer is one batched matmul for all 2K nets and one fused
Adam updates all of them. Per seed: target y = r + gamma * (1 - terminal) * max_a min_j Q'_j(s', a)
over its two target nets; loss = sum_j mean_i (Q_j(s_i, a_i) - y_i)^2; soft target update
theta' <- tau theta + (1 - tau) theta' (:func:`polyak_update`). r = speed_reward - p_lc * [a != keep].
The seeds share nothing but the kernels: seed k's initialization is ``build_model`` under
``torch.manual_seed(seed_k)`` and its minibatches are its own counter-based stream, so seed k of a
K-seed trainer equals the same seed trained alone to float rounding (test/test_training.py).

Minibatch indices of step t come from a counter-based stream: chunk c = t // chunk_steps draws
``np.random.default_rng([seed, c])``, so a resumed run sees exactly the minibatches it would have seen
without the interruption, whatever the checkpoint interval or the seeds trained beside it. A chunk's
states (all K seeds) are gathered and prepared (graphs, normalization) in one vectorized pass.

Checkpoints are per seed (``<seed dir>/checkpoint.pt``, written atomically, loaded with
``weights_only=True``): that seed's online and target weights (the two-net model ``build_model(config,
2)`` saves), its Adam state, the step, the config and the cumulative training wall time. A seed can so
be resumed alone or beside any other seeds; resuming continues bit-identically.

A process of K stacked seeds writes their K checkpoints one after the other, so a hard kill (SIGKILL,
OOM, a lost node) can land between two of them. Each seed therefore keeps its previous checkpoint
(``checkpoint.prev.pt``, a hard link made before the new one replaces ``checkpoint.pt``) until every
seed of the set is written, and records the set (its seeds and the step of the last complete set,
entry ``group``). A resume that finds the seeds at different steps falls back, for each seed that is
ahead and was written by this very set, to its previous checkpoint at the step of the others: the run
continues exactly as if it had not been killed. The checkpoint also records the dataset it was trained
on (``dataset``: scenario, base seed, transition and state counts, feature scaling, a hash of its arrays);
a resume on another dataset is refused. A checksum of the entries (``digest``) finds a corrupted file.
Checkpoints without these entries (older ones) resume as before.

Logged loss: ``train/loss`` at step t (and ``final_loss``) is the mean loss over the steps since the
last multiple of ``log_every`` before t. The running sum and its step count are part of the
checkpoint (``loss_sum``, ``loss_steps``) and the last log of a call that ends off that grid does not
reset them, so a run stopped or finished off the grid and resumed logs what the uninterrupted run
logs. Checkpoints written before these entries existed resume with the sum at zero (the first log
after such a resume averages the steps since the resume).
"""
from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from scene_decider.atomic_write import write_atomically
from scene_decider.dataclass_dict import from_dict
from scene_decider.dataset import DatasetError, OfflineDataset, load_dataset
from scene_decider.features import FeatureConfig
from scene_decider.models import build_model, prepare
from scene_decider.models.grouped import group_seeds
from scene_decider.training.checkpoint import (  # noqa: F401  (read_checkpoint_*: the trainer's API as before)
    CHECKPOINT, PREVIOUS, checkpoint_bytes, checkpoint_digest, dataset_identity, describe_dataset, first_line, group_of,
    keep_previous, read_checkpoint, read_checkpoint_head, read_checkpoint_step, write_checkpoint_bytes, write_failed)
from scene_decider.training.config import TrainConfig, with_added_fields

log = logging.getLogger(__name__)
SNAPSHOTS = "snapshots"
NETS_PER_SEED = 2  # the clipped double-Q pair


def feature_config_of(dataset: OfflineDataset) -> FeatureConfig:
    """The dataset's FeatureConfig (manifest key ``feature_config``), else the defaults.

    Strict: a key FeatureConfig does not know raises DatasetError (the features would differ)."""
    fc = dataset.manifest.get("feature_config") if isinstance(dataset.manifest, dict) else None
    if not fc:
        return FeatureConfig()
    try:
        return from_dict(FeatureConfig, fc)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"dataset manifest feature_config: {exc}") from exc


@torch.no_grad()
def polyak_update(target: Sequence[torch.Tensor], online: Sequence[torch.Tensor], tau: float) -> None:
    """Soft target update theta' <- theta' + tau (theta - theta') = tau theta + (1 - tau) theta', in place."""
    for t, o in zip(target, online):
        t.lerp_(o, tau)


def seed_dirs(out: str | Path, seeds: Sequence[int]) -> list[Path]:
    """The per-seed output directories ``out/seed-<s>`` of the CLI and the experiment."""
    return [Path(out) / f"seed-{s}" for s in seeds]


class TrainingDiverged(ValueError):
    """The training loss or the weights became NaN or infinite: the run stops without writing them."""


class Trainer:
    """K seeds of one configuration trained together; ``train()`` runs them to ``config.steps``.

    ``seeds`` (default ``(config.seed,)``) are trained side by side; ``out_dirs`` gives one directory
    per seed (default: ``out_dir`` itself for one seed, ``out_dir/seed-<s>`` for several). With
    ``resume`` every seed continues from its checkpoint; all must be at the same step.
    ``online``/``target`` are the stacked modules (2K nets, seed k in nets 2k and 2k + 1);
    :meth:`seed_model` gives one seed's two-net model.
    """

    def __init__(self, dataset: OfflineDataset, config: TrainConfig, out_dir: str | Path | None = None,
                 feature_config: FeatureConfig | None = None, resume: bool = True,
                 seeds: Sequence[int] | None = None, out_dirs: Sequence[str | Path] | None = None,
                 device: str | torch.device = "cpu", dataset_path: str | Path | None = None) -> None:
        if dataset.num_transitions == 0:
            raise ValueError("Trainer: the dataset holds no transitions")
        self.seeds = tuple(int(s) for s in (seeds if seeds is not None else (config.seed,)))
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"Trainer: seeds must be distinct and non-empty, got {self.seeds}")
        self.configs = [dataclasses.replace(config, seed=s) for s in self.seeds]
        self.config = self.configs[0]
        self.k = len(self.seeds)
        if out_dirs is not None:
            self.out_dirs = [Path(o) for o in out_dirs]
        elif out_dir is not None:
            self.out_dirs = [Path(out_dir)] if self.k == 1 else seed_dirs(out_dir, self.seeds)
        else:
            self.out_dirs = None
        if self.out_dirs is not None and len(self.out_dirs) != self.k:
            raise ValueError("Trainer: one output directory per seed")
        self.out_dir = self.out_dirs[0] if self.out_dirs is not None else None
        self.ds = dataset
        self.device = torch.device(device)
        self.features = feature_config or feature_config_of(dataset)
        self.dataset_identity = dataset_identity(dataset, self.features, dataset_path)
        torch.set_num_threads(config.threads)
        self.online = self._build_stacked().to(self.device)
        self.target = copy.deepcopy(self.online)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.opt = torch.optim.Adam(self.online.parameters(), lr=config.lr, fused=True)
        self._oparams = list(self.online.parameters())
        self._tparams = list(self.target.parameters())
        self.step = 0
        self.train_wall_s = [0.0] * self.k  # cumulative over every call and resume
        self._reward = torch.from_numpy(dataset.reward(config.lane_change_penalty).astype(np.float32))
        self._discount = torch.from_numpy(
            (config.gamma * (1.0 - dataset.terminal.astype(np.float32))).astype(np.float32))
        self._action = torch.from_numpy(dataset.action.astype(np.int64))
        self._chunk_id = None
        self._chunk = None
        self._indices_id = None
        self._indices = None
        self._graphs = None
        if config.model.uses_graph:  # every state's graph, built and normalized once (vectorized)
            from scene_decider.graphs import build_graphs_chunked

            self._graphs = build_graphs_chunked(dataset.veh, dataset.veh_ptr, dataset.lane, dataset.lane_ptr,
                                                config.model.graph, self.features.d_max)
        self.histories: list[list[dict]] = [[] for _ in self.seeds]
        #: loss summed over the steps since the last multiple of log_every (per seed), and their number
        self._loss_sum = torch.zeros(self.k if self.k > 1 else (), device=self.device)
        self._loss_steps = 0
        self._last_log: list[dict | None] = [None] * self.k  # the last log record before this run's resume
        self.stop_requested = False
        #: step of each seed's checkpoint.pt on disk (None: none known) and of the last complete set
        self._disk_steps: list[int | None] = [None] * self.k
        self._group_step = 0
        if resume and self.out_dirs is not None:
            self._resume()

    @property
    def history(self) -> list[dict]:
        """Log records of the first seed (the only one of a single-seed trainer)."""
        return self.histories[0]

    def _build_stacked(self) -> torch.nn.Module:
        """2K stacked nets whose seed-k slice equals ``build_model(config, 2)`` under manual_seed(seed_k)."""
        per_seed = []
        for s in self.seeds:
            torch.manual_seed(s)
            per_seed.append(build_model(self.config.model, NETS_PER_SEED))
        if self.k == 1:
            return per_seed[0]
        per_seed = [m.state_dict() for m in per_seed]
        model = build_model(self.config.model, NETS_PER_SEED * self.k)
        model.load_state_dict({name: torch.cat([sd[name] for sd in per_seed]) for name in per_seed[0]})
        return model

    # ---- data ---------------------------------------------------------------------------------
    def chunk_indices(self, c: int, seed: int | None = None) -> np.ndarray:
        """Transition indices [chunk_steps, batch] of chunk c of ``seed`` (deterministic in (seed, c))."""
        rng = np.random.default_rng([self.config.seed if seed is None else seed, c])
        return rng.integers(0, self.ds.num_transitions, size=(self.config.chunk_steps, self.config.batch_size))

    #: states prepared in one pass at most (chunk_steps x batch x seeds beyond it go in pieces)
    PREPARE_STATES = 256 * 64

    def _piece_steps(self) -> int:
        """Steps per prepared piece: the whole chunk unless K seeds x batch make it too large (memory)."""
        return max(1, min(self.config.chunk_steps, self.PREPARE_STATES // (self.k * self.config.batch_size)))

    def _prepare_piece(self, c: int, piece: int):
        """Steps [piece * P, (piece + 1) * P) of chunk c, all seeds (the stream is still per chunk)."""
        if self._indices_id != c:
            self._indices = np.stack([self.chunk_indices(c, s) for s in self.seeds], 1)  # [T, K, B]
            self._indices_id = c
        p = self._piece_steps()
        idx = self._indices[piece * p:(piece + 1) * p].ravel()  # step-major
        s = self._prepare_states(self.ds.state[idx])
        s2 = self._prepare_states(self.ds.next_state[idx])
        t = torch.from_numpy(idx)
        shape = (len(idx) // (self.k * self.config.batch_size), self.k, self.config.batch_size)
        dev = self.device
        return (s, s2, self._action[t].view(shape).to(dev), self._reward[t].view(shape).to(dev),
                self._discount[t].view(shape).to(dev))

    def _prepare_states(self, states: np.ndarray):
        from scene_decider.graphs import gather_graphs

        g = gather_graphs(self._graphs, states) if self._graphs is not None else None
        p = prepare(*self.ds.gather_states(states), self.config.model, self.features, self.config.batch_size,
                    graphs=g)
        if self.k == 1:
            return p if self.device.type == "cpu" else _prepared_to(p, self.device)
        grouped = group_seeds(p, self.k, lane_nodes=self.config.model.graph.lane_nodes)
        return grouped if self.device.type == "cpu" else grouped.to(self.device)

    def batch(self, step: int):
        """(s, s2, action, reward, discount) of ``step``: one seed plain, K seeds grouped ([K, B] targets)."""
        c, t = divmod(step, self.config.chunk_steps)
        piece, t = divmod(t, self._piece_steps())
        if (c, piece) != self._chunk_id:
            self._chunk = None  # free the previous piece first
            self._chunk, self._chunk_id = self._prepare_piece(c, piece), (c, piece)
        s, s2, a, r, d = self._chunk
        if self.k == 1:
            return s.batch(t), s2.batch(t), a[t, 0], r[t, 0], d[t, 0]
        return s.batch(t), s2.batch(t), a[t], r[t], d[t]

    # ---- the update ---------------------------------------------------------------------------
    def update(self, s, s2, a, r, discount) -> tuple[torch.Tensor, torch.Tensor]:
        """One clipped double-Q step of every seed.

        One seed: a, r, discount [B]; returns (loss, Q-values [2, B, 3]) detached. K seeds: [K, B];
        returns (per-seed losses [K], Q-values [2K, B, 3]).
        """
        k = self.k
        b = a.shape[-1]
        with torch.no_grad():  # td_target = r + gamma (1 - terminal) max_a min_j Q'_j(s', a)
            qt = self.target(s2)
            if k == 1:
                td_target = torch.addcmul(r, discount, qt.amin(0).amax(1))
            else:
                td_target = torch.addcmul(r, discount, qt.view(k, NETS_PER_SEED, b, -1).amin(1).amax(2))
        q = self.online(s)
        if k == 1:
            qa = q.gather(2, a.view(1, -1, 1).expand(q.shape[0], -1, 1)).squeeze(2)
            loss = (qa - td_target).pow_(2).mean(1).sum()
            per_seed = loss
        else:
            idx = a.view(k, 1, b, 1).expand(k, NETS_PER_SEED, b, 1).reshape(k * NETS_PER_SEED, b, 1)
            qa = q.gather(2, idx).squeeze(2).view(k, NETS_PER_SEED, b)
            per_seed = (qa - td_target.unsqueeze(1)).pow_(2).mean(2).sum(1)
            loss = per_seed.sum()  # seeds share no parameter: each seed's gradient is its own loss's
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        polyak_update(self._tparams, self._oparams, self.config.tau)
        return per_seed.detach(), q.detach()

    # ---- loop ---------------------------------------------------------------------------------
    def train(self, steps: int | None = None, progress: bool = True, position: int = 0,
              max_seconds: float | None = None, snapshot_every: int | None = None,
              catch_sigint: bool = True) -> dict:
        """Train every seed until ``steps`` (default config.steps); checkpoints, logs; returns metrics.

        ``max_seconds`` stops earlier after that much wall time, Ctrl-C (SIGINT) stops at the next
        step; both checkpoint, and a later call resumes. ``snapshot_every`` writes each seed's policy to
        ``<seed dir>/snapshots/step_<N>/`` every N steps. Because the learning rate is constant and
        minibatches depend only on (seed, step), a run stopped at step k equals the first k steps of
        the full run. ``catch_sigint=False`` leaves SIGINT to the caller (Ray workers). Returns the steps,
        wall times and, under ``"seeds"``, each seed's metrics.
        """
        from tqdm import tqdm

        total = self.config.steps if steps is None else steps
        cfg = self.config
        writers = self._writers()
        desc = f"{cfg.model.arch} seed{'s' if self.k > 1 else ''} {_seed_text(self.seeds)}"
        bar = tqdm(total=total, initial=self.step, disable=not progress, position=position,
                   desc=desc, unit="step", mininterval=2.0, smoothing=0.05)
        t0 = time.perf_counter()
        t_mark = t0  # wall time up to t_mark is in train_wall_s
        t_log, s_log, start_step = t0, self.step, self.step
        loss_acc = self._loss_sum  # in place: what a checkpoint saves (module docstring, "Logged loss")
        q = None
        stopped_early = False
        restore = self._catch_sigint() if catch_sigint else (lambda: None)
        try:
            while self.step < total:
                if self.stop_requested or (max_seconds is not None and self.step % 100 == 0
                                           and time.perf_counter() - t0 > max_seconds):
                    stopped_early = True
                    break
                loss, q = self.update(*self.batch(self.step))
                loss_acc += loss
                self._loss_steps += 1
                self.step += 1
                on_grid = self.step % cfg.log_every == 0
                if on_grid or self.step == total:
                    self._check_finite(loss_acc)
                    now = time.perf_counter()
                    n_acc = self._loss_steps
                    self._log(writers, loss_acc / n_acc, q, (self.step - s_log) / max(now - t_log, 1e-9))
                    bar.set_postfix(loss=f"{float(loss_acc.mean()) / n_acc:.4f}", refresh=False)
                    bar.update(self.step - s_log)
                    t_log, s_log = now, self.step
                    if on_grid:  # off the grid (the end of this call) the window goes on in a later call
                        loss_acc.zero_()
                        self._loss_steps = 0
                if snapshot_every and self.step % snapshot_every == 0:
                    self._check_finite(loss_acc, weights=True)  # a snapshot is a policy: never a NaN one
                    self.save_snapshots()
                if self.out_dirs is not None and self.step % cfg.checkpoint_every == 0 and self.step < total:
                    t_mark = self._add_wall(t_mark)
                    self._check_finite(loss_acc, weights=True)
                    self.save_checkpoint()
        except BaseException:  # no checkpoint: the state may be mid-update
            self._add_wall(t_mark)
            raise
        else:
            self._add_wall(t_mark)
            if self.out_dirs is not None and (self.step > start_step or stopped_early):
                self._check_finite(loss_acc, weights=True)
                self.save_checkpoint()  # the end, a time limit or Ctrl-C, with the whole wall time
        finally:
            restore()
            bar.close()
            for w in writers:
                w.close()
        return self._metrics(total, start_step, time.perf_counter() - t0, stopped_early)

    def _check_finite(self, loss_sum: torch.Tensor, weights: bool = False) -> None:
        """TrainingDiverged (one line: the seeds, the step, the last checkpoint kept) where the loss summed
        since the last log, or with ``weights`` any online or target weight, is NaN or infinite."""
        bad = ~torch.isfinite(loss_sum.reshape(-1)) if self._loss_steps else torch.zeros(self.k, dtype=torch.bool)
        what = "training loss"
        if weights and not bad.any():
            flags = torch.zeros(self.k, dtype=torch.bool)
            for t in (*self._oparams, *self._tparams):
                flags |= ~torch.isfinite(t.detach()).reshape(self.k, -1).all(1).cpu()
            bad, what = flags, "weights"
        bad = bad.reshape(-1).cpu()
        if bad.any():
            seeds = [s for s, b in zip(self.seeds, bad.tolist()) if b]
            kept = (f"; the last checkpoint ({self.out_dirs[0] / CHECKPOINT}{' etc.' if self.k > 1 else ''}) is kept"
                    if self.out_dirs is not None and (self.out_dirs[0] / CHECKPOINT).is_file() else "")
            raise TrainingDiverged(f"seed{'s' if len(seeds) > 1 else ''} {_seed_text(seeds)}: the {what} became NaN or "
                                   f"infinite by step {self.step}; training stopped without writing it{kept} "
                                   f"(a lower --lr, or check the dataset)")

    def _add_wall(self, since: float) -> float:
        """Add the wall time since ``since`` to every seed's cumulative training time; returns now."""
        now = time.perf_counter()
        self.train_wall_s = [w + now - since for w in self.train_wall_s]
        return now

    def _catch_sigint(self):
        """Ctrl-C sets ``stop_requested`` (checkpoint at the next step) instead of raising; main thread only."""
        if threading.current_thread() is not threading.main_thread():
            return lambda: None

        def handler(signum, frame):
            if not self.stop_requested:
                log.warning("interrupted: stopping after this step with a checkpoint")
            self.stop_requested = True

        previous = signal.signal(signal.SIGINT, handler)
        return lambda: signal.signal(signal.SIGINT, previous)

    def _writers(self) -> list:
        if self.out_dirs is None:
            return []
        from torch.utils.tensorboard import SummaryWriter

        out = []
        for d in self.out_dirs:
            d.mkdir(parents=True, exist_ok=True)
            # TensorBoard drops what an earlier (killed) call logged from purge_step on; step self.step
            # itself was logged before its checkpoint and is not logged again
            out.append(SummaryWriter(str(d / "tb"), purge_step=self.step + 1))
        return out

    def _log(self, writers, losses: torch.Tensor, q: torch.Tensor, rate: float) -> None:
        losses = losses.reshape(-1).cpu()
        mean_q = q.view(self.k, -1).mean(1).cpu()
        for k in range(self.k):
            rec = {"step": self.step, "loss": float(losses[k]), "mean_q": float(mean_q[k]), "steps_per_s": rate}
            self.histories[k].append(rec)
            if writers:
                for name in ("loss", "mean_q", "steps_per_s"):
                    writers[k].add_scalar(f"train/{name}", rec[name], self.step)

    def _metrics(self, total: int, start_step: int, wall: float, stopped: bool) -> dict:
        last = [h[-1] if h else (prev or {}) for h, prev in zip(self.histories, self._last_log)]
        per_seed = [{"seed": s, "final_loss": rec.get("loss"), "final_mean_q": rec.get("mean_q"), "train_wall_s": w}
                    for s, rec, w in zip(self.seeds, last, self.train_wall_s)]
        done = self.step - start_step
        return {"steps": self.step, "target_steps": total, "stopped_by_time_limit": stopped,
                "interrupted": self.stop_requested, "steps_this_call": done, "wall_time_this_call_s": wall,
                "steps_per_s": done / wall if wall > 0 else 0.0, "seeds_in_process": self.k,
                "run_steps_per_s": self.k * done / wall if wall > 0 else 0.0,
                "final_loss": per_seed[0]["final_loss"], "final_mean_q": per_seed[0]["final_mean_q"],
                "train_wall_s": self.train_wall_s[0], "seeds": per_seed}

    # ---- one seed's view ----------------------------------------------------------------------
    def _slice(self, tensor: torch.Tensor, k: int) -> torch.Tensor:
        return tensor.detach().chunk(self.k, 0)[k].clone().cpu() if self.k > 1 else tensor.detach().clone().cpu()

    def seed_state(self, module: torch.nn.Module, k: int) -> dict:
        """State dict of seed k's two-net model (the format ``build_model(config, 2)`` loads)."""
        return {name: self._slice(t, k) for name, t in module.state_dict().items()}

    def seed_model(self, k: int = 0, target: bool = False) -> torch.nn.Module:
        """Seed k's online (or target) networks as a two-net model on the CPU."""
        if self.k == 1 and self.device.type == "cpu":
            return self.target if target else self.online
        m = build_model(self.config.model, NETS_PER_SEED)
        m.load_state_dict(self.seed_state(self.target if target else self.online, k))
        return m

    def _seed_opt_state(self, k: int) -> dict:
        full = self.opt.state_dict()
        state = {i: {name: (v.detach().clone().cpu() if name == "step" else self._slice(v, k)) for name, v in st.items()}
                 for i, st in full["state"].items()}
        return {"state": state, "param_groups": full["param_groups"]}

    # ---- checkpoints --------------------------------------------------------------------------
    def state_dict(self, k: int = 0) -> dict:
        """Seed k's checkpoint (the same format for one seed or K), with its checksum ``digest``."""
        st = {"online": self.seed_state(self.online, k), "target": self.seed_state(self.target, k),
                "opt": self._seed_opt_state(k), "step": self.step,
                "config": json.dumps(self.configs[k].to_dict(), sort_keys=True),
                "torch_rng": torch.get_rng_state(), "train_wall_s": float(self.train_wall_s[k]),
                "last_log": json.dumps(self.histories[k][-1] if self.histories[k] else self._last_log[k]),
                "loss_sum": self._slice(self._loss_sum.reshape(-1), k).reshape(()), "loss_steps": int(self._loss_steps),
                "group": json.dumps({"seeds": list(self.seeds), "prev_step": int(self._group_step)}),
                "dataset": json.dumps(self.dataset_identity, sort_keys=True)}
        st["digest"] = checkpoint_digest(st)
        return st

    def save_checkpoint(self, path: str | Path | None = None) -> None:
        """Every seed's checkpoint into its directory (``path``: the file of a one-seed trainer).

        K seeds: each seed's checkpoint of the last complete set is kept as ``checkpoint.prev.pt``
        before its new one replaces ``checkpoint.pt`` (module docstring), so a kill between two
        writes leaves every seed a checkpoint at one common step."""
        paths = [Path(path)] if path is not None else [d / CHECKPOINT for d in self.out_dirs]
        if len(paths) != self.k:
            raise ValueError("save_checkpoint: a path is only accepted for a one-seed trainer")
        for k, p in enumerate(paths):
            p.parent.mkdir(parents=True, exist_ok=True)
            state = self.state_dict(k)
            if self.k > 1 and path is None and self._disk_steps[k] == self._group_step and p.exists():
                keep_previous(p)  # else checkpoint.pt is ahead of the set and checkpoint.prev.pt holds its step
            data = checkpoint_bytes(state)
            try:
                write_atomically(p, lambda tmp, data=data: write_checkpoint_bytes(tmp, data))
            except OSError as exc:  # a full disk: one line naming the file, no .tmp left
                raise write_failed(p, exc) from None
            self._disk_steps[k] = self.step
        self._group_step = self.step

    def _resume(self) -> None:
        paths = [d / CHECKPOINT for d in self.out_dirs]
        if not any(p.exists() for p in paths):
            return
        states = [self._check(p, k) if p.exists() else None for k, p in enumerate(paths)]
        steps = [int(st["step"]) if st is not None else 0 for st in states]
        self._disk_steps = [int(st["step"]) if st is not None else None for st in states]
        target = min(steps)
        if len(set(steps)) > 1:
            states = [self._fall_back(paths, k, st, target) if steps[k] > target else st
                      for k, st in enumerate(states)]
        self._group_step = target
        if any(st is None for st in states):  # every seed at step 0: a fresh start
            return
        try:
            self.load_states(states)
        except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as exc:
            raise ValueError(f"{', '.join(str(p) for p in paths)}: cannot resume from the checkpoint: "
                             f"{first_line(exc)}") from None

    def _fall_back(self, paths: list[Path], k: int, st: dict, target: int) -> dict | None:
        """Seed k's state at ``target`` for a checkpoint ahead of the other seeds': its previous checkpoint
        where this set of seeds wrote it while the set was incomplete (None for step 0), else ValueError."""
        group = group_of(st)
        if not (group and group["seeds"] == list(self.seeds) and group["prev_step"] == target):
            steps = sorted({s or 0 for s in self._disk_steps})
            raise ValueError(f"{', '.join(str(p) for p in paths)}: the seeds' checkpoints are at different steps "
                             f"{steps} and were not written together; train them in separate groups")
        log.warning("%s: step %d is ahead of the other seeds' (a kill while their checkpoints were written); "
                    "resuming from step %d", paths[k], st["step"], target)
        if target == 0:
            return None
        prev = paths[k].with_name(PREVIOUS)
        if not prev.exists():
            raise ValueError(f"{prev}: missing; it holds the step-{target} checkpoint that {paths[k]} (step "
                             f"{st['step']}) needs to resume beside the other seeds")
        prev_st = self._check(prev, k)
        if int(prev_st["step"]) != target:
            raise ValueError(f"{prev}: checkpoint at step {prev_st['step']}, need step {target} to resume beside "
                             f"the other seeds")
        return prev_st

    def _check(self, path: Path, k: int) -> dict:
        st = read_checkpoint(path)
        saved = json.loads(st["config"])  # a JSON object (checked by read_checkpoint)
        saved = with_added_fields(saved)  # fields added since the checkpoint was written (only those)
        mine = json.loads(json.dumps(self.configs[k].to_dict()))  # tuples -> lists, as saved
        # the step budget and logging may change on resume; everything that shapes the run may not
        for key in ("steps", "checkpoint_every", "log_every", "threads"):
            saved.pop(key, None)
            mine.pop(key, None)
        if saved != mine:
            diff = sorted(key for key in set(saved) | set(mine) if saved.get(key) != mine.get(key))
            raise ValueError(f"{path}: checkpoint was trained with a different config (fields {diff})")
        self._check_dataset(path, st)
        self._check_tensors(path, st)
        wall = st.get("train_wall_s", 0.0)
        if not (isinstance(wall, (int, float)) and not isinstance(wall, bool) and math.isfinite(wall) and wall >= 0):
            raise ValueError(f"{path}: checkpoint train_wall_s must be a finite number >= 0, got {wall!r}")
        # last, so that an edited file with a named defect gets that defect's message
        if "digest" in st and st["digest"] != checkpoint_digest(st):  # older checkpoints have none
            raise ValueError(f"{path}: checkpoint is corrupted: its content does not match its checksum (entry "
                             f"'digest'); resume from a copy or train it anew in another --out directory")
        return st

    def _check_dataset(self, path: Path, st: dict) -> None:
        """The checkpoint's dataset (entry ``dataset``, where it has one) is this one, but for the path."""
        if "dataset" not in st:
            return  # written before the entry existed
        try:
            saved = json.loads(st["dataset"])
        except (TypeError, json.JSONDecodeError):
            saved = None
        if not isinstance(saved, dict):
            raise ValueError(f"{path}: checkpoint entry 'dataset' is not a JSON object")
        mine = json.loads(json.dumps(self.dataset_identity))
        if {k: v for k, v in saved.items() if k != "path"} != {k: v for k, v in mine.items() if k != "path"}:
            raise ValueError(f"{path}: checkpoint was trained on another dataset ({describe_dataset(saved)}), "
                             f"not on this one ({describe_dataset(mine)}); train in another --out directory")

    def _check_tensors(self, path: Path, st: dict) -> None:
        """The checkpoint's weights and Adam moments have this network's names and shapes and are finite."""
        def per_seed(shape: torch.Size) -> tuple:
            return tuple(shape) if self.k == 1 else (shape[0] // self.k, *shape[1:])

        for key, module in (("online", self.online), ("target", self.target)):
            want = {n: per_seed(t.shape) for n, t in module.state_dict().items()}
            got = st[key]
            if set(got) != set(want):
                extra, absent = sorted(set(got) - set(want)), sorted(set(want) - set(got))
                raise ValueError(f"{path}: checkpoint {key} weights do not fit the network "
                                 f"(unexpected {extra[:3]}, missing {absent[:3]})")
            for n, t in got.items():
                if tuple(t.shape) != want[n]:
                    raise ValueError(f"{path}: checkpoint {key} weight {n} has shape {tuple(t.shape)}, the network "
                                     f"{want[n]}")
                if t.is_floating_point() and not torch.isfinite(t).all():
                    raise ValueError(f"{path}: checkpoint {key} weight {n} holds NaN or infinite values "
                                     f"(the run diverged?); train it anew in another --out directory")
        shapes = [per_seed(p.shape) for p in self._oparams]
        for i, state in st["opt"]["state"].items():
            if not isinstance(i, int) or not 0 <= i < len(shapes):
                raise ValueError(f"{path}: checkpoint optimizer state of parameter {i!r}: the network has "
                                 f"{len(shapes)} parameters")
            for name, v in state.items():
                if name != "step" and (not isinstance(v, torch.Tensor) or tuple(v.shape) != shapes[i]):
                    raise ValueError(f"{path}: checkpoint optimizer state {name} of parameter {i} does not fit the "
                                     f"network (shape {tuple(getattr(v, 'shape', ()))}, need {shapes[i]})")
                if isinstance(v, torch.Tensor) and v.is_floating_point() and not torch.isfinite(v).all():
                    raise ValueError(f"{path}: checkpoint optimizer state {name} of parameter {i} holds NaN or "
                                     f"infinite values (a corrupted file?); train it anew in another --out directory")

    def load_checkpoint(self, path: str | Path) -> None:
        """Resume a one-seed trainer from ``path``."""
        if self.k != 1:
            raise ValueError("load_checkpoint: use the seed directories of a K-seed trainer")
        self.load_states([self._check(Path(path), 0)])

    def load_states(self, states: Sequence[dict]) -> None:
        """Load per-seed checkpoint dicts (all at the same step)."""
        def cat(parts):
            return parts[0] if self.k == 1 else torch.cat(parts)

        self.online.load_state_dict({n: cat([st["online"][n] for st in states]) for n in states[0]["online"]})
        self.target.load_state_dict({n: cat([st["target"][n] for st in states]) for n in states[0]["target"]})
        opt = states[0]["opt"]
        merged = {i: {name: (v if name == "step" else cat([st["opt"]["state"][i][name] for st in states]))
                      for name, v in s0.items()} for i, s0 in opt["state"].items()}
        self.opt.load_state_dict({"state": merged, "param_groups": opt["param_groups"]})
        self.step = int(states[0]["step"])
        self.train_wall_s = [float(st.get("train_wall_s", 0.0)) for st in states]
        self._last_log = [json.loads(st.get("last_log", "null")) for st in states]
        self._load_loss_window(states)
        self._chunk_id = None

    def _load_loss_window(self, states: Sequence[dict]) -> None:
        """The running loss sum of the checkpoints (module docstring, "Logged loss"); zero where a
        checkpoint predates it or the seeds' windows differ (then every seed starts a new window)."""
        counts = {st.get("loss_steps", 0) for st in states}
        sums = [st.get("loss_sum") for st in states]
        n = counts.pop() if len(counts) == 1 else None
        ok = (isinstance(n, int) and not isinstance(n, bool) and n > 0
              and all(isinstance(t, torch.Tensor) and t.dim() == 0 and t.is_floating_point() for t in sums)
              and all(bool(torch.isfinite(t)) for t in sums))
        self._loss_sum.zero_()
        self._loss_steps = 0
        if ok:
            loaded = sums[0] if self.k == 1 else torch.stack(sums)
            self._loss_sum.copy_(loaded.to(self._loss_sum.dtype))
            self._loss_steps = n

    # ---- policies -----------------------------------------------------------------------------
    def save_policy(self, path: str | Path, metadata: dict | None = None, k: int = 0) -> Path:
        """Seed k's online networks as a policy directory (``scene_decider.policy.load`` reads it).

        The metadata records the machine of this call (``machine``: "<CPU model>, <N> cores", what the
        evaluation manifest and the report show) unless ``metadata`` names one."""
        from scene_decider import machine, policy

        meta = {"train_config": self.configs[k].to_dict(), "steps": self.step,
                "train_wall_s": self.train_wall_s[k], "seeds_in_process": self.k,
                "machine": machine.summary(),
                "dataset": self.ds.manifest.get("scenario") if isinstance(self.ds.manifest, dict) else None}
        meta.update(metadata or {})
        return policy.save(path, self.seed_model(k), self.config.model, self.features, meta,
                           feature_ranges=self.feature_ranges())

    def feature_ranges(self):
        """The training range of every feature: [min, max] over the dataset (computed once)."""
        if getattr(self, "_feature_ranges", None) is None:
            from scene_decider.features import FeatureRanges

            name = self.ds.manifest.get("scenario") if isinstance(self.ds.manifest, dict) else None
            self._feature_ranges = FeatureRanges.of_arrays(self.ds.veh, self.ds.lane, self.ds.static,
                                                           source=f"training dataset ({name}, {self.ds.num_states} states)")
        return self._feature_ranges

    def save_snapshots(self, metadata: dict | None = None) -> list[Path]:
        """Every seed's policy at the current step into ``<seed dir>/snapshots/step_<step>/``."""
        if self.out_dirs is None:
            return []
        return [self.save_policy(d / SNAPSHOTS / f"step_{self.step}", metadata, k) for k, d in enumerate(self.out_dirs)]


def _prepared_to(p, device):
    return p._replace(**{f: getattr(p, f).to(device) for f in p._fields if isinstance(getattr(p, f), torch.Tensor)})


def _seed_text(seeds: Sequence[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}..{s[-1]}"
    return ",".join(str(x) for x in s)


def train_seeds(dataset: str | Path | OfflineDataset, config: TrainConfig, seeds: Sequence[int],
                out_dirs: Sequence[str | Path] | None, progress: bool = True, resume: bool = True,
                position: int = 0, metadata: dict | None = None, max_seconds: float | None = None,
                snapshot_every: int | None = None, device: str = "cpu") -> list[dict]:
    """Train ``seeds`` of ``config`` together; with ``out_dirs`` checkpoint there and save each seed's
    policy to ``<dir>/policy`` and its metrics to ``<dir>/metrics.json``. Returns one metrics dict per seed.
    """
    ds = load_dataset(dataset) if not isinstance(dataset, OfflineDataset) else dataset
    if ds.num_transitions == 0 and not isinstance(dataset, OfflineDataset):
        raise DatasetError(f"{dataset}: the dataset holds no transitions")
    tr = Trainer(ds, config, seeds=seeds, out_dirs=out_dirs, resume=resume, device=device,
                 dataset_path=None if isinstance(dataset, OfflineDataset) else dataset)
    m = tr.train(progress=progress, position=position, max_seconds=max_seconds, snapshot_every=snapshot_every)
    out = []
    for k, seed_metrics in enumerate(m["seeds"]):
        metrics = {key: v for key, v in m.items() if key != "seeds"} | seed_metrics
        metrics["wall_time_s"] = seed_metrics["train_wall_s"]  # cumulative across resumes
        metrics["history"] = tr.histories[k]
        if out_dirs is not None:
            d = Path(out_dirs[k])
            meta = {"dataset_path": str(dataset) if not isinstance(dataset, OfflineDataset) else None}
            meta.update(metadata or {})
            metrics["policy_path"] = str(tr.save_policy(d / "policy", meta, k))
            (d / "metrics.json").write_text(json.dumps(
                {key: v for key, v in metrics.items() if key != "history"} | {"config": tr.configs[k].to_dict()},
                indent=2))
        out.append(metrics)
    if out_dirs is None and len(out) == 1:
        out[0]["trainer"] = tr
    return out


def train(dataset: str | Path | OfflineDataset, config: TrainConfig, out_dir: str | Path | None = None,
          progress: bool = True, resume: bool = True, position: int = 0, metadata: dict | None = None,
          max_seconds: float | None = None, snapshot_every: int | None = None, device: str = "cpu") -> dict:
    """Train one run (``config.seed``); with ``out_dir`` checkpoints there and saves ``out_dir/policy``.

    Returns the metrics (steps, wall time, steps/s, final loss and mean Q, policy path, history).
    """
    m = train_seeds(dataset, config, [config.seed], None if out_dir is None else [out_dir], progress=progress,
                    resume=resume, position=position, metadata=metadata, max_seconds=max_seconds,
                    snapshot_every=snapshot_every, device=device)[0]
    m.setdefault("trainer", None)
    return m
