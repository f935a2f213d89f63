"""Old location (release 0.1.0), kept so its imports work: see nets.agdqn.spatial_transformer."""

from sb3_agdqn.nets.agdqn.spatial_transformer import (
    SpatialTransformer,
    glimpse_coverage,
    glimpse_theta,
    initial_locations,
)

__all__ = ["SpatialTransformer", "glimpse_coverage", "glimpse_theta", "initial_locations"]
