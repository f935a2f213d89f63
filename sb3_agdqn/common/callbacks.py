"""
The paper's episode metrics, during training and in evaluation.

- :class:`EpisodeMetricsCallback`: per finished episode and per env, the return, the discounted return
  ``sum_t gamma^t r_t`` (the paper's first metric), the length, the flight distance (``info["flight_distance"]``,
  its second), success (``info["is_success"]``) and collision (``info["collision"]``); windowed means go to
  the SB3 logger under ``episode/...`` (so TensorBoard and CSV get them), the raw records stay in
  :attr:`EpisodeMetricsCallback.episodes`.
- :func:`evaluate_episodes`: the same metrics from a policy run with ``model.predict`` (recurrent state and
  ``episode_start`` carried along), one entry per episode.
- :class:`EpisodeEvalCallback`: SB3's :class:`EvalCallback` (which already logs ``eval/success_rate`` when
  ``info`` has ``is_success``) that also logs ``eval/discounted_return``, ``eval/flight_distance``,
  ``eval/collision_rate`` and ``eval/success_rate``. ``python -m sb3_agdqn.zoo train`` uses it for ``--eval-freq``.

Metrics an env does not report (CartPole has no flight distance) are NaN in the records and not logged.
"""

import csv
import os
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

# info keys of uav_env (and of SB3/HER for is_success)
FLIGHT_DISTANCE_KEY = "flight_distance"
SUCCESS_KEY = "is_success"
COLLISION_KEY = "collision"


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


def _nanmean(values: Sequence[float]) -> float | None:
    array = np.asarray(values, dtype=np.float64)
    array = array[~np.isnan(array)]
    return float(array.mean()) if array.size else None


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """
    Means over episodes, with the logger's key names (metrics no episode reported are left out).

    :param records: finished episodes
    :return: ``return``, ``discounted_return``, ``length``, ``flight_distance``, ``success_rate``, ``collision_rate``
    """
    columns = {
        "return": [r.episode_return for r in records],
        "discounted_return": [r.discounted_return for r in records],
        "length": [float(r.length) for r in records],
        "flight_distance": [r.flight_distance for r in records],
        "success_rate": [r.success for r in records],
        "collision_rate": [r.collision for r in records],
    }
    means = {key: _nanmean(values) for key, values in columns.items()}
    return {key: value for key, value in means.items() if value is not None}


class EpisodeMetricsCallback(BaseCallback):
    """
    Logs the paper's metrics per finished episode, for any SB3 algorithm and any number of envs.

    In a zoo YAML: ``callback: [sb3_agdqn.common.callbacks.EpisodeMetricsCallback: {window: 100}]``.

    Rewards are the env's own (``VecNormalize.get_original_reward`` when rewards are normalised).

    :param gamma: discount of the discounted return; ``None``: the algorithm's ``gamma``
    :param window: number of most recent episodes in the logged means
    :param log_prefix: logger key prefix
    :param csv_path: if set, every finished episode is also appended as a row to this CSV file (the zoo sets
        ``<run folder>/episodes.csv``)
    :param verbose: 1 prints one line per finished episode
    """

    def __init__(
        self,
        gamma: float | None = None,
        window: int = 100,
        log_prefix: str = "episode",
        csv_path: str | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if gamma is not None and not 0.0 <= gamma <= 1.0:
            raise ValueError(f"`gamma` must be in [0, 1] or None, got {gamma}")
        if window < 1:
            raise ValueError(f"`window` must be >= 1, got {window}")
        self.gamma = gamma
        self.window = window
        self.log_prefix = log_prefix
        self.csv_path = csv_path
        self.episodes: list[EpisodeRecord] = []
        self._recent: deque[EpisodeRecord] = deque(maxlen=window)
        self._accumulator: _EpisodeAccumulator | None = None

    def _on_training_start(self) -> None:
        gamma = self.gamma if self.gamma is not None else float(getattr(self.model, "gamma", 1.0))
        n_envs = self.training_env.num_envs
        # Resuming with the same callback keeps the records; a new env count restarts the running sums.
        if self._accumulator is None or len(self._accumulator.returns) != n_envs or self._accumulator.gamma != gamma:
            self._accumulator = _EpisodeAccumulator(n_envs, gamma)

    @property
    def effective_gamma(self) -> float | None:
        """The discount in use (known once training started)."""
        return None if self._accumulator is None else self._accumulator.gamma

    def _rewards(self) -> np.ndarray:
        vec_normalize = self.model.get_vec_normalize_env() if self.model is not None else None
        if isinstance(vec_normalize, VecNormalize) and vec_normalize.norm_reward:
            return np.asarray(vec_normalize.get_original_reward(), dtype=np.float64).reshape(-1)
        return np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)

    def _on_step(self) -> bool:
        assert self._accumulator is not None
        rewards = self._rewards()
        dones = np.asarray(self.locals["dones"]).reshape(-1)
        infos: list[dict[str, Any]] = self.locals["infos"]
        finished: list[EpisodeRecord] = []
        for index in range(len(dones)):
            self._accumulator.add(index, float(rewards[index]))
            if dones[index]:
                record = self._accumulator.finish(index, infos[index], self.num_timesteps)
                finished.append(record)
                if self.verbose >= 1:
                    print(f"episode {len(self.episodes) + len(finished)} (env {index}): {asdict(record)}")
        if finished:
            self.episodes.extend(finished)
            self._recent.extend(finished)
            self._log()
            if self.csv_path is not None:
                self._write_csv(finished)
        return True

    def _write_csv(self, records: list[EpisodeRecord]) -> None:
        assert self.csv_path is not None
        new_file = not os.path.exists(self.csv_path)
        with open(self.csv_path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(EpisodeRecord.__dataclass_fields__))
            if new_file:
                writer.writeheader()
            writer.writerows(asdict(record) for record in records)

    def _log(self) -> None:
        # Recorded at every episode end; the algorithm dumps the latest values with its own log interval.
        for key, value in summarize(list(self._recent)).items():
            self.logger.record(f"{self.log_prefix}/{key}", value)
        self.logger.record(f"{self.log_prefix}/count", len(self.episodes))

    def as_dict(self) -> dict[str, np.ndarray]:
        """The raw records as columns (``timestep``, ``env_index``, ``episode_return``, ...)."""
        return _columns(self.episodes)


# How an episode ended, from its last info and action (UAV env: action 2 is forward). "unknown" where the env's
# info has no ``collided_with`` (envs other than the UAV env).
EPISODE_OUTCOMES = ("success", "forward_into_obstacle", "sideways_into_obstacle", "into_wall", "time_out")
FORWARD_ACTION = 2


def episode_outcome(info: dict[str, Any], last_action: int) -> str:
    """
    How an episode of the UAV env ended: one of :data:`EPISODE_OUTCOMES`, or ``"unknown"``.

    :param info: the ``info`` of the episode's last step
    :param last_action: the action of the episode's last step
    """
    if "collided_with" not in info:
        return "unknown"
    if info.get("is_success"):
        return "success"
    hit = info["collided_with"]
    if hit == "wall":
        return "into_wall"
    if hit == "obstacle":
        return "forward_into_obstacle" if int(last_action) == FORWARD_ACTION else "sideways_into_obstacle"
    return "time_out"


class AlwaysForwardPolicy:
    """The UAV env's always-forward reference policy, with the ``predict`` interface of :func:`evaluate_episodes`."""

    gamma = 0.999

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return np.full((len(observation),), FORWARD_ACTION), state


def _columns(records: Sequence[EpisodeRecord]) -> dict[str, np.ndarray]:
    names = list(EpisodeRecord.__dataclass_fields__)
    return {name: np.asarray([getattr(r, name) for r in records]) for name in names}


def evaluate_episodes(
    model: "BaseAlgorithm | AlwaysForwardPolicy",
    env: gym.Env | VecEnv,
    n_episodes: int = 10,
    deterministic: bool = True,
    gamma: float | None = None,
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
        actions, state = model.predict(
            observations,  # type: ignore[arg-type]
            state=state,
            episode_start=episode_starts,
            deterministic=deterministic,
        )
        observations, rewards, dones, infos = env.step(actions)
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
    columns = _columns(records)
    return {
        "returns": columns["episode_return"].astype(np.float64),
        "discounted_returns": columns["discounted_return"].astype(np.float64),
        "lengths": columns["length"].astype(np.int64),
        "success": columns["success"].astype(np.float64),
        "flight_distance": columns["flight_distance"].astype(np.float64),
        "collision": columns["collision"].astype(np.float64),
        "outcomes": np.asarray(outcomes, dtype=str),
    }


class EpisodeEvalCallback(EvalCallback):
    """
    SB3's :class:`EvalCallback` that also logs the paper's metrics of the evaluation episodes:
    ``eval/discounted_return``, ``eval/flight_distance``, ``eval/collision_rate`` (and ``eval/success_rate``,
    which SB3 logs itself when ``info`` has ``is_success``). The per-evaluation means are kept in
    :attr:`evaluation_metrics` (a list of ``(num_timesteps, dict)``).

    :param eval_env: the evaluation env
    :param gamma: discount of the discounted return; ``None``: the algorithm's ``gamma``
    :param kwargs: the arguments of :class:`EvalCallback` (``eval_freq``, ``n_eval_episodes``, ...)
    """

    def __init__(self, eval_env: gym.Env | VecEnv, gamma: float | None = None, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.gamma = gamma
        self.evaluation_metrics: list[tuple[int, dict[str, float]]] = []
        self._accumulator: _EpisodeAccumulator | None = None
        self._eval_records: list[EpisodeRecord] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        assert self._accumulator is not None
        index = int(locals_["i"])
        self._accumulator.add(index, float(locals_["reward"]))
        if locals_["done"]:
            self._eval_records.append(self._accumulator.finish(index, locals_["info"], self.num_timesteps))
            # evaluate_policy dumps nothing itself: the values recorded last are those EvalCallback dumps.
            for key, value in summarize(self._eval_records).items():
                if key in ("discounted_return", "flight_distance", "collision_rate", "success_rate"):
                    self.logger.record(f"eval/{key}", value)

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            gamma = self.gamma if self.gamma is not None else float(getattr(self.model, "gamma", 1.0))
            self._accumulator = _EpisodeAccumulator(self.eval_env.num_envs, gamma)
            self._eval_records = []
        continue_training = super()._on_step()
        if evaluating and self._eval_records:
            self.evaluation_metrics.append((self.num_timesteps, summarize(self._eval_records)))
        return continue_training
