"""Deep Scene-Sets (DeepScene-Q) and its multiple-rho and not-shared ablations.

One encoder per object type (vehicles, lanes): phi_type = FC..FC, then a last layer that is ONE
parameter set for all types when ``shared_last`` (method.md: "the last layer's parameters shared");
the sum runs over all objects of all types -> rho -> concat x_static -> Q head. With ``multi_rho``
each type is summed separately and has its own rho; the outputs are concatenated.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import ModelInput
from scene_decider.models.layers import QHead, StackedLinear, StackedMLP, segment_sum, shift_segments, with_static

LANE_FEATURES = 4


class TypeEncoders(nn.Module):
    """Per-type encoders with an optionally shared last layer: returns (vehicle emb, lane emb)."""

    def __init__(self, config: ModelConfig, n: int) -> None:
        super().__init__()
        body = config.phi[:-1]
        self.veh_body = StackedMLP(n, config.vehicle_features, body)
        self.lane_body = StackedMLP(n, LANE_FEATURES, body)
        last_in_v = self.veh_body.out_dim
        last_in_l = self.lane_body.out_dim
        self.shared_last = config.shared_last
        if config.shared_last:
            self.last = StackedLinear(n, last_in_v, config.phi[-1])
        else:
            self.veh_last = StackedLinear(n, last_in_v, config.phi[-1])
            self.lane_last = StackedLinear(n, last_in_l, config.phi[-1])
        self.out_dim = config.phi[-1]

    def forward(self, veh: torch.Tensor, lane: torch.Tensor) -> torch.Tensor:
        """Embeddings [n, Nv + Nl, d] of the vehicle rows followed by the lane rows."""
        hv, hl = self.veh_body(veh), self.lane_body(lane)
        if hv.dim() == 2:  # one-layer encoders: the body is empty and returns the raw rows
            hv = hv.unsqueeze(0).expand(self._n(), -1, -1)
            hl = hl.unsqueeze(0).expand(self._n(), -1, -1)
        if self.shared_last:  # one matmul with the one shared parameter set for all object types
            return torch.relu_(self.last(torch.cat([hv, hl], 1)))
        return torch.cat([torch.relu_(self.veh_last(hv)), torch.relu_(self.lane_last(hl))], 1)

    def _n(self) -> int:
        return (self.last if self.shared_last else self.veh_last).n


class DeepSceneSetsQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.enc = TypeEncoders(config, n)
        self.multi_rho = config.multi_rho
        d = self.enc.out_dim
        if config.multi_rho:
            self.rho_veh = StackedMLP(n, d, config.rho) if config.rho else None
            self.rho_lane = StackedMLP(n, d, config.rho) if config.rho else None
            out = 2 * (config.rho[-1] if config.rho else d)
        else:
            self.rho = StackedMLP(n, d, config.rho) if config.rho else None
            out = config.rho[-1] if config.rho else d
        self.head = QHead(n, out + 3, config.head)

    def forward(self, x: ModelInput) -> torch.Tensor:
        h = self.enc(x.veh, x.lane)
        b = x.num_states
        if self.multi_rho:  # vehicles pooled into segments 0..B-1, lanes into B..2B-1
            p = segment_sum(h, torch.cat([x.veh_seg, shift_segments(x.lane_seg, b)], -1), 2 * b)
            pv, pl = p[:, :b], p[:, b:]
            if self.rho_veh is not None:
                pv, pl = self.rho_veh(pv), self.rho_lane(pl)
            h = torch.cat([pv, pl], 2)
        else:
            h = segment_sum(h, torch.cat([x.veh_seg, x.lane_seg], -1), b)
            if self.rho is not None:
                h = self.rho(h)
        return self.head(with_static(h, x.static))
