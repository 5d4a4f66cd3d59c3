"""Graph builder: edge rules against a brute-force reference, normalization, weights, lane nodes."""
import numpy as np
import pytest
import torch

from scene_decider.graphs import GraphConfig, build_graphs, dense_adjacency, dense_normalized_adjacency

D_MAX = 80.0


def random_states(seed, s=30, kmax=14):
    rng = np.random.default_rng(seed)
    veh_n = rng.integers(0, kmax, s)
    k = int(veh_n.sum())
    veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)].astype(np.float32)
    lane_n = rng.integers(3, 6, s)
    lane = np.concatenate([np.c_[np.zeros(n), np.ones(n), np.ones(n), np.arange(n) - rng.integers(0, n)] for n in lane_n]).astype(np.float32)
    return veh, veh_n, lane, lane_n


def reference_edges(rows, mode):
    """Brute force: nodes 0 = agent (0, lane 0), 1.. = rows; undirected leader/follower pairs."""
    pos = [(0.0, 0)] + [(float(r[0]), int(round(r[2]))) for r in rows]
    queries = [0] if mode == "close_agent" else range(len(pos))
    pairs = set()
    for i in queries:
        for o in (-1, 0, 1):
            lane = [j for j in range(len(pos)) if j != i and pos[j][1] == pos[i][1] + o]
            ahead = [j for j in lane if (pos[j][0], j) > (pos[i][0], i)]
            behind = [j for j in lane if (pos[j][0], j) < (pos[i][0], i)]
            if ahead:
                j = min(ahead, key=lambda j: (pos[j][0], j))
                pairs |= {(i, j), (j, i)}
            if behind:
                j = max(behind, key=lambda j: (pos[j][0], j))
                pairs |= {(i, j), (j, i)}
    return pairs


@pytest.mark.parametrize("mode", ["close_agent", "all_close"])
def test_edges_match_brute_force(mode):
    veh, veh_n, lane, lane_n = random_states(1)
    g = build_graphs(veh, veh_n, lane, lane_n, GraphConfig(edges=mode), D_MAX)
    ptr = np.concatenate([[0], np.cumsum(veh_n)])
    for s in range(len(veh_n)):
        a = dense_adjacency(g, s)
        got = {(int(j), int(i)) for i, j in zip(*np.nonzero(a)) if i != j}  # (src, dst)
        assert got == reference_edges(veh[ptr[s]:ptr[s + 1]], mode), s
        assert np.allclose(np.diag(a), 1.0)  # self-loops, weight 1
        if mode == "close_agent":
            assert len(got) <= 12


def test_close_agent_hand_made_scene():
    # agent at 0 on lane 0; vehicles: ahead/behind on own lane, ahead on left, two behind on right
    rows = np.array([[0.2, 0, 0, .45], [0.5, 0, 0, .45], [-0.1, 0, 0, .45], [0.3, 0, 1, .45],
                     [-0.2, 0, -1, .45], [-0.6, 0, -1, .45]], np.float32)
    g = build_graphs(rows, np.array([6]), None, None, GraphConfig(edges="close_agent"), D_MAX)
    a = dense_adjacency(g, 0)
    assert set(np.flatnonzero(a[0])) - {0} == {1, 3, 4, 5}
    assert np.array_equal(a, a.T)


def test_normalization_is_d_inv_sqrt_a_plus_i_d_inv_sqrt_and_matches_pyg():
    from torch_geometric.nn.conv.gcn_conv import gcn_norm

    veh, veh_n, lane, lane_n = random_states(2)
    for cfg in (GraphConfig(edges="all_close", edge_weights=True),
                GraphConfig(edges="all_close", lane_nodes=True, lane_edges="on_lane+agent+adjacent")):
        g = build_graphs(veh, veh_n, lane, lane_n, cfg, D_MAX)
        for s in range(len(veh_n)):
            a = dense_adjacency(g, s)
            d = a.sum(1)
            ref = a / np.sqrt(d)[:, None] / np.sqrt(d)[None, :]
            np.testing.assert_allclose(dense_normalized_adjacency(g, s), ref, rtol=1e-6, atol=1e-7)
            # PyG: raw edges without self-loops -> gcn_norm adds them and normalizes
            off = np.nonzero(a - np.diag(np.diag(a)))
            ei = torch.tensor(np.stack([off[1], off[0]]), dtype=torch.long)  # src = column
            ew = torch.tensor(a[off], dtype=torch.float32)
            ei2, w2 = gcn_norm(ei, ew, num_nodes=a.shape[0], add_self_loops=True)
            pyg = np.zeros_like(a)
            pyg[ei2[1].numpy(), ei2[0].numpy()] = w2.numpy()
            np.testing.assert_allclose(dense_normalized_adjacency(g, s), pyg, rtol=1e-5, atol=1e-6)


def test_inverse_distance_weights():
    rows = np.array([[0.25, 0, 0, .45], [0.0, 0, 1, .45]], np.float32)  # 20 m ahead; beside the agent
    g = build_graphs(rows, np.array([2]), None, None, GraphConfig(edges="close_agent", edge_weights=True,
                                                                  min_distance=1.0), D_MAX)
    a = dense_adjacency(g, 0)
    assert a[0, 1] == pytest.approx(1 / 20.0) and a[1, 0] == pytest.approx(1 / 20.0)
    assert a[0, 2] == pytest.approx(1.0)  # 0 m apart -> clipped at min_distance = 1 m


def test_lane_node_rules():
    rows = np.array([[0.2, 0, 0, .45], [0.1, 0, 1, .45], [0.3, 0, 5, .45]], np.float32)
    lanes = np.array([[0, 1, 1, -1], [0, 1, 1, 0], [0, 1, 1, 1]], np.float32)
    g = build_graphs(rows, np.array([3]), lanes, np.array([3]), GraphConfig(edges="none", lane_nodes=True), D_MAX)
    a = dense_adjacency(g, 0)
    assert a.shape == (7, 7)  # agent, 3 vehicles, 3 lanes
    # nodes: 0 agent (dl 0), 1 (dl 0), 2 (dl 1), 3 (dl 5: no lane), 4 lane -1, 5 lane 0, 6 lane +1
    assert {tuple(e) for e in np.argwhere(np.triu(a, 1))} == {(0, 5), (1, 5), (2, 6)}
    g2 = build_graphs(rows, np.array([3]), lanes, np.array([3]),
                      GraphConfig(edges="none", lane_nodes=True, lane_edges="agent+adjacent"), D_MAX)
    assert {tuple(e) for e in np.argwhere(np.triu(dense_adjacency(g2, 0), 1))} == {(0, 4), (0, 5), (0, 6), (4, 5), (5, 6)}


def test_vehicle_permutation_permutes_the_graph():
    veh, veh_n, _, _ = random_states(3, s=1, kmax=14)
    veh_n = np.array([len(veh)])
    perm = np.random.default_rng(0).permutation(len(veh))
    cfg = GraphConfig(edges="all_close", edge_weights=True)
    a = dense_normalized_adjacency(build_graphs(veh, veh_n, None, None, cfg, D_MAX), 0)
    b = dense_normalized_adjacency(build_graphs(veh[perm], veh_n, None, None, cfg, D_MAX), 0)
    p = np.concatenate([[0], perm + 1])
    np.testing.assert_allclose(b, a[np.ix_(p, p)], rtol=1e-6)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="edges"):
        GraphConfig(edges="everything")
    with pytest.raises(ValueError, match="lane_edges"):
        GraphConfig(lane_edges="on_lane+signs")
    with pytest.raises(ValueError, match="lane_edges must be a string"):
        GraphConfig(lane_edges=3)
    for name in ("min_distance", "ego_length"):
        for bad in (0.0, -1.0, float("nan"), float("inf"), True, "4.5"):
            with pytest.raises(ValueError, match=f"GraphConfig.{name} must be a finite number > 0"):
                GraphConfig(**{name: bad})
