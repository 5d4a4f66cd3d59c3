"""Feature arrays of many states -> the tensors a network reads (the one collation code path).

The trainer prepares thousands of minibatch states at once (one vectorized numpy pass: graphs with
precomputed normalization, VBIN slots, Social-CNN grid cells) and then takes each step's minibatch
as views of contiguous slices (:meth:`Prepared.batch`), so a training step does no Python work per
state and no PyG ``Batch.from_data_list``. The policy prepares one scene with the same function, so
online and offline inputs are identical.

States are grouped into consecutive groups of ``group_size`` (a group = one minibatch); every index
in a group's tensors (object -> state, edge -> node, grid cell) is local to the group.
"""
from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
import torch

from scene_decider.features import FeatureConfig
from scene_decider.graphs import GraphArrays, build_graphs, neighbour_nodes, _segment_ids, _local_index
from scene_decider.models.config import ModelConfig

warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
VBIN_SLOTS = 6  # leader/follower on right (-1), own (0), left (+1) lane (graphs.neighbour_nodes order)
VBIN_FEATURES = 2  # (dr, dv) per slot; a missing leader is (1, 0), a missing follower (-1, 0)
CLOSEST_LANE_OFFSETS = (-1, 0, 1)


class ModelInput(NamedTuple):
    """One minibatch of B states as tensors; unused fields are empty."""

    static: torch.Tensor  # float32 [B, 3]
    veh: torch.Tensor  # float32 [Nv, F] vehicle rows; graph models: the agent node first in each state
    veh_seg: torch.Tensor  # int64 [Nv] state of each row
    lane: torch.Tensor  # float32 [Nl, 4]
    lane_seg: torch.Tensor  # int64 [Nl]
    edge_src: torch.Tensor  # int64 [E] node index into cat(vehicle nodes, lane nodes) of the batch
    edge_dst: torch.Tensor  # int64 [E]
    edge_w: torch.Tensor  # float32 [E] normalized adjacency entries (self-loops included)
    extra: torch.Tensor  # float32 [B, ...]: VBIN slots [B, 6, 2] or closest lanes [B, 12]
    cell: torch.Tensor  # int64 [Nv] Social-CNN flat grid index (state, cell, lane)
    adj_crow: torch.Tensor  # int64 [N + 1] CSR row pointers of A_hat (rows = edge_dst, edges sorted)

    @property
    def num_states(self) -> int:
        return self.static.shape[-2]

    def adjacency(self) -> torch.Tensor:
        """A_hat [N, N] of the batch as a sparse CSR tensor (A_hat[dst, src] = edge_w)."""
        n = len(self.adj_crow) - 1
        return torch.sparse_csr_tensor(self.adj_crow, self.edge_src, self.edge_w, (n, n), check_invariants=False)


class Prepared(NamedTuple):
    """ModelInput fields of G groups concatenated, with per-group pointers."""

    static: torch.Tensor
    veh: torch.Tensor
    veh_seg: torch.Tensor
    lane: torch.Tensor
    lane_seg: torch.Tensor
    edge_src: torch.Tensor
    edge_dst: torch.Tensor
    edge_w: torch.Tensor
    extra: torch.Tensor
    cell: torch.Tensor
    adj_crow: torch.Tensor  # CSR row pointers of all groups, group k at [crow_ptr[k], crow_ptr[k+1])
    veh_ptr: np.ndarray  # [G+1]
    lane_ptr: np.ndarray
    edge_ptr: np.ndarray
    crow_ptr: np.ndarray
    group_size: int

    @property
    def num_groups(self) -> int:
        return len(self.veh_ptr) - 1

    def batch(self, k: int) -> ModelInput:
        """Group ``k`` as a ModelInput (views, no copies)."""
        g = self.group_size
        v = slice(int(self.veh_ptr[k]), int(self.veh_ptr[k + 1]))
        ln = slice(int(self.lane_ptr[k]), int(self.lane_ptr[k + 1]))
        e = slice(int(self.edge_ptr[k]), int(self.edge_ptr[k + 1]))
        st = slice(k * g, (k + 1) * g)
        cr = slice(int(self.crow_ptr[k]), int(self.crow_ptr[k + 1]))
        return ModelInput(self.static[st], self.veh[v], self.veh_seg[v], self.lane[ln], self.lane_seg[ln],
                          self.edge_src[e], self.edge_dst[e], self.edge_w[e], self.extra[st], self.cell[v],
                          self.adj_crow[cr])


def _group_ptr(counts: np.ndarray, group_size: int) -> np.ndarray:
    per_group = np.add.reduceat(counts, np.arange(0, len(counts), group_size)) if len(counts) else counts
    return np.concatenate([[0], np.cumsum(per_group)]).astype(np.int64)


def prepare(veh: np.ndarray, veh_n: np.ndarray, lane: np.ndarray, lane_n: np.ndarray, static: np.ndarray,
            config: ModelConfig, features: FeatureConfig = FeatureConfig(),
            group_size: int | None = None, graphs: GraphArrays | None = None) -> Prepared:
    """Tensors for S states given as flat rows + counts (``OfflineDataset.gather_states`` output).

    ``group_size`` (default S) must divide S; the result holds S / group_size minibatches.
    ``graphs``: the states' graphs if precomputed (``graphs.gather_graphs``), else built here.
    """
    veh = np.asarray(veh, np.float32).reshape(-1, 4)
    lane = np.asarray(lane, np.float32).reshape(-1, 4)
    veh_n = np.asarray(veh_n, np.int64)
    lane_n = np.asarray(lane_n, np.int64)
    static = np.asarray(static, np.float32).reshape(-1, 3)
    s = len(static)
    g = s if group_size is None else int(group_size)
    if g <= 0 or s % g:
        raise ValueError(f"prepare: group_size {g} must divide the number of states {s}")
    f = config.vehicle_features
    state_local = np.arange(s, dtype=np.int64) % g
    empty_f = np.zeros(0, np.float32)
    empty_i = np.zeros(0, np.int64)

    veh_seg_global = _segment_ids(veh_n)
    lane_seg_global = _segment_ids(lane_n)
    out_veh, out_veh_seg, veh_counts = veh[:, :f], state_local[veh_seg_global], veh_n
    out_lane, out_lane_seg, lane_counts = (lane, state_local[lane_seg_global], lane_n) if config.uses_lanes \
        else (np.zeros((0, 4), np.float32), empty_i, np.zeros(s, np.int64))
    edge_src = edge_dst = empty_i
    edge_w = empty_f
    edge_counts = np.zeros(s, np.int64)
    crow = np.zeros(0, np.int64)
    crow_counts = np.zeros(s // g, np.int64)
    extra = np.zeros((s, 0), np.float32)
    cell = empty_i

    if config.uses_graph:
        gr = graphs if graphs is not None else build_graphs(veh, veh_n, lane, lane_n, config.graph, features.d_max)
        if len(gr.num_nodes) != s:
            raise ValueError(f"prepare: {len(gr.num_nodes)} precomputed graphs for {s} states")
        # node rows: agent (0, 0, 0, ego_length / length_scale) then the vehicles, per state
        nv = veh_n + 1
        local = _local_index(nv)
        nodes = np.zeros((int(nv.sum()), 4), np.float32)
        nodes[local == 0, 3] = config.graph.ego_length / features.length_scale
        nodes[local != 0] = veh
        out_veh, out_veh_seg, veh_counts = nodes[:, :f], state_local[_segment_ids(nv)], nv
        # map local node numbers to batch node numbers: vehicle nodes of the group first, then lanes
        vgp = _group_ptr(nv, g)
        lgp = _group_ptr(lane_n if config.graph.lane_nodes else np.zeros(s, np.int64), g)
        grp = np.arange(s) // g
        v_base = np.concatenate([[0], np.cumsum(nv)[:-1]]) - vgp[grp]  # first vehicle node of state in group
        l_base = (np.concatenate([[0], np.cumsum(lane_n)[:-1]]) - lgp[grp]) if config.graph.lane_nodes else np.zeros(s, np.int64)
        n_veh_group = np.diff(vgp)[grp]
        eseg = _segment_ids(np.diff(gr.edge_ptr))

        e_vbase = v_base[eseg]
        if config.graph.lane_nodes:
            e_nv = nv[eseg]
            e_lbase = n_veh_group[eseg] + l_base[eseg] - e_nv

            def to_batch(local_idx):
                return np.where(local_idx < e_nv, e_vbase + local_idx, e_lbase + local_idx)
        else:
            def to_batch(local_idx):
                return e_vbase + local_idx

        edge_src, edge_dst, edge_w = to_batch(gr.src), to_batch(gr.dst), gr.weight
        edge_counts = np.diff(gr.edge_ptr)
        egrp = grp[eseg]
        if config.graph.lane_nodes:
            # CSR needs each group's edges sorted by (dst, src); lane nodes sit after the vehicle nodes
            nmax = int(np.diff(vgp).max() + np.diff(lgp).max()) + 1
            order = np.argsort((egrp * nmax + edge_dst) * nmax + edge_src, kind="stable")
            edge_src, edge_dst, edge_w = edge_src[order], edge_dst[order], edge_w[order]
        # (without lane nodes the graphs' (state, dst, src) order is already the batch's CSR order)
        n_group = np.diff(vgp) + np.diff(lgp)
        node_base = np.concatenate([[0], np.cumsum(n_group)[:-1]]).astype(np.int64)
        per_node = np.bincount(node_base[egrp] + edge_dst, minlength=int(n_group.sum()))
        edge_base = np.concatenate([[0], np.cumsum(np.bincount(egrp, minlength=len(n_group)))[:-1]])
        within = np.cumsum(per_node) - np.repeat(edge_base, n_group)
        crow = np.insert(within, node_base, 0).astype(np.int64)
        crow_counts = n_group + 1

    if config.arch == "vbin":
        nv = veh_n + 1
        seg = _segment_ids(nv)
        local = _local_index(nv)
        dr = np.zeros(len(seg)); dl = np.zeros(len(seg)); dv = np.zeros(len(seg))
        dr[local != 0], dv[local != 0], dl[local != 0] = veh[:, 0], veh[:, 1], veh[:, 2]
        q, nb, slot = neighbour_nodes(dr, dl, seg, local, np.flatnonzero(local == 0))
        slots = np.zeros((s, VBIN_SLOTS, VBIN_FEATURES), np.float32)
        slots[:, 0::2, 0] = 1.0
        slots[:, 1::2, 0] = -1.0
        slots[seg[q], slot, 0] = dr[nb]
        slots[seg[q], slot, 1] = dv[nb]
        extra = slots
    if config.arch == "deepsets" and config.closest_lanes:
        cl = np.zeros((s, len(CLOSEST_LANE_OFFSETS), 4), np.float32)
        dl = np.rint(lane[:, 3]).astype(np.int64)
        for j, o in enumerate(CLOSEST_LANE_OFFSETS):
            hit = dl == o
            cl[lane_seg_global[hit], j] = lane[hit]
        extra = cl.reshape(s, -1)
    if config.arch == "social_cnn":
        c, nl = config.grid_cells, config.grid_lanes
        col = np.clip(np.floor((veh[:, 0] + 1.0) * 0.5 * c).astype(np.int64), 0, c - 1)
        lane_col = np.rint(veh[:, 2]).astype(np.int64) + nl // 2
        keep = (lane_col >= 0) & (lane_col < nl) & (np.abs(veh[:, 0]) <= 1.0)
        out_veh = veh[keep, :f]
        out_veh_seg = state_local[veh_seg_global[keep]]
        cell = (out_veh_seg * c + col[keep]) * nl + lane_col[keep]
        veh_counts = np.bincount(veh_seg_global[keep], minlength=s)

    t = torch.from_numpy
    return Prepared(t(np.ascontiguousarray(static)), t(np.ascontiguousarray(out_veh)), t(out_veh_seg),
                    t(np.ascontiguousarray(out_lane)), t(out_lane_seg), t(np.asarray(edge_src, np.int64)),
                    t(np.asarray(edge_dst, np.int64)), t(np.asarray(edge_w, np.float32)),
                    t(np.ascontiguousarray(extra)), t(np.asarray(cell, np.int64)), t(crow),
                    _group_ptr(veh_counts, g), _group_ptr(lane_counts, g), _group_ptr(edge_counts, g),
                    np.concatenate([[0], np.cumsum(crow_counts)]).astype(np.int64), g)


def prepare_features(features_list, config: ModelConfig, features: FeatureConfig = FeatureConfig()) -> ModelInput:
    """One ModelInput from a list of :class:`~scene_decider.features.SceneFeatures`."""
    veh = np.concatenate([f.vehicles.reshape(-1, 4) for f in features_list]) if features_list else np.zeros((0, 4))
    lane = np.concatenate([f.lanes.reshape(-1, 4) for f in features_list]) if features_list else np.zeros((0, 4))
    veh_n = np.array([len(f.vehicles) for f in features_list], np.int64)
    lane_n = np.array([len(f.lanes) for f in features_list], np.int64)
    static = np.stack([f.static for f in features_list]) if features_list else np.zeros((0, 3))
    return prepare(veh, veh_n, lane, lane_n, static, config, features).batch(0)
