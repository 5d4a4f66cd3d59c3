"""Networks: permutation invariance per object type, GCN layer vs dense and PyG, shared last layer,
stacked nets independent, config round trip and the random-search space."""
import dataclasses

import numpy as np
import pytest
import torch

from scene_decider.features import SceneFeatures
from scene_decider.graphs import GraphConfig
from scene_decider.models import ARCHS, ModelConfig, build_model, prepare, prepare_features, sample_config
from scene_decider.models.layers import StackedGCNConv


def random_scene(rng, k=12, n_lanes=4):
    veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)].astype(np.float32)
    lanes = np.c_[rng.uniform(0, .2, n_lanes), rng.uniform(0, 1, n_lanes), rng.integers(0, 2, n_lanes),
                  np.arange(n_lanes) - 1].astype(np.float32)
    return SceneFeatures(veh, lanes, rng.uniform(0, 1, 3).astype(np.float32))


CONFIGS = [ModelConfig.paper(a) for a in ARCHS] + [
    ModelConfig.paper("scene_sets", multi_rho=True), ModelConfig.paper("scene_sets", shared_last=False),
    ModelConfig.paper("deepsets", closest_lanes=True), ModelConfig.paper("deepsets", all_lanes=True),
    ModelConfig.paper("gcn", graph=GraphConfig(edges="close_agent", edge_weights=True), vehicle_features=3),
    ModelConfig.paper("scene_graphs", rho=(80,), graph=GraphConfig(lane_edges="on_lane+agent+adjacent")),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: c.arch + ("-mr" if c.multi_rho else "")
                         + ("-ns" if not c.shared_last else "") + ("-cl" if c.closest_lanes else "") + ("-al" if c.all_lanes else ""))
def test_permutation_invariance_within_each_object_type(cfg):
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    model = build_model(cfg, 2).eval()
    scenes = [random_scene(rng, k=int(rng.integers(0, 15))) for _ in range(6)]
    perm_scenes = []
    for f in scenes:
        pv, pl = rng.permutation(len(f.vehicles)), rng.permutation(len(f.lanes))
        perm_scenes.append(SceneFeatures(f.vehicles[pv], f.lanes[pl], f.static))
    with torch.no_grad():
        q = model(prepare_features(scenes, cfg))
        qp = model(prepare_features(perm_scenes, cfg))
        # the result for a state does not depend on the other states of the batch
        q_single = torch.cat([model(prepare_features([f], cfg)) for f in scenes], 1)
    assert q.shape == (2, 6, 3)
    torch.testing.assert_close(q, qp, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(q, q_single, rtol=1e-5, atol=1e-5)
    # and the network does look at the objects
    moved = [SceneFeatures(f.vehicles + 0.3, f.lanes, f.static) for f in scenes]
    if cfg.arch != "vbin":  # vbin sees the 6 neighbours only; moving all of them may keep some slots
        with torch.no_grad():
            assert not torch.allclose(q, model(prepare_features(moved, cfg)))


def _graph_batch(seed=4):
    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng, k=int(rng.integers(0, 15))) for _ in range(5)]
    cfg = ModelConfig.paper("gcn", graph=GraphConfig(edges="all_close", edge_weights=True))
    return cfg, prepare_features(scenes, cfg)


def test_gcn_layer_equals_dense_reference_and_pyg():
    from torch_geometric.nn import GCNConv

    cfg, x = _graph_batch()
    torch.manual_seed(0)
    layer = StackedGCNConv(2, 4, 80)
    with torch.no_grad():
        layer.bias.normal_()
    h = torch.randn(2, x.veh.shape[0], 4, dtype=torch.float32)
    n = h.shape[1]
    a_hat = torch.zeros(n, n)
    a_hat[x.edge_dst, x.edge_src] = x.edge_w
    out = layer(h, x.adjacency())
    torch.testing.assert_close(out, layer.forward_edges(h, x.edge_src, x.edge_dst, x.edge_w), rtol=1e-5, atol=1e-5)
    # A_hat is symmetric (the sparse backward relies on it) and gradients equal the dense reference
    torch.testing.assert_close(a_hat, a_hat.T)
    hg = h.clone().requires_grad_(True)
    (layer(hg, x.adjacency()) ** 2).sum().backward()
    hd = h.clone().requires_grad_(True)
    ((torch.matmul(a_hat, torch.bmm(hd, layer.weight)) + layer.bias) ** 2).sum().backward()
    torch.testing.assert_close(hg.grad, hd.grad, rtol=1e-4, atol=1e-4)
    for k in range(2):
        dense = a_hat @ h[k] @ layer.weight[k] + layer.bias[k]
        torch.testing.assert_close(out[k], dense, rtol=1e-5, atol=1e-5)
        # PyG with the precomputed normalization
        conv = GCNConv(4, 80, normalize=False, add_self_loops=False)
        conv.lin.weight.data = layer.weight[k].T.detach().clone()
        conv.bias.data = layer.bias[k, 0].detach().clone()
        ei = torch.stack([x.edge_src, x.edge_dst])
        torch.testing.assert_close(out[k], conv(h[k], ei, x.edge_w), rtol=1e-5, atol=1e-5)
        # PyG normalizing the raw graph itself (normalize=True) gives the same layer
        conv_n = GCNConv(4, 80, normalize=True, add_self_loops=True)
        conv_n.lin.weight.data, conv_n.bias.data = conv.lin.weight.data, conv.bias.data
        keep = x.edge_src != x.edge_dst
        # recover A from A_hat: A_ij = A_hat_ij * sqrt(d_i d_j), d from the self-loop entry 1/d_i
        d = 1.0 / torch.diagonal(a_hat)
        raw_w = x.edge_w * torch.sqrt(d[x.edge_src] * d[x.edge_dst])
        out_n = conv_n(h[k], ei[:, keep], raw_w[keep])
        torch.testing.assert_close(out[k], out_n, rtol=1e-4, atol=1e-5)


def test_shared_last_layer_is_one_parameter_set():
    cfg = ModelConfig.paper("scene_sets")
    m = build_model(cfg, 2)
    names = [n for n, _ in m.named_parameters() if n.startswith("enc.")]
    assert "enc.last.weight" in names and not any("veh_last" in n or "lane_last" in n for n in names)
    assert m.enc.last.weight.shape == (2, 80, 80)
    # the gradient of the shared weight collects contributions of both object types
    f = random_scene(np.random.default_rng(1))
    for only in ("veh", "lane"):
        fv = SceneFeatures(f.vehicles if only == "veh" else f.vehicles[:0], f.lanes if only == "lane" else f.lanes[:0], f.static)
        m.zero_grad()
        m(prepare_features([fv], cfg)).sum().backward()
        assert m.enc.last.weight.grad.abs().sum() > 0
    ns = build_model(dataclasses.replace(cfg, shared_last=False), 2)
    assert ns.enc.veh_last.weight is not ns.enc.lane_last.weight
    n_shared = sum(p.numel() for p in m.parameters())
    n_sep = sum(p.numel() for p in ns.parameters())
    assert n_sep - n_shared == m.enc.last.weight.numel() + m.enc.last.bias.numel()


@pytest.mark.parametrize("arch", ARCHS)
def test_stacked_nets_are_independent(arch):
    cfg = ModelConfig.paper(arch)
    torch.manual_seed(0)
    m = build_model(cfg, 2)
    x = prepare_features([random_scene(np.random.default_rng(2))], cfg)
    m(x)[0].sum().backward()
    for name, p in m.named_parameters():
        g = p.grad
        if name.startswith("convs"):  # grouped conv: net k owns output channels [k*f, (k+1)*f)
            g = g.view(2, -1)
        assert g[1].abs().max() == 0, name
    assert any(p.grad[0].abs().max() > 0 for n, p in m.named_parameters() if not n.startswith("convs"))


def test_config_round_trip_and_search_space():
    rng = np.random.default_rng(0)
    for arch in ARCHS:
        for _ in range(5):
            c = sample_config(arch, rng)
            assert ModelConfig.from_dict(c.to_dict()) == c
            x = prepare_features([random_scene(rng)], c)
            assert build_model(c, 2)(x).shape == (2, 1, 3)
    with pytest.raises(ValueError, match="arch"):
        ModelConfig(arch="transformer")
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"arch": "gcn", "depth": 3})


@pytest.mark.parametrize("fields, message", [
    ({"rho": "abc"}, r"ModelConfig\.rho: expected a tuple"),
    ({"phi": [20, 80]}, r"ModelConfig\.phi: expected a tuple"),
    ({"phi": (20, 80.5)}, r"ModelConfig\.phi: expected an integer, got 80\.5"),
    ({"head": (True, 100)}, r"ModelConfig\.head: expected an integer, got True"),
    ({"shared_last": 1}, r"ModelConfig\.shared_last: expected true or false"),
    ({"vehicle_features": 4.0}, r"ModelConfig\.vehicle_features: expected an integer"),
    ({"graph": {"edges": "all_close"}}, r"ModelConfig\.graph: expected a GraphConfig"),
    ({"cnn_kernels": ((3,), (3, 1))}, r"ModelConfig\.cnn_kernels: expected 2 values"),
    ({"arch": 3}, r"ModelConfig\.arch: expected a string"),
])
def test_model_config_built_directly_refuses_wrong_types(fields, message):
    """Constructed in Python (not through JSON), a wrong type is refused naming the field, not run."""
    with pytest.raises(ValueError, match=message):
        ModelConfig(**fields)


def test_graph_config_refuses_wrong_types():
    with pytest.raises(ValueError, match=r"GraphConfig\.edge_weights: expected true or false"):
        GraphConfig(edge_weights="yes")
    with pytest.raises(ValueError, match=r"GraphConfig\.lane_nodes"):
        GraphConfig(lane_nodes=0)
    assert GraphConfig(min_distance=2).min_distance == 2  # an int is a number


def test_model_config_from_json_with_wrong_types_names_the_field():
    with pytest.raises(ValueError, match=r"ModelConfig\.rho: expected a tuple, got 'abc'"):
        ModelConfig.from_dict({"arch": "scene_sets", "rho": "abc"})
    with pytest.raises(ValueError, match=r"ModelConfig\.multi_rho: expected true or false"):
        ModelConfig.from_dict({"arch": "scene_sets", "multi_rho": "false"})


def test_prepare_groups_are_views_of_one_pass():
    rng = np.random.default_rng(5)
    scenes = [random_scene(rng, k=int(rng.integers(0, 10))) for _ in range(8)]
    for arch in ARCHS:
        cfg = ModelConfig.paper(arch)
        torch.manual_seed(0)
        m = build_model(cfg, 2)
        veh = np.concatenate([f.vehicles for f in scenes])
        lane = np.concatenate([f.lanes for f in scenes])
        p = prepare(veh, [len(f.vehicles) for f in scenes], lane, [len(f.lanes) for f in scenes],
                    np.stack([f.static for f in scenes]), cfg, group_size=4)
        with torch.no_grad():
            for k in range(2):
                torch.testing.assert_close(m(p.batch(k)), m(prepare_features(scenes[4 * k:4 * k + 4], cfg)))


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: c.arch + ("-mr" if c.multi_rho else "")
                         + ("-ns" if not c.shared_last else "") + ("-cl" if c.closest_lanes else "") + ("-al" if c.all_lanes else ""))
def test_grouped_seeds_equal_each_minibatch_alone(cfg):
    """K seeds' minibatches side by side (models.grouped, padded rows) through 2K stacked nets give
    each seed's two nets exactly the result of its own minibatch through a two-net model."""
    from scene_decider.models.grouped import group_seeds

    rng = np.random.default_rng(1)
    k, b, steps = 3, 4, 2
    scenes = [random_scene(rng, k=int(rng.integers(0, 15)), n_lanes=int(rng.integers(2, 6))) for _ in range(steps * k * b)]
    torch.manual_seed(0)
    stacked = build_model(cfg, 2 * k).eval()
    p = prepare(*_flat(scenes), cfg, group_size=b)
    grouped = group_seeds(p, k, lane_nodes=cfg.graph.lane_nodes)
    for t in range(steps):
        with torch.no_grad():
            q = stacked(grouped.batch(t))
        assert q.shape == (2 * k, b, 3)
        for j in range(k):
            alone = build_model(cfg, 2).eval()
            alone.load_state_dict({n: v.chunk(k, 0)[j] for n, v in stacked.state_dict().items()})
            with torch.no_grad():
                ref = alone(p.batch(t * k + j))
            torch.testing.assert_close(q[2 * j:2 * j + 2], ref, rtol=1e-5, atol=1e-6)


def _flat(scenes):
    veh = np.concatenate([f.vehicles for f in scenes])
    lane = np.concatenate([f.lanes for f in scenes])
    return (veh, np.array([len(f.vehicles) for f in scenes]), lane, np.array([len(f.lanes) for f in scenes]),
            np.stack([f.static for f in scenes]))


def _social_cnn_dense_reference(model, x):
    """The Social-CNN as written in the paper: the dense occupancy grid (embeddings summed per cell),
    every convolution with F.conv2d over the whole grid; independent of SocialCNNQ._first_conv."""
    import torch.nn.functional as F

    n, b, c, w = model.n, x.num_states, model.cells, model.lanes
    e = model.phi(x.veh)
    d = e.shape[2]
    grid = torch.zeros(n, b * c * w, d)
    for r in range(e.shape[1]):  # one vehicle at a time into its cell
        grid[:, int(x.cell[r])] += e[:, r]
    grid = grid.view(n, b, c, w, d).permute(1, 0, 4, 2, 3).reshape(b, n * d, c, w)
    for conv in model.convs:
        grid = torch.relu(F.conv2d(grid, conv.weight, conv.bias, stride=conv.stride, groups=n))
    h = grid.reshape(b, n, -1).transpose(0, 1)
    if model.rho is not None:
        h = model.rho(h)
    return model.head(torch.cat([h, x.static.unsqueeze(0).expand(n, -1, -1)], 2))


@pytest.mark.parametrize("kernels,strides", [
    (((3, 1), (3, 1)), ((2, 1), (2, 1))),  # the paper's
    (((3, 2), (2, 1)), ((1, 1), (2, 1))),  # taps across lanes, stride 1
    (((5, 1), (3, 3)), ((3, 1), (1, 1))),  # stride 3: taps that land between output rows
    (((4, 5),), ((4, 2),)),  # one layer, the kernel spans all lanes
])
def test_social_cnn_sparse_first_layer_equals_the_dense_grid_convolution(kernels, strides):
    """The first convolution from the occupied cells only equals the dense convolution of the grid:
    Q-values and every parameter's gradient, including vehicles at the grid's edges and stacked cells."""
    rng = np.random.default_rng(7)
    cfg = dataclasses.replace(ModelConfig.paper("social_cnn"), cnn_filters=(6,) * len(kernels),
                              cnn_kernels=kernels, cnn_strides=strides)
    scenes = [random_scene(rng, k=int(rng.integers(0, 20))) for _ in range(5)]
    # a vehicle exactly at the grid's longitudinal ends and lanes, and two in one cell
    scenes[0] = SceneFeatures(np.array([[-0.999, 0, -2, .5], [0.999, 0, 2, .5], [.3, .1, 0, .4], [.3005, -.1, 0, .6]],
                                       np.float32), scenes[0].lanes, scenes[0].static)
    x = prepare_features(scenes, cfg)
    assert len(x.cell) > 20
    torch.manual_seed(3)
    model = build_model(cfg, 2)
    q = model(x)
    grads = torch.autograd.grad(q.square().sum(), list(model.parameters()))
    q_ref = _social_cnn_dense_reference(model, x)
    grads_ref = torch.autograd.grad(q_ref.square().sum(), list(model.parameters()))
    torch.testing.assert_close(q, q_ref, rtol=1e-5, atol=1e-5)
    for g, g_ref in zip(grads, grads_ref):
        torch.testing.assert_close(g, g_ref, rtol=1e-4, atol=1e-5)


def test_all_lanes_deep_sets_sees_every_lane_in_a_fixed_slot():
    """The paper's Fast Lanes Deep Sets: the lane features in fixed slots by relative lane index -3..3
    (zeros where a state has no lane there); the closest-lanes baseline sees only -1..1. Oracle: the
    slots written out by hand."""
    lanes = np.array([[0.0, 0.2, 1.0, -1.0], [0.0, 1.0, 1.0, 0.0], [0.1, 0.3, 0.0, 2.0], [0.0, 0.5, 1.0, 4.0]],
                     np.float32)
    scene = SceneFeatures(np.array([[0.1, 0.0, 0.0, 0.45]], np.float32), lanes, np.array([0.8, 1.0, 1.0], np.float32))
    x = prepare_features([scene], ModelConfig.paper("deepsets", all_lanes=True))
    want = np.zeros((7, 4), np.float32)
    want[-1 + 3], want[0 + 3], want[2 + 3] = lanes[0], lanes[1], lanes[2]  # dl = 4 is beyond the slots
    np.testing.assert_array_equal(x.extra.numpy().reshape(7, 4), want)
    closest = prepare_features([scene], ModelConfig.paper("deepsets", closest_lanes=True)).extra.numpy().reshape(3, 4)
    np.testing.assert_array_equal(closest, np.stack([lanes[0], lanes[1], np.zeros(4, np.float32)]))
    assert prepare_features([scene], ModelConfig.paper("deepsets")).extra.shape[-1] == 0
    # the network reads the slots: the fast lane two to the left changes the Q-values of all_lanes only
    far = SceneFeatures(scene.vehicles, lanes[[0, 1, 3]], scene.static)  # without the lane at dl = 2
    torch.manual_seed(0)
    for cfg, differs in ((ModelConfig.paper("deepsets", all_lanes=True), True),
                         (ModelConfig.paper("deepsets", closest_lanes=True), False)):
        m = build_model(cfg, 2).eval()
        with torch.no_grad():
            q1, q2 = m(prepare_features([scene], cfg)), m(prepare_features([far], cfg))
        assert (not torch.equal(q1, q2)) == differs
    with pytest.raises(ValueError, match="exclude each other"):
        ModelConfig.paper("deepsets", all_lanes=True, closest_lanes=True)
    for arch in ("gcn", "scene_sets", "vbin"):  # an input the network would ignore is refused, not trained
        with pytest.raises(ValueError, match="inputs of deepsets only"):
            ModelConfig.paper(arch, all_lanes=True)


def test_all_lanes_variant_round_trips_through_its_group():
    from scene_decider.evaluation.groups import apply_variant, group_of

    c = apply_variant("deepsets_all_lanes", ModelConfig.paper("deepsets"))
    assert c.all_lanes and not c.closest_lanes and group_of(c) == "deepsets_all_lanes"
    assert group_of(apply_variant("deepsets", c)) == "deepsets"
    assert group_of(apply_variant("deepsets_closest_lanes", c)) == "deepsets_closest_lanes"
    assert ModelConfig.from_dict({"arch": "deepsets", "closest_lanes": False}).all_lanes is False  # older files
