"""Gymnasium UAV obstacle-avoidance environments on pybullet; ``import uav_env`` registers the ids.

========================================  =====================================================
id                                        what
========================================  =====================================================
``UAVObstacleAvoidance-v0``               paper defaults: 227x227 RGB, 20 steps
``UAVObstacleAvoidanceSmall-v0``          the same at 64x64, sized for CPU training
``UAVObstacleAvoidanceDynamic-v0``        227x227, 4 of the obstacles move laterally between steps
========================================  =====================================================

All accept the keyword arguments of :class:`UAVObstacleAvoidanceEnv` through ``gym.make(id, **kwargs)``.
"""

from gymnasium.envs.registration import register, registry

from uav_env.course import APPEARANCE_TABLE, Course, Difficulty, Layout, Solution, generate_layout, solve
from uav_env.obstacle_avoidance import UAVObstacleAvoidanceEnv

__all__ = [
    "APPEARANCE_TABLE",
    "ENV_IDS",
    "Course",
    "Difficulty",
    "Layout",
    "Solution",
    "UAVObstacleAvoidanceEnv",
    "generate_layout",
    "solve",
]

MAX_EPISODE_STEPS = 20
ENV_IDS: dict[str, dict] = {
    "UAVObstacleAvoidance-v0": {},
    "UAVObstacleAvoidanceSmall-v0": {"image_size": 64},
    "UAVObstacleAvoidanceDynamic-v0": {"dynamic_obstacles": 4},
}

for _id, _kwargs in ENV_IDS.items():
    if _id not in registry:  # importing twice (e.g. reloads) must not warn
        register(
            id=_id,
            entry_point="uav_env.obstacle_avoidance:UAVObstacleAvoidanceEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs=_kwargs,
        )
