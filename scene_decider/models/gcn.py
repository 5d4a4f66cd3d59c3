"""GCN / Graph-Q: phi per node -> GCN layers on D^-1/2 (A + I) D^-1/2 -> sum -> [rho] -> Q head.

Nodes are the agent and the vehicles (scene_decider.graphs); the adjacency is precomputed per state
by the graph builder and arrives as a normalized edge list in ModelInput.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import ModelInput
from scene_decider.models.layers import QHead, StackedGCNConv, StackedMLP, segment_sum_node_major, with_static


class GCNStack(nn.Module):
    """ReLU(GCN) layers of the given widths."""

    def __init__(self, n: int, fin: int, dims: tuple[int, ...]) -> None:
        super().__init__()
        widths = (fin,) + tuple(dims)
        self.layers = nn.ModuleList(StackedGCNConv(n, a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.out_dim = widths[-1]

    def forward(self, h, adj):
        """h [n, N, fin] -> node-major [N, n * out_dim] (ReLU after every layer); with G input groups
        [G * N, (n / G) * out_dim]."""
        n, nodes, _ = h.shape
        g = adj.shape[0] // nodes if nodes else 1  # input groups (seeds), see layers.py
        for i, layer in enumerate(self.layers):
            if i and g == 1:
                h = h.view(nodes, n, -1).transpose(0, 1)
            elif i:
                h = h.view(g, nodes, n // g, -1).permute(0, 2, 1, 3).reshape(n, nodes, -1)
            h = torch.relu_(layer.forward_node_major(h, adj))
        return h


class GraphQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.n = n
        self.phi = StackedMLP(n, config.vehicle_features, config.phi)
        self.gcn = GCNStack(n, self.phi.out_dim, config.gcn)
        self.rho = StackedMLP(n, self.gcn.out_dim, config.rho) if config.rho else None
        d = self.rho.out_dim if self.rho is not None else self.gcn.out_dim
        self.head = QHead(n, d + 3, config.head)

    def forward(self, x: ModelInput) -> torch.Tensor:
        h = self.gcn(self.phi(x.veh), x.adjacency())
        h = segment_sum_node_major(h, x.veh_seg, x.num_states, self.n)
        if self.rho is not None:
            h = self.rho(h)
        return self.head(with_static(h, x.static))
