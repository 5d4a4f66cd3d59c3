"""Building blocks stacked over ``n`` independent networks (the two Q-networks of clipped double Q).

Every parameter carries a leading dimension ``n``: net ``k`` uses ``weight[k]`` only, so the stacked
module computes exactly the n separate networks (with one batched matmul per layer instead of n).
Initialization per net equals ``torch.nn.Linear``'s: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).

Input groups (K seeds trained together, scene_decider.training): object rows may carry a leading
group dimension G that divides n, ``x [G, N, fin]``; group g feeds nets g*m .. g*m + m - 1 (m = n / G,
2 for the clipped double-Q pair of one seed). Segment ids are then ``[G, N]`` with -1 for padding rows
(a group's rows are padded to the longest group); padding rows are dropped by the pooling.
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
        elif x.shape[0] != self.n:
            x = expand_groups(x, self.n)
        return torch.baddbmm(self.bias, x, self.weight)


def expand_groups(x: torch.Tensor, n: int) -> torch.Tensor:
    """[G, ...] -> [n, ...]: each group's slice repeated for its n / G nets (a copy)."""
    g = x.shape[0]
    if n % g:
        raise ValueError(f"{g} input groups do not divide {n} stacked nets")
    return x.unsqueeze(1).expand(g, n // g, *x.shape[1:]).reshape(n, *x.shape[1:])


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


def _one_hot(seg: torch.Tensor, num_segments, dtype) -> torch.Tensor:
    return (seg.unsqueeze(0) == torch.arange(num_segments, device=seg.device).unsqueeze(1)).to(dtype)


def scatter_rows(x: torch.Tensor, index: torch.Tensor, num_rows, dim: int) -> torch.Tensor:
    """Sum the slices of x along ``dim`` (0 or 1) into ``num_rows`` rows by ``index``.

    ``index_add_`` in training and inference; a one-hot matmul while exporting to ONNX (the ONNX
    exporter's index_add drops duplicate indices).
    """
    if torch.onnx.is_in_onnx_export():
        p = _one_hot(index, num_rows, x.dtype)
        return torch.matmul(p, x)  # dim 1 of [n, N, d] or dim 0 of [N, d]
    shape = list(x.shape)
    shape[dim] = num_rows
    return x.new_zeros(shape).index_add_(dim, index, x)


def _group_index(seg: torch.Tensor, reps: int, num_segments: int) -> torch.Tensor:
    """Flat row index into [G * reps * (num_segments + 1)] for grouped segment ids seg [G, N].

    Row r of group g, copy j (0 <= j < reps) goes to ((g * reps + j) * (num_segments + 1) + seg[g, r]);
    padding (-1) goes to the extra last segment of its block, which the caller drops.
    """
    g = seg.shape[0]
    s = torch.where(seg < 0, num_segments, seg)
    base = torch.arange(g * reps, device=seg.device).view(g, reps, 1) * (num_segments + 1)
    return (s.unsqueeze(1) + base).reshape(-1)


def segment_sum(x: torch.Tensor, seg: torch.Tensor, num_segments: int) -> torch.Tensor:
    """Sum rows of x [n, N, d] by segment id seg [N] -> [n, num_segments, d] (empty segments are 0).

    Grouped ids seg [G, N] (-1 = padding): net i sums the rows by the ids of its group i // (n / G).
    """
    n, rows, d = x.shape
    if seg.dim() == 1:
        if torch.onnx.is_in_onnx_export():
            return scatter_rows(x, seg, num_segments, 1)
        # one index_add over the flat [n * N, d] rows (2-3x faster than index_add along dim 1; the
        # same additions in the same order)
        idx = (seg.unsqueeze(0) + torch.arange(n, device=seg.device).unsqueeze(1) * num_segments).view(-1)
        out = x.new_zeros(n * num_segments, d).index_add_(0, idx, x.reshape(n * rows, d))
        return out.view(n, num_segments, d)
    idx = _group_index(seg, n // seg.shape[0], num_segments)
    out = x.new_zeros(n * (num_segments + 1), d).index_add_(0, idx, x.reshape(n * rows, d))
    return out.view(n, num_segments + 1, d)[:, :num_segments]


def segment_sum_node_major(x: torch.Tensor, seg: torch.Tensor, num_segments: int, n: int) -> torch.Tensor:
    """Sum rows of a node-major x [N, n * d] by segment -> net-major [n, num_segments, d].

    Grouped ids seg [G, N]: x is [G * N, (n / G) * d] (group g's nodes in rows g*N..), see
    :meth:`StackedGCNConv.forward_node_major`.
    """
    if seg.dim() == 1:
        out = scatter_rows(x, seg, num_segments, 0)
        return out.view(num_segments, n, -1).transpose(0, 1)
    g = seg.shape[0]
    idx = _group_index(seg, 1, num_segments)
    out = x.new_zeros(g * (num_segments + 1), x.shape[1]).index_add_(0, idx, x)
    out = out.view(g, num_segments + 1, n // g, -1)[:, :num_segments]
    return out.permute(0, 2, 1, 3).reshape(n, num_segments, -1)


def shift_segments(seg: torch.Tensor, offset: int) -> torch.Tensor:
    """Segment ids + offset, keeping the padding id -1 of grouped ids."""
    return seg + offset if seg.dim() == 1 else torch.where(seg < 0, seg, seg + offset)


def with_static(h: torch.Tensor, static: torch.Tensor) -> torch.Tensor:
    """Concatenate the per-state static input [B, s] (or grouped [G, B, s]) to every net's h [n, B, d]."""
    if static.dim() == 3:
        return torch.cat([h, expand_groups(static, h.shape[0])], dim=2)
    return torch.cat([h, static.unsqueeze(0).expand(h.shape[0], -1, -1)], dim=2)


#: when a list, every sparse A_hat matmul appends (rows, cols, nnz, dense columns) — bench/train.py
#: uses it to replace the dense-equivalent FLOPs torch's flop counter assigns to a sparse matmul
SPMM_LOG: list | None = None


def _log_spmm(a: torch.Tensor, x: torch.Tensor) -> None:
    if SPMM_LOG is not None and a.layout == torch.sparse_csr:
        SPMM_LOG.append((a.shape[0], a.shape[1], int(a._nnz()), x.shape[1]))


class _SymmetricSpMM(torch.autograd.Function):
    """Y = A X for a symmetric sparse A (so dL/dX = A dL/dY, no transpose needed)."""

    @staticmethod
    def forward(ctx, a, x):  # noqa: D102
        ctx.a = a
        _log_spmm(a, x)
        return a @ x

    @staticmethod
    def backward(ctx, g):
        _log_spmm(ctx.a, g)
        return None, ctx.a @ g


def symmetric_spmm(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """A @ x for the (always symmetric) normalized adjacency A_hat as CSR; differentiable in x."""
    if not (torch.is_grad_enabled() and x.requires_grad):
        _log_spmm(a, x)
        return a @ x  # inference / export (a dense A_hat works too)
    return _SymmetricSpMM.apply(a, x)


class StackedGCNConv(nn.Module):
    """GCN layer on a precomputed normalized adjacency: H' = A_hat (H W) + b, n nets stacked.

    Equals ``torch_geometric.nn.GCNConv(normalize=False, add_self_loops=False)`` fed the normalized
    edge weights (and GCNConv(normalize=True) fed the raw graph); the activation is applied outside.
    ``adj`` is the batch's A_hat as a sparse CSR tensor (``ModelInput.adjacency()``); the n nets'
    H W share one sparse matmul ([N, n * d]). A_hat is symmetric (graphs.py builds undirected edges
    with symmetric weights), which the backward pass uses.
    """

    def __init__(self, n: int, fin: int, fout: int) -> None:
        super().__init__()
        bound = math.sqrt(6.0 / (fin + fout))  # glorot, as GCNConv
        self.weight = nn.Parameter(torch.empty(n, fin, fout).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(n, 1, fout))

    def forward(self, h: torch.Tensor, adj: torch.Tensor) -> torch.Tensor:
        """h [n, N, fin] (net-major) -> A_hat (h W) + b as [n, N, fout]."""
        n, nodes, _ = h.shape
        return self.forward_node_major(h, adj).view(nodes, n, -1).transpose(0, 1)

    def forward_node_major(self, h: torch.Tensor, adj: torch.Tensor) -> torch.Tensor:
        """Same layer, output node-major [N, n * fout] (net k in columns k*fout..), no transposes after
        the sparse matmul; the pooling of GCNStack reads this layout directly.

        With G input groups (``adj`` block-diagonal over G * N rows, group g's nodes in rows g*N..) the
        output is [G * N, m * fout], m = n / G: group g's nets side by side in the columns.
        """
        n, nodes, _ = h.shape
        hw = torch.bmm(h, self.weight)  # [n, N, d]
        d = hw.shape[2]
        g = adj.shape[0] // nodes if nodes else 1
        if g == 1:
            x = hw.transpose(0, 1).reshape(nodes, n * d)
            return symmetric_spmm(adj, x) + self.bias.transpose(0, 1).reshape(1, n * d)
        m = n // g
        x = hw.view(g, m, nodes, d).transpose(1, 2).reshape(g * nodes, m * d)
        y = symmetric_spmm(adj, x).view(g, nodes, m * d) + self.bias.view(g, 1, m * d)
        return y.view(g * nodes, m * d)

    def forward_edges(self, h: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Reference path on the edge list (gather, scale, scatter-add); same result as forward."""
        hw = torch.bmm(h, self.weight)
        msg = hw.index_select(1, src) * w.view(1, -1, 1)
        return hw.new_zeros(hw.shape).index_add_(1, dst, msg) + self.bias
