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
from scene_decider.graphs import GraphArrays, build_graphs, neighbour_nodes
from scene_decider.models.config import ModelConfig
from scene_decider.ragged import group_ptr, local_index, ptr_from_counts, segment_ids, starts_from_counts

warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
VBIN_SLOTS = 6  # leader/follower on right (-1), own (0), left (+1) lane (graphs.neighbour_nodes order)
VBIN_FEATURES = 2  # (dr, dv) per slot; a missing leader is (1, 0), a missing follower (-1, 0)
CLOSEST_LANE_OFFSETS = (-1, 0, 1)
#: relative lane indices of the fixed all-lanes input (``ModelConfig.all_lanes``): every lane of a road of
#: up to 4 lanes (Fast Lanes: 3 + a fast lane) from any lane of it; lanes further away are not seen
ALL_LANE_OFFSETS = tuple(range(-3, 4))


def fixed_lane_offsets(config: ModelConfig) -> tuple[int, ...]:
    """The relative lane indices whose features a Deep Sets network reads in fixed slots (() for none)."""
    if config.arch != "deepsets":
        return ()
    return CLOSEST_LANE_OFFSETS if config.closest_lanes else ALL_LANE_OFFSETS if config.all_lanes else ()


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


class _Rows(NamedTuple):
    """Object rows of S states for one input kind: rows, state within its group, rows per state."""

    rows: np.ndarray
    seg: np.ndarray  # state of every row, local to its group (0..group_size-1)
    counts: np.ndarray  # [S]


class _Graph(NamedTuple):
    src: np.ndarray  # batch node numbers inside each group
    dst: np.ndarray
    w: np.ndarray
    counts: np.ndarray  # edges per state [S]
    crow: np.ndarray  # CSR row pointers of every group, concatenated
    crow_counts: np.ndarray  # [G] length of each group's crow (nodes + 1)


def prepare(veh: np.ndarray, veh_n: np.ndarray, lane: np.ndarray, lane_n: np.ndarray, static: np.ndarray,
            config: ModelConfig, features: FeatureConfig = FeatureConfig(),
            group_size: int | None = None, graphs: GraphArrays | None = None) -> Prepared:
    """Tensors for S states given as flat rows + counts (``OfflineDataset.gather_states`` output).

    ``group_size`` (default S) must divide S; the result holds S / group_size minibatches.
    ``graphs``: the states' graphs if precomputed (``graphs.gather_graphs``), else built here.
    One builder per input kind: object rows (:func:`_vehicle_rows`, :func:`_graph_nodes`,
    :func:`_grid_rows`), graph (:func:`_graph`), fixed per-state extras (:func:`_vbin_slots`,
    :func:`_fixed_lanes`).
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
    state_local = np.arange(s, dtype=np.int64) % g

    vehicles = _vehicle_rows(veh, veh_n, state_local, config.vehicle_features)
    lanes = _Rows(lane, state_local[segment_ids(lane_n)], lane_n) if config.uses_lanes \
        else _Rows(np.zeros((0, 4), np.float32), np.zeros(0, np.int64), np.zeros(s, np.int64))
    graph = _Graph(*(np.zeros(0, np.int64),) * 2, np.zeros(0, np.float32), np.zeros(s, np.int64),
                   np.zeros(0, np.int64), np.zeros(s // g, np.int64))
    extra = np.zeros((s, 0), np.float32)
    cell = np.zeros(0, np.int64)
    if config.uses_graph:
        gr = graphs if graphs is not None else build_graphs(veh, veh_n, lane, lane_n, config.graph, features.d_max)
        if len(gr.num_nodes) != s:
            raise ValueError(f"prepare: {len(gr.num_nodes)} precomputed graphs for {s} states")
        vehicles = _graph_nodes(veh, veh_n, state_local, config, features)
        graph = _graph(gr, veh_n + 1, lane_n if config.graph.lane_nodes else np.zeros(s, np.int64), g,
                       config.graph.lane_nodes)
    if config.arch == "vbin":
        extra = _vbin_slots(veh, veh_n)
    slots = fixed_lane_offsets(config)
    if slots:
        extra = _fixed_lanes(lane, lane_n, slots)
    if config.arch == "social_cnn":
        vehicles, cell = _grid_rows(veh, veh_n, state_local, config)

    t = torch.from_numpy
    return Prepared(t(np.ascontiguousarray(static)), t(np.ascontiguousarray(vehicles.rows)), t(vehicles.seg),
                    t(np.ascontiguousarray(lanes.rows)), t(lanes.seg), t(np.asarray(graph.src, np.int64)),
                    t(np.asarray(graph.dst, np.int64)), t(np.asarray(graph.w, np.float32)),
                    t(np.ascontiguousarray(extra)), t(np.asarray(cell, np.int64)), t(graph.crow),
                    group_ptr(vehicles.counts, g), group_ptr(lanes.counts, g), group_ptr(graph.counts, g),
                    ptr_from_counts(graph.crow_counts), g)


def _vehicle_rows(veh, veh_n, state_local, f: int) -> _Rows:
    """The vehicle rows (first f features) of set networks."""
    return _Rows(veh[:, :f], state_local[segment_ids(veh_n)], veh_n)


def _graph_nodes(veh, veh_n, state_local, config: ModelConfig, features: FeatureConfig) -> _Rows:
    """Vehicle-type node rows of graph networks: per state the agent (0, 0, 0, ego_length / length_scale)
    then its vehicles."""
    nv = veh_n + 1
    local = local_index(nv)
    nodes = np.zeros((int(nv.sum()), 4), np.float32)
    nodes[local == 0, 3] = config.graph.ego_length / features.length_scale
    nodes[local != 0] = veh
    return _Rows(nodes[:, :config.vehicle_features], state_local[segment_ids(nv)], nv)


def _graph(gr: GraphArrays, nv: np.ndarray, nl: np.ndarray, g: int, lane_nodes: bool) -> _Graph:
    """Each group's edges in batch node numbers (the group's vehicle nodes, then its lane nodes) and
    its A_hat as CSR rows (edges sorted by (dst, src))."""
    s = len(nv)
    vgp, lgp = group_ptr(nv, g), group_ptr(nl, g)
    grp = np.arange(s) // g
    v_base = starts_from_counts(nv) - vgp[grp]  # first vehicle node of every state inside its group
    eseg = segment_ids(np.diff(gr.edge_ptr))
    e_vbase = v_base[eseg]
    if lane_nodes:
        l_base = starts_from_counts(nl) - lgp[grp]
        e_nv = nv[eseg]
        e_lbase = np.diff(vgp)[grp][eseg] + l_base[eseg] - e_nv

        def to_batch(local_idx):
            return np.where(local_idx < e_nv, e_vbase + local_idx, e_lbase + local_idx)
    else:
        def to_batch(local_idx):
            return e_vbase + local_idx

    src, dst, w = to_batch(gr.src), to_batch(gr.dst), gr.weight
    egrp = grp[eseg]
    if lane_nodes:  # lane nodes sit after the group's vehicle nodes: sort each group by (dst, src) again
        nmax = int(np.diff(vgp).max() + np.diff(lgp).max()) + 1
        order = np.argsort((egrp * nmax + dst) * nmax + src, kind="stable")
        src, dst, w = src[order], dst[order], w[order]
    # (without lane nodes the graphs' (state, dst, src) order is already the batch's CSR order)
    n_group = np.diff(vgp) + np.diff(lgp)
    node_base = starts_from_counts(n_group)
    per_node = np.bincount(node_base[egrp] + dst, minlength=int(n_group.sum()))
    edge_base = starts_from_counts(np.bincount(egrp, minlength=len(n_group)))
    within = np.cumsum(per_node) - np.repeat(edge_base, n_group)
    crow = np.insert(within, node_base, 0).astype(np.int64)
    return _Graph(src, dst, w, np.diff(gr.edge_ptr), crow, n_group + 1)


def _vbin_slots(veh, veh_n) -> np.ndarray:
    """[S, 6, 2] (dr, dv) of the leader/follower on the right, own and left lane; missing: (+-1, 0)."""
    s = len(veh_n)
    nv = veh_n + 1
    seg = segment_ids(nv)
    local = local_index(nv)
    dr, dl, dv = np.zeros(len(seg)), np.zeros(len(seg)), np.zeros(len(seg))
    dr[local != 0], dv[local != 0], dl[local != 0] = veh[:, 0], veh[:, 1], veh[:, 2]
    q, nb, slot = neighbour_nodes(dr, dl, seg, local, np.flatnonzero(local == 0))
    slots = np.zeros((s, VBIN_SLOTS, VBIN_FEATURES), np.float32)
    slots[:, 0::2, 0] = 1.0
    slots[:, 1::2, 0] = -1.0
    slots[seg[q], slot, 0] = dr[nb]
    slots[seg[q], slot, 1] = dv[nb]
    return slots


def _fixed_lanes(lane, lane_n, offsets) -> np.ndarray:
    """[S, 4 * len(offsets)] the features of the lane at each relative index of ``offsets``, in that order
    (zeros, the dummy values, where a state has no lane there): the fixed lane representation of Deep Sets."""
    s = len(lane_n)
    lane_seg = segment_ids(lane_n)
    cl = np.zeros((s, len(offsets), 4), np.float32)
    dl = np.rint(lane[:, 3]).astype(np.int64)
    for j, o in enumerate(offsets):
        hit = dl == o
        cl[lane_seg[hit], j] = lane[hit]
    return cl.reshape(s, -1)


def _grid_rows(veh, veh_n, state_local, config: ModelConfig) -> tuple[_Rows, np.ndarray]:
    """Social-CNN: the vehicles inside the grid and their flat cell index (state, cell, lane) per group."""
    s = len(veh_n)
    c, nl = config.grid_cells, config.grid_lanes
    seg = segment_ids(veh_n)
    col = np.clip(np.floor((veh[:, 0] + 1.0) * 0.5 * c).astype(np.int64), 0, c - 1)
    lane_col = np.rint(veh[:, 2]).astype(np.int64) + nl // 2
    keep = (lane_col >= 0) & (lane_col < nl) & (np.abs(veh[:, 0]) <= 1.0)
    out_seg = state_local[seg[keep]]
    cell = (out_seg * c + col[keep]) * nl + lane_col[keep]
    return _Rows(veh[keep, :config.vehicle_features], out_seg, np.bincount(seg[keep], minlength=s)), cell


def prepare_features(features_list, config: ModelConfig, features: FeatureConfig = FeatureConfig()) -> ModelInput:
    """One ModelInput from a list of :class:`~scene_decider.features.SceneFeatures`."""
    veh = np.concatenate([f.vehicles.reshape(-1, 4) for f in features_list]) if features_list else np.zeros((0, 4))
    lane = np.concatenate([f.lanes.reshape(-1, 4) for f in features_list]) if features_list else np.zeros((0, 4))
    veh_n = np.array([len(f.vehicles) for f in features_list], np.int64)
    lane_n = np.array([len(f.lanes) for f in features_list], np.int64)
    static = np.stack([f.static for f in features_list]) if features_list else np.zeros((0, 3))
    return prepare(veh, veh_n, lane, lane_n, static, config, features).batch(0)
