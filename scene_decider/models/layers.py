"""Building blocks stacked over ``n`` independent networks (the two Q-networks of clipped double Q).

Every parameter carries a leading dimension ``n``: net ``k`` uses ``weight[k]`` only, so the stacked
module computes exactly the n separate networks (with one batched matmul per layer instead of n).
Initialization per net equals ``torch.nn.Linear``'s: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
"""
from __future__ import annotations

import math

import torch
from torch import nn


class StackedLinear(nn.Module):
    """n independent affine maps: x [n, N, fin] (or a shared [N, fin]) -> [n, N, fout]."""

    def __init__(self, n: int, fin: int, fout: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(fin)
        self.weight = nn.Parameter(torch.empty(n, fin, fout).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, fout).uniform_(-bound, bound))

    @property
    def n(self) -> int:
        return self.weight.shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)


class StackedMLP(nn.Module):
    """Linear + ReLU for each width in ``dims`` (``relu_last=False`` leaves the last layer linear)."""

    def __init__(self, n: int, fin: int, dims: tuple[int, ...], relu_last: bool = True) -> None:
        super().__init__()
        widths = (fin,) + tuple(dims)
        self.layers = nn.ModuleList(StackedLinear(n, a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.relu_last = relu_last
        self.out_dim = widths[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last or self.relu_last:
                x = torch.relu_(x)
        return x


class QHead(nn.Module):
    """FC hidden layers (ReLU) then Linear(3): [n, B, fin] -> Q-values [n, B, 3]."""

    def __init__(self, n: int, fin: int, hidden: tuple[int, ...], actions: int = 3) -> None:
        super().__init__()
        self.mlp = StackedMLP(n, fin, tuple(hidden) + (actions,), relu_last=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)


def segment_sum(x: torch.Tensor, seg: torch.Tensor, num_segments: int) -> torch.Tensor:
    """Sum rows of x [n, N, d] by segment id seg [N] -> [n, num_segments, d] (empty segments are 0)."""
    out = x.new_zeros(x.shape[0], num_segments, x.shape[2])
    return out.index_add_(1, seg, x)


def with_static(h: torch.Tensor, static: torch.Tensor) -> torch.Tensor:
    """Concatenate the per-state static input [B, s] to every net's features h [n, B, d]."""
    return torch.cat([h, static.unsqueeze(0).expand(h.shape[0], -1, -1)], dim=2)


class StackedGCNConv(nn.Module):
    """GCN layer on a precomputed normalized adjacency: H' = A_hat (H W) + b, n nets stacked.

    Equals ``torch_geometric.nn.GCNConv(normalize=False, add_self_loops=False)`` fed the normalized
    edge weights (and GCNConv(normalize=True) fed the raw graph); the activation is applied outside.
    """

    def __init__(self, n: int, fin: int, fout: int) -> None:
        super().__init__()
        bound = math.sqrt(6.0 / (fin + fout))  # glorot, as GCNConv
        self.weight = nn.Parameter(torch.empty(n, fin, fout).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(n, 1, fout))

    def forward(self, h: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        hw = torch.bmm(h, self.weight)
        msg = hw.index_select(1, src) * w.view(1, -1, 1)
        out = hw.new_zeros(hw.shape).index_add_(1, dst, msg)
        return out + self.bias
