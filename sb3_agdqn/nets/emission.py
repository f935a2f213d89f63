"""Old location of release 0.1.0, kept so its imports work; the code is in :mod:`sb3_agdqn.nets.agdqn.emission`."""

from sb3_agdqn.nets.agdqn.emission import EmissionNetwork

__all__ = ["EmissionNetwork"]
