"""DeepSets / DeepSet-Q (and the Fast Lanes baselines with a fixed lane representation).

phi per vehicle -> sum over vehicles -> rho -> concat x_static [-> + fixed lane features] -> Q head
(method.md, Networks). With ``closest_lanes`` the 3 x 4 lane features of the own, left and right lane
(zeros where a lane is missing) join x_static: "Deep Sets (closest lanes)", which cannot see a fast
lane two lanes away. With ``all_lanes`` the 7 x 4 features of the lanes at relative index -3..3 do:
the paper's Fast Lanes "Deep Sets with a fixed feature representation ... the exact same lane
features (if necessary filled with dummy values)" as Deep Scene-Sets get (every lane of a 4-lane road).
"""
from __future__ import annotations

import torch
from torch import nn

from scene_decider.models.config import ModelConfig
from scene_decider.models.inputs import ModelInput, fixed_lane_offsets
from scene_decider.models.layers import QHead, StackedMLP, segment_sum, with_static


class DeepSetsQ(nn.Module):
    def __init__(self, config: ModelConfig, n: int = 2) -> None:
        super().__init__()
        self.phi = StackedMLP(n, config.vehicle_features, config.phi)
        self.rho = StackedMLP(n, self.phi.out_dim, config.rho) if config.rho else None
        d = self.rho.out_dim if self.rho is not None else self.phi.out_dim
        offsets = fixed_lane_offsets(config)
        self.head = QHead(n, d + 3 + 4 * len(offsets), config.head)
        self.fixed_lanes = bool(offsets)

    def forward(self, x: ModelInput) -> torch.Tensor:
        h = segment_sum(self.phi(x.veh), x.veh_seg, x.num_states)
        if self.rho is not None:
            h = self.rho(h)
        static = torch.cat([x.static, x.extra], -1) if self.fixed_lanes else x.static
        return self.head(with_static(h, static))
