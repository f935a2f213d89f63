"""
Small Gymnasium wrappers used by the zoo configs and the tests.

``CartPoleNoVelocity-v1`` is CartPole-v1 without its two velocities: the observation keeps only the cart
position and the pole angle, ``[x, theta]``, so a policy must remember past steps to act well (a cheap
POMDP for the recurrent policies, as in sb3-contrib's RecurrentPPO tests). rl_zoo3 registers a
``CartPoleNoVel-v1`` of its own that zeroes the velocities and keeps 4 dimensions; this one drops them.

The id is registered when this module is imported (``sb3_agdqn.zoo`` imports it).
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register

CARTPOLE_NO_VELOCITY_ID = "CartPoleNoVelocity-v1"


class NoVelocityObservation(gym.ObservationWrapper):
    """
    Keep only some entries of a flat Box observation (by default CartPole's position and angle).

    :param env: an env with a 1-D Box observation space
    :param keep: indices of the observation entries to keep
    """

    def __init__(self, env: gym.Env, keep: tuple[int, ...] = (0, 2)) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"`env` must have a 1-D Box observation space, got {space}")
        self.keep = np.asarray(keep, dtype=np.int64)
        self.observation_space = spaces.Box(
            low=space.low[self.keep],
            high=space.high[self.keep],
            dtype=space.dtype,
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation[self.keep]


def make_cartpole_no_velocity(**kwargs: Any) -> gym.Env:
    """
    CartPole-v1 (with its 500-step limit) seeing only ``[x, theta]``.

    :param kwargs: passed to ``gym.make("CartPole-v1", ...)`` (e.g. ``render_mode``)
    """
    return NoVelocityObservation(gym.make("CartPole-v1", **kwargs))


def register_envs() -> None:
    """Register the ids of this module (idempotent)."""
    if CARTPOLE_NO_VELOCITY_ID not in gym.envs.registry:
        # A string entry point survives SubprocVecEnv workers that import this module afresh.
        register(id=CARTPOLE_NO_VELOCITY_ID, entry_point=f"{__name__}:make_cartpole_no_velocity")


register_envs()
