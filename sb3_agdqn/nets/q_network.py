"""Old location of release 0.1.0, kept so its imports work; the code is in :mod:`sb3_agdqn.nets.q_head`."""

from sb3_agdqn.nets.q_head import NoisyLinear, QHead

__all__ = ["NoisyLinear", "QHead"]
