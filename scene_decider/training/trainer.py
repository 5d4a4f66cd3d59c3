"""Offline clipped double-Q learning (method.md, Learning) on an OfflineDataset.

Two online Q-networks and their two target networks (stacked into one module each, see
scene_decider.models.layers); target y = r + gamma * (1 - terminal) * max_a min_k Q'_k(s', a);
loss = sum_k mean_i (Q_k(s_i, a_i) - y_i)^2; Adam (fused); soft target update with
``torch._foreach_lerp_``. r = speed_reward - p_lc * [a != keep].

Minibatch indices of step t come from a counter-based stream: chunk c = t // chunk_steps draws
``np.random.default_rng([seed, c])``, so a resumed run sees exactly the minibatches it would have seen
without the interruption, whatever the checkpoint interval. A chunk's states are gathered and
prepared (graphs, normalization) in one vectorized pass; each step takes views of it.

Checkpoints (``checkpoint.pt``, written atomically, loaded with ``weights_only=True``) hold the online
and target weights, the optimizer state, the step and the config; resuming continues bit-identically.
"""
from __future__ import annotations

import copy
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import torch

from scene_decider.dataset import OfflineDataset, load_dataset
from scene_decider.features import FeatureConfig
from scene_decider.models import build_model, prepare
from scene_decider.training.config import TrainConfig

log = logging.getLogger(__name__)
CHECKPOINT = "checkpoint.pt"


def feature_config_of(dataset: OfflineDataset) -> FeatureConfig:
    """The dataset's FeatureConfig (manifest key ``feature_config``), else the defaults."""
    fc = dataset.manifest.get("feature_config") if isinstance(dataset.manifest, dict) else None
    if not fc:
        return FeatureConfig()
    names = {f for f in FeatureConfig.__dataclass_fields__}
    return FeatureConfig(**{k: v for k, v in fc.items() if k in names})


class Trainer:
    """One training run; ``train()`` runs to ``config.steps`` (resuming from ``out_dir`` if asked)."""

    def __init__(self, dataset: OfflineDataset, config: TrainConfig, out_dir: str | Path | None = None,
                 feature_config: FeatureConfig | None = None, resume: bool = True) -> None:
        if dataset.num_transitions == 0:
            raise ValueError("Trainer: the dataset holds no transitions")
        self.ds = dataset
        self.config = config
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.features = feature_config or feature_config_of(dataset)
        torch.set_num_threads(config.threads)
        torch.manual_seed(config.seed)
        self.online = build_model(config.model, 2)
        self.target = copy.deepcopy(self.online)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.opt = torch.optim.Adam(self.online.parameters(), lr=config.lr, fused=True)
        self._oparams = list(self.online.parameters())
        self._tparams = list(self.target.parameters())
        self.step = 0
        self._reward = torch.from_numpy(dataset.reward(config.lane_change_penalty).astype(np.float32))
        self._discount = torch.from_numpy(
            (config.gamma * (1.0 - dataset.terminal.astype(np.float32))).astype(np.float32))
        self._action = torch.from_numpy(dataset.action.astype(np.int64))
        self._chunk_id = None
        self._chunk = None
        self._graphs = None
        if config.model.uses_graph:  # every state's graph, built and normalized once (vectorized)
            from scene_decider.graphs import build_graphs_chunked

            self._graphs = build_graphs_chunked(dataset.veh, dataset.veh_ptr, dataset.lane, dataset.lane_ptr,
                                                config.model.graph, self.features.d_max)
        self.history: list[dict] = []
        if resume and self.out_dir is not None and (self.out_dir / CHECKPOINT).exists():
            self.load_checkpoint(self.out_dir / CHECKPOINT)

    # ---- data ---------------------------------------------------------------------------------
    def chunk_indices(self, c: int) -> np.ndarray:
        """Transition indices [chunk_steps, batch] of chunk c (deterministic in (seed, c))."""
        rng = np.random.default_rng([self.config.seed, c])
        return rng.integers(0, self.ds.num_transitions, size=(self.config.chunk_steps, self.config.batch_size))

    def _prepare_chunk(self, c: int):
        idx = self.chunk_indices(c).ravel()
        b = self.config.batch_size
        s = self._prepare_states(self.ds.state[idx])
        s2 = self._prepare_states(self.ds.next_state[idx])
        t = torch.from_numpy(idx)
        shape = (self.config.chunk_steps, b)
        return s, s2, self._action[t].view(shape), self._reward[t].view(shape), self._discount[t].view(shape)

    def _prepare_states(self, states: np.ndarray):
        from scene_decider.graphs import gather_graphs

        g = gather_graphs(self._graphs, states) if self._graphs is not None else None
        return prepare(*self.ds.gather_states(states), self.config.model, self.features,
                       self.config.batch_size, graphs=g)

    def batch(self, step: int):
        c, k = divmod(step, self.config.chunk_steps)
        if c != self._chunk_id:
            self._chunk, self._chunk_id = self._prepare_chunk(c), c
        s, s2, a, r, d = self._chunk
        return s.batch(k), s2.batch(k), a[k], r[k], d[k]

    # ---- the update ---------------------------------------------------------------------------
    def update(self, s, s2, a, r, discount) -> tuple[torch.Tensor, torch.Tensor]:
        """One clipped double-Q step; returns (loss, Q-values [2, B, 3]) detached."""
        with torch.no_grad():
            qt = self.target(s2)
            y = torch.addcmul(r, discount, qt.amin(0).amax(1))
        q = self.online(s)
        qa = q.gather(2, a.view(1, -1, 1).expand(q.shape[0], -1, 1)).squeeze(2)
        loss = (qa - y).pow_(2).mean(1).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._tparams, self._oparams, self.config.tau)
        return loss.detach(), q.detach()

    # ---- loop ---------------------------------------------------------------------------------
    def train(self, steps: int | None = None, progress: bool = True, position: int = 0,
              max_seconds: float | None = None) -> dict:
        """Train until ``steps`` (default config.steps); checkpoints, logs; returns metrics.

        ``max_seconds`` stops earlier after that much wall time (checkpointed; a later call resumes).
        Because the learning rate is constant and minibatches depend only on (seed, step), a run
        stopped at step k equals the first k steps of the full run.
        """
        from tqdm import tqdm

        total = self.config.steps if steps is None else steps
        writer = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            from torch.utils.tensorboard import SummaryWriter
            writer = SummaryWriter(str(self.out_dir / "tb"), purge_step=self.step)
        cfg = self.config
        bar = tqdm(total=total, initial=self.step, disable=not progress, position=position,
                   desc=f"{cfg.model.arch} seed {cfg.seed}", unit="step", mininterval=2.0, smoothing=0.05)
        t0 = time.perf_counter()
        t_log, s_log = t0, self.step
        start_step = self.step
        loss_acc = torch.zeros(())
        n_acc = 0
        loss = q = None
        stopped_early = False
        while self.step < total:
            if max_seconds is not None and self.step % 100 == 0 and time.perf_counter() - t0 > max_seconds:
                stopped_early = True
                break
            loss, q = self.update(*self.batch(self.step))
            loss_acc += loss
            n_acc += 1
            self.step += 1
            if self.step % cfg.log_every == 0 or self.step == total:
                now = time.perf_counter()
                rec = {"step": self.step, "loss": float(loss_acc) / n_acc, "mean_q": float(q.mean()),
                       "steps_per_s": (self.step - s_log) / max(now - t_log, 1e-9)}
                self.history.append(rec)
                if writer is not None:
                    for k in ("loss", "mean_q", "steps_per_s"):
                        writer.add_scalar(f"train/{k}", rec[k], self.step)
                bar.set_postfix(loss=f"{rec['loss']:.4f}", q=f"{rec['mean_q']:.3f}", refresh=False)
                bar.update(self.step - s_log)
                t_log, s_log = now, self.step
                loss_acc.zero_()
                n_acc = 0
            if self.out_dir is not None and (self.step % cfg.checkpoint_every == 0 or self.step == total):
                self.save_checkpoint(self.out_dir / CHECKPOINT)
        if stopped_early and self.out_dir is not None:
            self.save_checkpoint(self.out_dir / CHECKPOINT)
        bar.close()
        if writer is not None:
            writer.close()
        wall = time.perf_counter() - t0
        return {"steps": self.step, "target_steps": total, "stopped_by_time_limit": stopped_early,
                "steps_this_call": self.step - start_step, "wall_time_s": wall,
                "steps_per_s": (self.step - start_step) / wall if wall > 0 else 0.0,
                "final_loss": self.history[-1]["loss"] if self.history else None,
                "final_mean_q": self.history[-1]["mean_q"] if self.history else None}

    # ---- checkpoints --------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"online": self.online.state_dict(), "target": self.target.state_dict(),
                "opt": self.opt.state_dict(), "step": self.step,
                "config": json.dumps(self.config.to_dict(), sort_keys=True),
                "torch_rng": torch.get_rng_state()}

    def save_checkpoint(self, path: str | Path) -> None:
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)

    def load_checkpoint(self, path: str | Path) -> None:
        path = Path(path)
        try:
            st = torch.load(path, weights_only=True)
        except Exception as exc:
            raise ValueError(f"{path}: cannot read checkpoint: {exc}") from exc
        saved = json.loads(st["config"])
        mine = json.loads(json.dumps(self.config.to_dict()))  # tuples -> lists, as saved
        # the step budget and logging may change on resume; everything that shapes the run may not
        for k in ("steps", "checkpoint_every", "log_every"):
            saved.pop(k, None); mine.pop(k, None)
        if saved != mine:
            diff = sorted(k for k in set(saved) | set(mine) if saved.get(k) != mine.get(k))
            raise ValueError(f"{path}: checkpoint was trained with a different config (fields {diff})")
        self.online.load_state_dict(st["online"])
        self.target.load_state_dict(st["target"])
        self.opt.load_state_dict(st["opt"])
        torch.set_rng_state(st["torch_rng"])
        self.step = int(st["step"])
        self._chunk_id = None

    def save_policy(self, path: str | Path, metadata: dict | None = None) -> Path:
        from scene_decider import policy

        meta = {"train_config": self.config.to_dict(), "steps": self.step,
                "dataset": self.ds.manifest.get("scenario") if isinstance(self.ds.manifest, dict) else None}
        meta.update(metadata or {})
        return policy.save(path, self.online, self.config.model, self.features, meta)


def train(dataset: str | Path | OfflineDataset, config: TrainConfig, out_dir: str | Path | None = None,
          progress: bool = True, resume: bool = True, position: int = 0, metadata: dict | None = None,
          max_seconds: float | None = None) -> dict:
    """Train one run; with ``out_dir`` checkpoints there and saves the policy to ``out_dir/policy``.

    Returns the metrics (steps, wall time, steps/s, final loss and mean Q, policy path, history).
    """
    ds = load_dataset(dataset) if not isinstance(dataset, OfflineDataset) else dataset
    tr = Trainer(ds, config, out_dir, resume=resume)
    metrics = tr.train(progress=progress, position=position, max_seconds=max_seconds)
    metrics["history"] = tr.history
    if out_dir is not None:
        meta = {"dataset_path": str(dataset) if not isinstance(dataset, OfflineDataset) else None}
        meta.update(metadata or {})
        metrics["policy_path"] = str(tr.save_policy(Path(out_dir) / "policy", meta))
        (Path(out_dir) / "metrics.json").write_text(json.dumps(
            {k: v for k, v in metrics.items() if k != "history"} | {"config": config.to_dict()}, indent=2))
    metrics["trainer"] = tr if out_dir is None else None
    return metrics
