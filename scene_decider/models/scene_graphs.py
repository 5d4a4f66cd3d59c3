"""Deep Scene-Graphs: the Deep Scene-Sets type encoders give node embeddings of all objects (agent,
vehicles, lanes), which form one graph (scene_decider.graphs, lane nodes on) -> GCN layers -> sum
over all nodes -> optional rho -> concat x_static -> Q head.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.gcn import GCNStack
from scene_decider.models.inputs import ModelInput
from scene_decider.models.layers import QHead, StackedMLP, segment_sum_node_major, with_static
from scene_decider.models.scene_sets import TypeEncoders


class DeepSceneGraphsQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.n = n
        self.enc = TypeEncoders(config, n)
        self.gcn = GCNStack(n, self.enc.out_dim, config.gcn)
        self.rho = StackedMLP(n, self.gcn.out_dim, config.rho) if config.rho else None
        d = self.rho.out_dim if self.rho is not None else self.gcn.out_dim
        self.head = QHead(n, d + 3, config.head)

    def forward(self, x: ModelInput) -> torch.Tensor:
        h = self.gcn(self.enc(x.veh, x.lane), x.adjacency())
        h = segment_sum_node_major(h, torch.cat([x.veh_seg, x.lane_seg], -1), x.num_states, self.n)
        if self.rho is not None:
            h = self.rho(h)
        return self.head(with_static(h, x.static))
