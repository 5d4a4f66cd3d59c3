"""Minibatches of K seeds side by side: the grouped ModelInput of one training step for all K streams.

The trainer prepares the minibatches of a whole chunk (T steps x K seeds, step-major: group t * K + k
is seed k's minibatch of step t) with one :func:`scene_decider.models.prepare` call, then
:func:`group_seeds` lays each step's K minibatches out side by side, every seed's object rows padded
to the longest of that step (a few per cent of rows, not a padding of every state to the largest
scene):

    veh  [K, Nv_t, F]   seed k's vehicle rows (graph models: agent + vehicle nodes), zeros after its own
    veh_seg [K, Nv_t]   state (0..B-1) of every row, -1 for padding (dropped by the pooling)
    lane [K, Nl_t, 4], lane_seg [K, Nl_t]
    static [K, B, 3], extra [K, B, ...]
    graph: one block-diagonal A_hat over K * (Nv_t [+ Nl_t]) node rows, seed k's nodes at rows
           k * rows_t + (vehicle node i -> i, lane node j -> Nv_t + j); no entries in padding rows

The networks read this layout directly (scene_decider.models.layers, "input groups"): seed k's
input feeds its two Q-networks (stacked nets 2k, 2k + 1), so the K x 2 networks run as one batched
matmul per layer. Padding rows never reach a pooled feature or a gradient, so seed k's result equals
the result of its minibatch alone.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from scene_decider.models.inputs import ModelInput, Prepared
from scene_decider.ragged import local_index, ptr_from_counts, segment_ids


class GroupedChunk(NamedTuple):
    """T steps of K seeds' minibatches; :meth:`batch` gives step t as a grouped ModelInput (views)."""

    static: torch.Tensor  # [T * K * B, 3]
    veh: torch.Tensor  # [sum_t K * Nv_t, F] padded rows
    veh_seg: torch.Tensor  # [sum_t K * Nv_t] (-1 = padding)
    lane: torch.Tensor
    lane_seg: torch.Tensor
    edge_src: torch.Tensor  # [E] column (source node row) inside the step's block-diagonal A_hat
    edge_dst: torch.Tensor
    edge_w: torch.Tensor
    extra: torch.Tensor  # [T * K * B, ...]
    cell: torch.Tensor  # [sum_t K * Nv_t] (-1 = padding)
    adj_crow: torch.Tensor  # CSR row pointers of every step, step t at [crow_ptr[t], crow_ptr[t+1])
    nv: np.ndarray  # [T] padded vehicle rows per seed of step t
    nl: np.ndarray  # [T]
    veh_ptr: np.ndarray  # [T + 1] into veh (K * nv per step)
    lane_ptr: np.ndarray
    edge_ptr: np.ndarray
    crow_ptr: np.ndarray
    seeds: int
    group_size: int

    @property
    def num_steps(self) -> int:
        return len(self.nv)

    def batch(self, t: int) -> ModelInput:
        k, b = self.seeds, self.group_size
        v = slice(int(self.veh_ptr[t]), int(self.veh_ptr[t + 1]))
        ln = slice(int(self.lane_ptr[t]), int(self.lane_ptr[t + 1]))
        e = slice(int(self.edge_ptr[t]), int(self.edge_ptr[t + 1]))
        cr = slice(int(self.crow_ptr[t]), int(self.crow_ptr[t + 1]))
        st = slice(t * k * b, (t + 1) * k * b)
        nv, nl = int(self.nv[t]), int(self.nl[t])
        return ModelInput(self.static[st].view(k, b, *self.static.shape[1:]),
                          self.veh[v].view(k, nv, *self.veh.shape[1:]), self.veh_seg[v].view(k, nv),
                          self.lane[ln].view(k, nl, *self.lane.shape[1:]), self.lane_seg[ln].view(k, nl),
                          self.edge_src[e], self.edge_dst[e], self.edge_w[e],
                          self.extra[st].view(k, b, *self.extra.shape[1:]), self.cell[v].view(k, nv),
                          self.adj_crow[cr])

    def to(self, device) -> "GroupedChunk":
        return self._replace(**{f: getattr(self, f).to(device) for f in self._fields
                                if isinstance(getattr(self, f), torch.Tensor)})


def _pad_rows(ptr: np.ndarray, steps: int, seeds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Destination of every row when each step's K groups are padded to the step's longest group.

    Returns (destination row [N], padded rows per seed [T], step pointers [T + 1] of the padded rows).
    """
    counts = np.diff(ptr)
    width = counts.reshape(steps, seeds).max(1) if steps else np.zeros(0, np.int64)
    step_ptr = ptr_from_counts(width * seeds)
    group = segment_ids(counts)
    dest = step_ptr[group // seeds] + (group % seeds) * width[group // seeds] + local_index(counts)
    return dest, width, step_ptr


def _scatter(x: torch.Tensor, dest: np.ndarray, total: int, fill) -> torch.Tensor:
    out = x.new_full((total, *x.shape[1:]), fill)
    out[torch.from_numpy(dest)] = x
    return out


def group_seeds(p: Prepared, seeds: int, lane_nodes: bool = False) -> GroupedChunk:
    """Lay the T * seeds groups of ``p`` (step-major) out as T grouped steps (see the module doc).

    ``lane_nodes``: the graph's nodes are the vehicle rows followed by the lane rows (Deep Scene-Graphs).
    """
    groups = len(p.veh_ptr) - 1
    if groups % seeds:
        raise ValueError(f"group_seeds: {groups} minibatches are not a multiple of {seeds} seeds")
    steps = groups // seeds
    vdest, nv, vptr = _pad_rows(p.veh_ptr, steps, seeds)
    ldest, nl, lptr = _pad_rows(p.lane_ptr, steps, seeds)
    veh = _scatter(p.veh, vdest, int(vptr[-1]), 0.0)
    veh_seg = _scatter(p.veh_seg, vdest, int(vptr[-1]), -1)
    cell = _scatter(p.cell, vdest, int(vptr[-1]), -1) if len(p.cell) else p.cell.new_full((int(vptr[-1]),), -1)
    lane = _scatter(p.lane, ldest, int(lptr[-1]), 0.0)
    lane_seg = _scatter(p.lane_seg, ldest, int(lptr[-1]), -1)

    # graph: renumber each group's nodes into its seed's block of the step's block-diagonal A_hat
    ecounts = np.diff(p.edge_ptr)
    rows = nv + (nl if lane_nodes else 0)  # node rows per seed of every step
    if len(p.edge_src):
        eg = segment_ids(ecounts)  # group of every edge
        et, ek = eg // seeds, eg % seeds
        nvg = np.diff(p.veh_ptr)[eg]  # the group's own vehicle-node count

        def renumber(node: np.ndarray) -> np.ndarray:
            local = np.where(node < nvg, node, node - nvg + nv[et]) if lane_nodes else node
            return ek * rows[et] + local

        src = renumber(p.edge_src.numpy())
        dst = renumber(p.edge_dst.numpy())
        step_rows = ptr_from_counts(rows * seeds)
        per_row = np.bincount(step_rows[et] + dst, minlength=int(step_rows[-1]))
        eptr_steps = p.edge_ptr[::seeds]  # edges before every step (groups are step-major)
        within = np.cumsum(per_row) - np.repeat(eptr_steps[:-1], rows * seeds)
        crow = np.insert(within, step_rows[:-1], 0).astype(np.int64)
        crow_ptr = step_rows + np.arange(steps + 1)
        edge_src, edge_dst = torch.from_numpy(src), torch.from_numpy(dst)
    else:
        edge_src, edge_dst = p.edge_src, p.edge_dst
        crow = np.zeros(0, np.int64)
        crow_ptr = np.zeros(steps + 1, np.int64)
    return GroupedChunk(p.static, veh, veh_seg, lane, lane_seg, edge_src, edge_dst, p.edge_w, p.extra, cell,
                        torch.from_numpy(crow), nv, nl, vptr, lptr, p.edge_ptr[::seeds].copy(), crow_ptr,
                        seeds, p.group_size)
