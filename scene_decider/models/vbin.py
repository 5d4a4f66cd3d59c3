"""VBIN baseline: the 6 surrounding vehicles (leader and follower on own, left, right lane) as a
fixed input B x (6 x 2 + 3) = B x 15: phi (dr, dv) per slot (shared weights) -> concat in slot order
-> rho -> concat x_static -> Q head. Missing vehicles: leader (1, 0), follower (-1, 0), i.e. at range.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import VBIN_FEATURES, VBIN_SLOTS, ModelInput
from scene_decider.models.layers import QHead, StackedMLP, with_static


class VBINQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.phi = StackedMLP(n, VBIN_FEATURES, config.phi)
        self.rho = StackedMLP(n, VBIN_SLOTS * self.phi.out_dim, config.rho) if config.rho else None
        d = self.rho.out_dim if self.rho is not None else VBIN_SLOTS * self.phi.out_dim
        self.head = QHead(n, d + 3, config.head)

    def forward(self, x: ModelInput) -> torch.Tensor:
        b = x.num_states
        h = self.phi(x.extra.reshape(*x.extra.shape[:-3], b * VBIN_SLOTS, VBIN_FEATURES))
        h = h.reshape(h.shape[0], b, -1)
        if self.rho is not None:
            h = self.rho(h)
        return self.head(with_static(h, x.static))
