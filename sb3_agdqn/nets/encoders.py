"""Old location (release 0.1.0), kept so its imports work: see nets.baselines.drqn and nets.baselines.darqn."""

from sb3_agdqn.nets.baselines.darqn import DARQNEncoder
from sb3_agdqn.nets.baselines.drqn import FrameEncoder, nature_cnn_trunk

__all__ = ["DARQNEncoder", "FrameEncoder", "nature_cnn_trunk"]
