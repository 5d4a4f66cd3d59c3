"""Social-CNN baseline: phi per vehicle, placed into an occupancy grid (grid_cells longitudinal cells
over [-d_max, d_max] x grid_lanes relative lanes, embeddings of vehicles in one cell summed, empty
cells 0) -> Conv2D layers (ReLU) -> flatten -> concat x_static -> Q head. The n stacked nets run as
one grouped convolution (groups = n), which equals n separate convolutions.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import ModelInput
from scene_decider.models.layers import QHead, StackedMLP, segment_sum, with_static


class SocialCNNQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.n = n
        self.cells, self.lanes = config.grid_cells, config.grid_lanes
        self.phi = StackedMLP(n, config.vehicle_features, config.phi)
        convs, c_in, h, w = [], self.phi.out_dim, self.cells, self.lanes
        for f, k, s in zip(config.cnn_filters, config.cnn_kernels, config.cnn_strides):
            convs.append(nn.Conv2d(n * c_in, n * f, tuple(k), stride=tuple(s), groups=n))
            h, w = (h - k[0]) // s[0] + 1, (w - k[1]) // s[1] + 1
            if h <= 0 or w <= 0:
                raise ValueError("ModelConfig: Social-CNN kernels/strides leave an empty grid")
            c_in = f
        self.convs = nn.ModuleList(convs)
        self.flat = c_in * h * w
        self.rho = StackedMLP(n, self.flat, config.rho) if config.rho else None
        self.head = QHead(n, (self.rho.out_dim if self.rho is not None else self.flat) + 3, config.head)

    def forward(self, x: ModelInput) -> torch.Tensor:
        b, n = x.num_states, self.n
        e = self.phi(x.veh)  # [n, Nv, d]
        d = e.shape[2]
        grid = segment_sum(e, x.cell, b * self.cells * self.lanes)
        grid = grid.view(n, b, self.cells, self.lanes, d).permute(1, 0, 4, 2, 3).reshape(b, n * d, self.cells, self.lanes)
        for conv in self.convs:
            grid = torch.relu_(conv(grid))
        h = grid.reshape(b, n, -1).transpose(0, 1)
        if self.rho is not None:
            h = self.rho(h)
        return self.head(with_static(h, x.static))
