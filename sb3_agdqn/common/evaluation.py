"""
The one episode loop of the library and its one metric summary.

- :func:`evaluate_episodes`: episodes of any policy with the SB3 ``predict`` interface (trained models,
  recurrent ones with their state and ``episode_start`` carried; the env's reference policies), the paper's
  metrics per episode; an optional ``step_callback`` sees every step (the failure analysis reads the glimpse
  locations from it). Evaluation, the anchors and the failure analysis all run through it.
- :func:`episode_means`: the means of those metrics, NaN where no episode reported one;
  :func:`summarize` is the same for the logger (unreported metrics left out).
- :class:`EpisodeRecord` and the accumulator the callbacks share.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_agdqn.common.uav import INFO_COLLISION, INFO_FLIGHT_DISTANCE, INFO_SUCCESS, episode_outcome

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

# info keys of uav_env (and of SB3/HER for is_success)
FLIGHT_DISTANCE_KEY = INFO_FLIGHT_DISTANCE
SUCCESS_KEY = INFO_SUCCESS
COLLISION_KEY = INFO_COLLISION


@dataclass
class EpisodeRecord:
    """One finished episode (NaN where the env's ``info`` lacks the key)."""

    env_index: int
    timestep: int
    length: int
    episode_return: float
    discounted_return: float
    flight_distance: float
    success: float
    collision: float


class _EpisodeAccumulator:
    """Running return, discounted return and length per env of a VecEnv."""

    def __init__(self, n_envs: int, gamma: float) -> None:
        self.gamma = float(gamma)
        self.returns = np.zeros(n_envs, dtype=np.float64)
        self.discounted = np.zeros(n_envs, dtype=np.float64)
        self.discount = np.ones(n_envs, dtype=np.float64)  # gamma^t for the next reward
        self.lengths = np.zeros(n_envs, dtype=np.int64)

    def add(self, index: int, reward: float) -> None:
        self.returns[index] += reward
        self.discounted[index] += self.discount[index] * reward
        self.discount[index] *= self.gamma
        self.lengths[index] += 1

    def finish(self, index: int, info: dict[str, Any], timestep: int) -> EpisodeRecord:
        record = EpisodeRecord(
            env_index=index,
            timestep=timestep,
            length=int(self.lengths[index]),
            episode_return=float(self.returns[index]),
            discounted_return=float(self.discounted[index]),
            flight_distance=_info_float(info, FLIGHT_DISTANCE_KEY),
            success=_info_float(info, SUCCESS_KEY),
            collision=_info_float(info, COLLISION_KEY),
        )
        self.returns[index] = self.discounted[index] = 0.0
        self.discount[index] = 1.0
        self.lengths[index] = 0
        return record


def _info_float(info: dict[str, Any], key: str) -> float:
    value = info.get(key)
    return float("nan") if value is None else float(value)


def nan_mean(values: Sequence[float] | np.ndarray) -> float:
    """Mean of the values that are not NaN; NaN when there are none (no warning)."""
    array = np.asarray(values, dtype=np.float64)
    array = array[~np.isnan(array)]
    return float(array.mean()) if array.size else math.nan


# The arrays of evaluate_episodes -> the names of their means (the logger's keys), in logging order.
MEAN_NAMES = {
    "returns": "return",
    "discounted_returns": "discounted_return",
    "lengths": "length",
    "flight_distance": "flight_distance",
    "success": "success_rate",
    "collision": "collision_rate",
}


def episode_means(episodes: dict[str, np.ndarray]) -> dict[str, float]:
    """
    The one metric summary: means over episodes of :func:`evaluate_episodes`' arrays, with the logger's key
    names; NaN for a metric no episode reported.

    :return: ``return``, ``discounted_return``, ``length``, ``flight_distance``, ``success_rate``, ``collision_rate``
    """
    return {name: nan_mean(episodes[key]) for key, name in MEAN_NAMES.items()}


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """
    :func:`episode_means` of finished episodes, leaving out the metrics no episode reported.

    :param records: finished episodes
    :return: ``return``, ``discounted_return``, ``length``, ``flight_distance``, ``success_rate``, ``collision_rate``
    """
    means = episode_means(episode_arrays(records))
    return {key: value for key, value in means.items() if not math.isnan(value)}



def _columns(records: Sequence[EpisodeRecord]) -> dict[str, np.ndarray]:
    names = list(EpisodeRecord.__dataclass_fields__)
    return {name: np.asarray([getattr(r, name) for r in records]) for name in names}


class Actor(Protocol):
    """Anything with SB3's ``predict``: a trained model, or one of the env's reference policies."""

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]: ...


def evaluate_episodes(
    model: BaseAlgorithm | Actor,
    env: gym.Env | VecEnv,
    n_episodes: int = 10,
    deterministic: bool = True,
    gamma: float | None = None,
    step_callback: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, np.ndarray]:
    """
    Run ``n_episodes`` episodes with ``model.predict`` (recurrent state and ``episode_start`` carried) and
    return the paper's metrics per episode.

    Episodes are spread over the envs of a VecEnv as in SB3's ``evaluate_policy`` (a fixed number per env,
    so short episodes are not over-represented).

    :param model: a trained model (any SB3 algorithm; recurrent ones get their state back) or
        :class:`AlwaysForwardPolicy`
    :param env: a gymnasium env (wrapped in a ``DummyVecEnv``) or a VecEnv
    :param n_episodes: number of episodes
    :param deterministic: greedy actions
    :param gamma: discount of the discounted return; ``None``: ``model.gamma``
    :param step_callback: called after every step with ``previous_state`` (the state passed to ``predict``),
        ``state`` (the one it returned), ``episode_starts`` (passed with it), ``actions``, ``dones``, ``infos``
    :return: arrays of length ``n_episodes``: ``returns``, ``discounted_returns``, ``lengths``, ``success``,
        ``flight_distance``, ``collision`` (NaN where the env does not report it), ``outcomes`` (strings, see
        :func:`episode_outcome`)
    """
    if n_episodes < 1:
        raise ValueError(f"`n_episodes` must be >= 1, got {n_episodes}")
    if not isinstance(env, VecEnv):
        gym_env = env  # the lambda does not keep the narrowed type
        env = DummyVecEnv([lambda: Monitor(gym_env)])
    gamma = float(getattr(model, "gamma", 1.0)) if gamma is None else gamma
    n_envs = env.num_envs
    targets = np.array([(n_episodes + i) // n_envs for i in range(n_envs)], dtype=np.int64)
    counts = np.zeros(n_envs, dtype=np.int64)
    accumulator = _EpisodeAccumulator(n_envs, gamma)
    records: list[EpisodeRecord] = []
    outcomes: list[str] = []
    observations = env.reset()
    state = None
    episode_starts = np.ones(n_envs, dtype=bool)
    steps = 0
    while (counts < targets).any():
        previous_state, starts = state, episode_starts
        actions, state = model.predict(
            observations,  # type: ignore[arg-type]
            state=state,
            episode_start=episode_starts,
            deterministic=deterministic,
        )
        observations, rewards, dones, infos = env.step(actions)
        if step_callback is not None:
            step_callback(
                dict(previous_state=previous_state, state=state, episode_starts=starts, actions=actions, dones=dones,
                     infos=infos)
            )
        steps += n_envs
        episode_starts = np.asarray(dones, dtype=bool)
        for index in range(n_envs):
            if counts[index] >= targets[index]:
                continue
            accumulator.add(index, float(rewards[index]))
            if dones[index]:
                records.append(accumulator.finish(index, infos[index], steps))
                outcomes.append(episode_outcome(infos[index], int(np.asarray(actions).reshape(-1)[index])))
                counts[index] += 1
    return {**episode_arrays(records), "outcomes": np.asarray(outcomes, dtype=str)}


def episode_arrays(records: Sequence[EpisodeRecord]) -> dict[str, np.ndarray]:
    """The per-episode arrays of :func:`evaluate_episodes` (without ``outcomes``) from finished episodes."""
    columns = _columns(records)
    return {
        "returns": columns["episode_return"].astype(np.float64),
        "discounted_returns": columns["discounted_return"].astype(np.float64),
        "lengths": columns["length"].astype(np.int64),
        "success": columns["success"].astype(np.float64),
        "flight_distance": columns["flight_distance"].astype(np.float64),
        "collision": columns["collision"].astype(np.float64),
    }
