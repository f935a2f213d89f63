"""Old location (release 0.1.0), kept so its imports work: see nets.agdqn.attention and nets.baselines.darqn."""

from sb3_agdqn.nets.agdqn.attention import GlimpseAttention
from sb3_agdqn.nets.baselines.darqn import SoftAttention, flatten_feature_map

__all__ = ["GlimpseAttention", "SoftAttention", "flatten_feature_map"]
