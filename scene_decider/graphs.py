"""The graph builder of Graph-Q and Deep Scene-Graphs (method.md, Graph construction).

Works on the feature arrays of :mod:`scene_decider.features` (never on SUMO objects), vectorized over
many states at once, so the trainer can build the graphs of thousands of minibatch states with a few
numpy calls and the decider builds the graph of one scene with the very same code.

Nodes of one state (local indices)::

    0            the agent; features (dr, dv, dl, length) = (0, 0, 0, ego_length / length_scale)
                 (the agent is at its own position, speed and lane by definition; its length is not
                 in the dataset, so it is the configured ``ego_length``, 4.5 m as in method.md)
    1 .. K       the K vehicles, in the row order of ``SceneFeatures.vehicles``
    K+1 .. K+L   the L lanes (only with ``lane_nodes=True``, Deep Scene-Graphs)

Vehicle edges (``edges``):
    ``close_agent``  agent <-> leader and follower on its own, left and right lane (<= 6 * 2 edges)
    ``all_close``    every vehicle node, the agent included, <-> its leader and follower on its own,
                     left and right lane (<= (K + 1) * 6 * 2 edges before removing duplicates); a
                     superset of ``close_agent``
    ``none``         no vehicle-vehicle edges (self-loops only)
"Leader" on lane dl + o is the vehicle on that lane with the smallest position ahead, "follower"
the one with the largest position behind, where positions are ordered by (dr, local index) so
that side-by-side vehicles (equal dr) are ordered deterministically. Each undirected pair is
stored once per direction (duplicates removed).

Edge weight (``edge_weights``): 1 without weights, else the inverse along-road distance
1 / max(|dr_i - dr_j| * d_max, min_distance) [1/m] (method.md: "inverse absolute distance";
``min_distance`` keeps side-by-side vehicles finite).

Lane nodes (``lane_nodes``, Deep Scene-Graphs; the paper leaves their edges open), ``lane_edges``:
    ``on_lane``        lane <-> every vehicle node on it (dl equal), the agent to its own lane
    ``agent``          lane <-> agent, for every lane
    ``on_lane+agent``  both rules
    ``adjacent`` may be appended (``on_lane+adjacent``...): lane <-> neighbouring lanes (dl +- 1)
Lane edges have weight 1. Traffic signs are not nodes: :mod:`scene_decider.features` folds every
sign into the lane features (distance to start/end), which is the paper's sign-driven lane update.

GCN normalization (Kipf & Welling): A_hat = D^-1/2 (A + I) D^-1/2 with D_ii = sum_j (A + I)_ij,
precomputed per state and stored as an edge list that includes the self-loops; an edge (src, dst,
w) means A_hat[dst, src] = w (PyG's convention: messages flow src -> dst, degree over targets).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from scene_decider.dataclass_dict import check_field_types
from scene_decider.ragged import gather_rows, local_index, ptr_from_counts, segment_ids, starts_from_counts

EDGE_MODES = ("close_agent", "all_close", "none")
LANE_EDGE_RULES = ("on_lane", "agent", "adjacent")
_DL_OFFSET = 32  # lane offsets are clipped to [-31, 31] inside the sort keys
_DL_SPAN = 64


@dataclass(frozen=True)
class GraphConfig:
    """How graphs are built from the feature arrays."""

    edges: str = "all_close"  # one of EDGE_MODES
    edge_weights: bool = False  # inverse-distance weights instead of 1
    min_distance: float = 1.0  # [m] lower bound of the distance in the inverse-distance weight
    lane_nodes: bool = False  # add one node per lane (Deep Scene-Graphs)
    lane_edges: str = "on_lane"  # '+'-joined rules from LANE_EDGE_RULES
    ego_length: float = 4.5  # [m] the agent node's length feature (method.md agent type)

    def __post_init__(self) -> None:
        if self.edges not in EDGE_MODES:
            raise ValueError(f"GraphConfig.edges must be one of {EDGE_MODES}, got {self.edges!r}")
        if not isinstance(self.lane_edges, str):
            raise ValueError(f"GraphConfig.lane_edges must be a string of '+'-joined rules, got {self.lane_edges!r}")
        rules = self.lane_edges.split("+") if self.lane_edges else []
        bad = [r for r in rules if r not in LANE_EDGE_RULES]
        if bad:
            raise ValueError(f"GraphConfig.lane_edges: unknown rule(s) {bad}; use '+'-joined {LANE_EDGE_RULES}")
        for name in ("min_distance", "ego_length"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"GraphConfig.{name} must be a finite number > 0 [m], got {value!r}")
        check_field_types(self)  # the rest (edge_weights, lane_nodes); the checks above say more for theirs


class GraphArrays(NamedTuple):
    """Normalized graphs of S states; node indices are local to each state."""

    num_nodes: np.ndarray  # int64 [S]   nodes per state (1 + K [+ L])
    edge_ptr: np.ndarray  # int64 [S+1] edges of state i are [edge_ptr[i], edge_ptr[i+1])
    src: np.ndarray  # int64 [E]   local source node (self-loops included; int32 from build_graphs_chunked)
    dst: np.ndarray  # int64 [E]   local target node
    weight: np.ndarray  # float32 [E] entry A_hat[dst, src] of D^-1/2 (A + I) D^-1/2
    raw_weight: np.ndarray  # float32 [E] entry of A + I before normalization


def neighbour_nodes(dr: np.ndarray, dl: np.ndarray, seg: np.ndarray, local: np.ndarray,
                    query: np.ndarray, offsets=(-1, 0, 1)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leaders and followers of the ``query`` nodes on their lane + each offset.

    ``dr``/``dl``/``seg``/``local`` describe N nodes (position, lane offset, state, local index).
    Returns (query node, neighbour node, slot) for every neighbour that exists; node numbers are
    positions in the input arrays; slot = 2 * offset_index + (0 leader, 1 follower).
    """
    n = len(dr)
    if n == 0 or len(query) == 0:
        e = np.zeros(0, np.int64)
        return e, e, e
    dlc = np.clip(np.rint(dl).astype(np.int64), -(_DL_OFFSET - 1), _DL_OFFSET - 1)
    group = seg.astype(np.int64) * _DL_SPAN + dlc + _DL_OFFSET
    order_pos = np.lexsort((local, dr))  # total order of (dr, local)
    rank = np.empty(n, np.int64)
    rank[order_pos] = np.arange(n)
    key = group * n + rank
    order = np.argsort(key, kind="stable")
    key_sorted, group_sorted = key[order], group[order]
    qs, nbs, slots = [], [], []
    for oi, o in enumerate(offsets):
        tgt = group[query] + o
        # a target group stays inside the same state: clipped lanes never wrap into another state
        ok_lane = np.abs(dlc[query] + o) <= _DL_OFFSET - 1
        qkey = tgt * n + rank[query]
        lead = np.searchsorted(key_sorted, qkey, side="right")
        foll = np.searchsorted(key_sorted, qkey, side="left") - 1
        for kind, pos in ((0, lead), (1, foll)):
            valid = ok_lane & (pos >= 0) & (pos < n)
            posv = np.where(valid, pos, 0)
            valid &= group_sorted[posv] == tgt
            qs.append(query[valid])
            nbs.append(order[posv[valid]])
            slots.append(np.full(int(valid.sum()), 2 * oi + kind, np.int64))
    return np.concatenate(qs), np.concatenate(nbs), np.concatenate(slots)


def build_graphs(veh: np.ndarray, veh_n: np.ndarray, lane: np.ndarray | None, lane_n: np.ndarray | None,
                 config: GraphConfig, d_max: float) -> GraphArrays:
    """Graphs of S states from their flat vehicle rows (and lane rows for lane nodes).

    ``veh`` [Nv, >=3] rows (dr, dv, dl, ...) of all states, ``veh_n`` [S] rows per state; ``lane``
    [Nl, 4] rows (d_start, d_end, valid, dl) and ``lane_n`` [S] (needed only with lane nodes).
    ``d_max`` [m] converts dr to metres for the edge weights.
    """
    veh_n = np.asarray(veh_n, np.int64)
    s = len(veh_n)
    nveh_nodes = veh_n + 1  # agent + vehicles
    if config.lane_nodes:
        if lane is None or lane_n is None:
            raise ValueError("build_graphs: lane_nodes=True needs the lane rows and counts")
        lane_n = np.asarray(lane_n, np.int64)
    else:
        lane_n = np.zeros(s, np.int64)
    num_nodes = nveh_nodes + lane_n

    # vehicle-type nodes of all states: agent first, then vehicles
    seg = segment_ids(nveh_nodes)
    local = local_index(nveh_nodes)
    is_agent = local == 0
    dr = np.zeros(len(seg), np.float64)
    dl = np.zeros(len(seg), np.float64)
    dr[~is_agent] = veh[:, 0]
    dl[~is_agent] = veh[:, 2]
    src_l, dst_l, seg_e, w_e = [], [], [], []
    if config.edges != "none":
        query = np.flatnonzero(is_agent) if config.edges == "close_agent" else np.arange(len(seg))
        qi, nj, _ = neighbour_nodes(dr, dl, seg, local, query)
        a = np.concatenate([qi, nj])
        b = np.concatenate([nj, qi])
        if config.edge_weights:
            dist = np.maximum(np.abs(dr[a] - dr[b]) * d_max, config.min_distance)
            w = 1.0 / dist
        else:
            w = np.ones(len(a))
        src_l.append(local[a])
        dst_l.append(local[b])
        seg_e.append(seg[a])
        w_e.append(w)

    if config.lane_nodes:
        rules = set(config.lane_edges.split("+")) if config.lane_edges else set()
        lseg = segment_ids(lane_n)
        llocal = local_index(lane_n) + nveh_nodes[lseg]  # lane nodes follow the vehicle nodes
        ldl = np.rint(lane[:, 3]).astype(np.int64) if len(lane) else np.zeros(0, np.int64)
        pairs = []  # (vehicle-type local, lane local, state)
        if "on_lane" in rules and len(lseg):
            # lanes of one state are unique per dl: look every vehicle node's lane up
            lkey = lseg * _DL_SPAN + np.clip(ldl, -31, 31) + _DL_OFFSET
            order = np.argsort(lkey, kind="stable")
            vkey = seg * _DL_SPAN + np.clip(np.rint(dl).astype(np.int64), -31, 31) + _DL_OFFSET
            pos = np.searchsorted(lkey[order], vkey)
            posv = np.minimum(pos, len(order) - 1)
            hit = (pos < len(order)) & (lkey[order][posv] == vkey)
            pairs.append((local[hit], llocal[order[posv[hit]]], seg[hit]))
        if "agent" in rules and len(lseg):
            pairs.append((np.zeros(len(lseg), np.int64), llocal, lseg))
        if "adjacent" in rules and len(lseg):
            lkey = lseg * _DL_SPAN + np.clip(ldl, -31, 31) + _DL_OFFSET
            order = np.argsort(lkey, kind="stable")
            pos = np.searchsorted(lkey[order], lkey + 1)
            posv = np.minimum(pos, len(order) - 1)
            hit = (pos < len(order)) & (lkey[order][posv] == lkey + 1)
            pairs.append((llocal[hit], llocal[order[posv[hit]]], lseg[hit]))
        for u, v, g in pairs:
            src_l += [u, v]
            dst_l += [v, u]
            seg_e += [g, g]
            w_e += [np.ones(len(u)), np.ones(len(u))]

    return normalize(num_nodes, src_l, dst_l, seg_e, w_e)


def normalize(num_nodes: np.ndarray, src_l, dst_l, seg_e, w_e) -> GraphArrays:
    """Remove duplicate edges, add self-loops (weight 1) and compute D^-1/2 (A + I) D^-1/2."""
    s = len(num_nodes)
    nmax = int(num_nodes.max()) if s else 1
    self_seg = segment_ids(num_nodes)
    self_loc = local_index(num_nodes)
    src = np.concatenate(src_l + [self_loc]).astype(np.int64)
    dst = np.concatenate(dst_l + [self_loc]).astype(np.int64)
    seg = np.concatenate(seg_e + [self_seg]).astype(np.int64)
    w = np.concatenate(w_e + [np.full(len(self_loc), -1.0)])  # self-loops marked, weight 1
    # unique (state, dst, src); an edge found twice (i's leader j, j's follower i) counts once
    key = (seg * nmax + dst) * nmax + src
    key_u, first = np.unique(key, return_index=True)
    src, dst, seg, w = src[first], dst[first], seg[first], w[first]
    w = np.where(w < 0, 1.0, w)
    node_base = starts_from_counts(num_nodes)
    gdst = node_base[seg] + dst
    deg = np.bincount(gdst, weights=w, minlength=int(num_nodes.sum()))
    dinv = 1.0 / np.sqrt(deg)
    gsrc = node_base[seg] + src
    norm = dinv[gdst] * w * dinv[gsrc]
    edge_ptr = ptr_from_counts(np.bincount(seg, minlength=s))
    return GraphArrays(num_nodes.astype(np.int64), edge_ptr, src, dst, norm.astype(np.float32),
                       w.astype(np.float32))


def _dense(g: GraphArrays, state: int, weights: np.ndarray) -> np.ndarray:
    """The edges of one state with the given per-edge weights as a dense [n, n] float64 matrix."""
    n = int(g.num_nodes[state])
    a = np.zeros((n, n))
    sl = slice(g.edge_ptr[state], g.edge_ptr[state + 1])
    a[g.dst[sl], g.src[sl]] = weights[sl]
    return a


def dense_normalized_adjacency(g: GraphArrays, state: int) -> np.ndarray:
    """A_hat of one state as a dense [n, n] float64 matrix (for tests and inspection)."""
    return _dense(g, state, g.weight)


def dense_adjacency(g: GraphArrays, state: int) -> np.ndarray:
    """A + I of one state (weights before normalization) as a dense [n, n] matrix."""
    return _dense(g, state, g.raw_weight)


def gather_graphs(g: GraphArrays, idx: np.ndarray) -> GraphArrays:
    """The graphs of states ``idx`` (any order, repeats allowed) from precomputed graphs."""
    idx = np.asarray(idx, np.int64)
    rows, counts = gather_rows(g.edge_ptr, idx)
    return GraphArrays(g.num_nodes[idx], ptr_from_counts(counts), g.src[rows], g.dst[rows], g.weight[rows],
                       g.raw_weight[rows])


def build_graphs_chunked(veh: np.ndarray, veh_ptr: np.ndarray, lane: np.ndarray, lane_ptr: np.ndarray,
                         config: GraphConfig, d_max: float, chunk: int = 50_000) -> GraphArrays:
    """build_graphs over all states of a flat store (rows + pointers), ``chunk`` states at a time.

    The local node numbers are stored as int32 (a state has far fewer than 2^31 nodes): the graphs of
    a whole dataset are the largest arrays a graph network's trainer holds (~24 -> 16 bytes per edge).
    """
    s = len(veh_ptr) - 1
    parts = []
    for a in range(0, s, chunk):
        b = min(a + chunk, s)
        g = build_graphs(veh[veh_ptr[a]:veh_ptr[b]], np.diff(veh_ptr[a:b + 1]),
                         lane[lane_ptr[a]:lane_ptr[b]], np.diff(lane_ptr[a:b + 1]), config, d_max)
        parts.append(g._replace(src=g.src.astype(np.int32), dst=g.dst.astype(np.int32)))
    if not parts:
        return build_graphs(veh[:0], np.zeros(0, np.int64), lane[:0], np.zeros(0, np.int64), config, d_max)
    counts = np.concatenate([np.diff(p.edge_ptr) for p in parts])
    return GraphArrays(np.concatenate([p.num_nodes for p in parts]), ptr_from_counts(counts),
                       *(np.concatenate([getattr(p, f) for p in parts]) for f in ("src", "dst", "weight", "raw_weight")))
