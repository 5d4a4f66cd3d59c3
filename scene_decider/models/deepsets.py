"""DeepSets / DeepSet-Q (and the "Deep Sets (closest lanes)" baseline).

phi per vehicle -> sum over vehicles -> rho -> concat x_static [-> + own/left/right lane features]
-> Q head (method.md, Networks). With ``closest_lanes`` the 3 x 4 lane features of the own, left and
right lane (zeros where a lane is missing) join x_static: the baseline that sees only the closest lanes.
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import CLOSEST_LANE_OFFSETS, ModelInput
from scene_decider.models.layers import QHead, StackedMLP, segment_sum, with_static


class DeepSetsQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.phi = StackedMLP(n, config.vehicle_features, config.phi)
        self.rho = StackedMLP(n, self.phi.out_dim, config.rho) if config.rho else None
        d = self.rho.out_dim if self.rho is not None else self.phi.out_dim
        extra = 4 * len(CLOSEST_LANE_OFFSETS) if config.closest_lanes else 0
        self.head = QHead(n, d + 3 + extra, config.head)
        self.closest_lanes = config.closest_lanes

    def forward(self, x: ModelInput) -> torch.Tensor:
        h = segment_sum(self.phi(x.veh), x.veh_seg, x.num_states)
        if self.rho is not None:
            h = self.rho(h)
        static = torch.cat([x.static, x.extra], -1) if self.closest_lanes else x.static
        return self.head(with_static(h, static))
