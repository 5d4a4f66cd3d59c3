"""The paper's networks, each stacked over n independent copies (the clipped double-Q pair).

``build_model(config, n)`` returns a module mapping a :class:`ModelInput` to Q-values [n, B, 3].
"""
from __future__ import annotations

from torch import nn

from scene_decider.models.config import ARCHS, ModelConfig, sample_config
from scene_decider.models.inputs import ModelInput, Prepared, prepare, prepare_features


def build_model(config: ModelConfig, n: int = 2) -> nn.Module:
    """The network of ``config.arch`` with ``n`` stacked copies (initialized from torch's RNG)."""
    from scene_decider.models.deepsets import DeepSetsQ
    from scene_decider.models.gcn import GraphQ
    from scene_decider.models.scene_graphs import DeepSceneGraphsQ
    from scene_decider.models.scene_sets import DeepSceneSetsQ
    from scene_decider.models.social_cnn import SocialCNNQ
    from scene_decider.models.vbin import VBINQ

    classes = {"deepsets": DeepSetsQ, "gcn": GraphQ, "scene_sets": DeepSceneSetsQ,
               "scene_graphs": DeepSceneGraphsQ, "vbin": VBINQ, "social_cnn": SocialCNNQ}
    return classes[config.arch](config, n)


__all__ = ["ARCHS", "ModelConfig", "ModelInput", "Prepared", "build_model", "prepare", "prepare_features",
           "sample_config"]
