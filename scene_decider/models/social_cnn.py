"""Social-CNN baseline: phi per vehicle, placed into an occupancy grid (grid_cells longitudinal cells
over [-d_max, d_max] x grid_lanes relative lanes, embeddings of vehicles in one cell summed, empty
cells 0) -> Conv2D layers (ReLU) -> flatten -> concat x_static -> Q head. The n stacked nets' kernels
are held as grouped nn.Conv2d modules (groups = n: net k's filters in block k), which equal n
separate convolutions; the forward pass computes them as below.

The grid is almost empty (at most 25 vehicles in 80 x 5 cells), so the first convolution is computed
from the occupied cells only: a linear map of a cell-wise sum, it equals the bias plus, for every
vehicle and kernel tap, that vehicle's embedding times the tap's weights added at the output cell
the tap reaches (``_first_conv``). That is the same arithmetic as the dense convolution over the
grid (test: equal to ``F.conv2d`` on the materialized grid, values and gradients) without the
[B, n * 80, 80, 5] grid (16 MB per minibatch; bench/train.py counts 542 instead of 1,489 MFLOP per
training step). The later layers are
dense convolutions of the first layer's small output, computed channels-last as one batched matmul
of the kernel windows for the n nets (``_conv_channels_last``; mkldnn's grouped convolution backward
was the slowest op left).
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
        grid = torch.relu_(self._first_conv(self.phi(x.veh), x.cell, b))  # [n, b, Ho, Wo, f] channels last
        for conv in self.convs[1:]:
            grid = torch.relu_(_conv_channels_last(grid, conv, n))
        h = grid.permute(0, 1, 4, 2, 3).reshape(n, b, -1)  # flattened (filter, row, lane) as nn.Conv2d's
        if self.rho is not None:
            h = self.rho(h)
        return self.head(with_static(h, x.static))

    def _first_conv(self, e: torch.Tensor, cell: torch.Tensor, b: int) -> torch.Tensor:
        """The first convolution of the occupancy grid from its occupied cells: [n, b, Ho, Wo, f].

        e [n, Nv, d] vehicle embeddings; cell [Nv] (or grouped [G, Nv], -1 = padding) the flat grid
        index (state * cells + column) * lanes + lane of every vehicle row.
        """
        conv, n = self.convs[0], self.n
        f, (k0, k1), (s0, s1) = conv.out_channels // n, conv.kernel_size, conv.stride
        h_out, w_out = (self.cells - k0) // s0 + 1, (self.lanes - k1) // s1 + 1
        d = e.shape[2]
        # every tap's weights side by side: [n, d, k0 * k1 * f], tap (t0, t1) in columns (t0 * k1 + t1) * f
        w = conv.weight.view(n, f, d, k0, k1).permute(0, 2, 3, 4, 1).reshape(n, d, k0 * k1 * f)
        contrib = torch.bmm(e, w).view(n, -1, f)  # row r * taps + tap: vehicle r through one tap
        state = torch.div(cell, self.cells * self.lanes, rounding_mode="floor")
        row = torch.div(cell, self.lanes, rounding_mode="floor") % self.cells
        lane = cell % self.lanes
        t0 = torch.arange(k0, device=cell.device).repeat_interleave(k1)
        t1 = torch.arange(k1, device=cell.device).repeat(k0)
        i = row.unsqueeze(-1) - t0  # [..., Nv, taps] the output row * s0 this tap reaches
        j = lane.unsqueeze(-1) - t1
        ok = ((cell.unsqueeze(-1) >= 0) & (i >= 0) & (i % s0 == 0) & (i < h_out * s0)
              & (j >= 0) & (j % s1 == 0) & (j < w_out * s1))
        target = (state.unsqueeze(-1) * h_out + torch.div(i, s0, rounding_mode="floor")) * w_out \
            + torch.div(j, s1, rounding_mode="floor")
        cells_out = b * h_out * w_out
        if cell.dim() == 1:  # one seed (policy, export): taps that miss the grid go to a dropped segment
            target = torch.where(ok, target, cells_out).reshape(-1)
            out = segment_sum(contrib, target, cells_out + 1)[:, :cells_out]
        else:  # grouped rows [G, Nv]: -1 is dropped by the pooling
            out = segment_sum(contrib, torch.where(ok, target, -1).reshape(cell.shape[0], -1), cells_out)
        return (out + conv.bias.view(n, 1, f)).view(n, b, h_out, w_out, f)


def _conv_channels_last(x: torch.Tensor, conv: nn.Conv2d, n: int) -> torch.Tensor:
    """``conv`` (n groups, no padding) on channels-last x [n, b, H, W, c] -> [n, b, Ho, Wo, f]: the
    kernel windows as rows (one strided slice per tap, side by side) times each net's weights, one
    batched matmul for the n nets (``Tensor.unfold``'s backward was 3x slower than the slices')."""
    (k0, k1), (s0, s1) = conv.kernel_size, conv.stride
    n_, b, h, w_in, c = x.shape
    f = conv.out_channels // n
    h_out, w_out = (h - k0) // s0 + 1, (w_in - k1) // s1 + 1
    taps = [x[:, :, t0:t0 + s0 * (h_out - 1) + 1:s0, t1:t1 + s1 * (w_out - 1) + 1:s1]
            for t0 in range(k0) for t1 in range(k1)]
    patches = torch.cat(taps, 4).view(n, b * h_out * w_out, k0 * k1 * c)
    w = conv.weight.view(n, f, c, k0 * k1).permute(0, 3, 2, 1).reshape(n, k0 * k1 * c, f)  # (tap, c) rows
    out = torch.baddbmm(conv.bias.view(n, 1, f), patches, w)
    return out.view(n, b, h_out, w_out, f)
