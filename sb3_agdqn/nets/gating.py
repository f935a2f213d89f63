"""Old location of release 0.1.0, kept so its imports work; the code is in :mod:`sb3_agdqn.nets.agdqn.gating`."""

from sb3_agdqn.nets.agdqn.gating import GatingMechanism

__all__ = ["GatingMechanism"]
