"""EpisodeMetricsCallback, evaluate_episodes and EpisodeEvalCallback against scripted episodes with known rewards."""

import csv

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_agdqn import AGDQN
from sb3_agdqn.common.callbacks import (
    AlwaysForwardPolicy,
    EpisodeEvalCallback,
    EpisodeMetricsCallback,
    FreezeNormalizationCallback,
    episode_outcome,
    evaluate_episodes,
    summarize,
)


class ScriptedEnv(gym.Env):
    """
    Episodes with fixed rewards whatever the actions; info like uav_env's: the flight distance grows by
    ``step_distance`` per step, the last step reports success or collision.
    """

    def __init__(self, rewards=(1.0, 2.0, 3.0), step_distance: float = 1.5, success: bool = True) -> None:
        self.rewards = list(rewards)
        self.step_distance = step_distance
        self.success = success
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Discrete(2)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        reward = self.rewards[self._t]
        self._t += 1
        last = self._t == len(self.rewards)
        info = {
            "flight_distance": self.step_distance * self._t,
            "is_success": last and self.success,
            "collision": last and not self.success,
        }
        obs = np.full(2, self._t / 10.0, np.float32)
        # success terminates; a collision-free timeout would truncate: both must end the episode record
        return obs, reward, last and self.success, last and not self.success, info


def discounted(rewards, gamma):
    return sum(gamma**t * r for t, r in enumerate(rewards))


def make_model(env, gamma=0.9, policy="MlpPolicy", **kwargs):
    # learning_starts past the run: no gradient steps, the test measures the bookkeeping only
    return AGDQN(
        policy,
        env,
        gamma=gamma,
        learning_starts=10_000,
        buffer_size=200,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
        **kwargs,
    )


def test_discounted_return_and_flight_distance_of_a_scripted_episode():
    model = make_model(ScriptedEnv())
    callback = EpisodeMetricsCallback()
    model.learn(30, callback=callback)
    assert len(callback.episodes) == 10
    assert callback.effective_gamma == 0.9  # the algorithm's gamma
    for record in callback.episodes:
        assert record.length == 3
        assert record.episode_return == pytest.approx(6.0)
        assert record.discounted_return == pytest.approx(1 + 0.9 * 2 + 0.81 * 3)
        assert record.flight_distance == pytest.approx(4.5)
        assert record.success == 1.0
        assert record.collision == 0.0
    assert [r.timestep for r in callback.episodes] == list(range(3, 31, 3))


def test_explicit_gamma_overrides_the_algorithms():
    model = make_model(ScriptedEnv(rewards=(-1.0, 4.0)), gamma=0.5)
    callback = EpisodeMetricsCallback(gamma=0.999)
    model.learn(4, callback=callback)
    assert callback.episodes[0].discounted_return == pytest.approx(-1 + 0.999 * 4)


def test_several_envs_keep_separate_episodes():
    env = DummyVecEnv(
        [
            lambda: ScriptedEnv(rewards=(1.0, 1.0, 1.0), step_distance=1.0, success=True),
            lambda: ScriptedEnv(rewards=(5.0, -20.0), step_distance=2.0, success=False),
        ]
    )
    model = make_model(env, gamma=0.99, train_freq=1)  # one vector step per rollout: learn(12) is 6 steps
    callback = EpisodeMetricsCallback(window=4)
    model.learn(12, callback=callback)  # 6 vector steps: env 0 ends twice, env 1 three times
    by_env = {i: [r for r in callback.episodes if r.env_index == i] for i in (0, 1)}
    assert len(by_env[0]) == 2 and len(by_env[1]) == 3
    for record in by_env[0]:
        assert record.discounted_return == pytest.approx(discounted([1, 1, 1], 0.99))
        assert (record.length, record.flight_distance, record.success, record.collision) == (3, 3.0, 1.0, 0.0)
    for record in by_env[1]:
        assert record.discounted_return == pytest.approx(5 - 0.99 * 20)
        assert (record.length, record.flight_distance, record.success, record.collision) == (2, 4.0, 0.0, 1.0)
    columns = callback.as_dict()
    assert columns["env_index"].tolist() == [r.env_index for r in callback.episodes]


def test_logger_receives_windowed_means(tmp_path):
    model = make_model(ScriptedEnv())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(30, callback=EpisodeMetricsCallback(window=2), log_interval=1)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert rows, "nothing was dumped"
    for key in (
        "episode/return",
        "episode/discounted_return",
        "episode/length",
        "episode/flight_distance",
        "episode/success_rate",
        "episode/collision_rate",
        "episode/count",
    ):
        assert key in rows[-1], key
    assert float(rows[-1]["episode/discounted_return"]) == pytest.approx(5.23)
    assert float(rows[-1]["episode/flight_distance"]) == pytest.approx(4.5)
    assert float(rows[-1]["episode/success_rate"]) == 1.0


def test_raw_episodes_go_to_a_csv_file(tmp_path):
    path = tmp_path / "episodes.csv"
    model = make_model(ScriptedEnv())
    callback = EpisodeMetricsCallback(csv_path=str(path))
    model.learn(12, callback=callback)  # train_freq 4: exactly 12 steps, 4 episodes
    with open(path) as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 4
    assert float(rows[0]["discounted_return"]) == pytest.approx(5.23)
    assert rows[-1]["timestep"] == "12" and rows[-1]["flight_distance"] == "4.5"


def test_metrics_an_env_does_not_report_are_left_out():
    class Plain(ScriptedEnv):
        def step(self, action):
            obs, reward, terminated, truncated, _ = super().step(action)
            return obs, reward, terminated, truncated, {}

    model = make_model(Plain())
    callback = EpisodeMetricsCallback()
    model.learn(6, callback=callback)
    assert np.isnan(callback.episodes[0].flight_distance)
    assert set(summarize(callback.episodes)) == {"return", "discounted_return", "length"}


def test_bad_arguments():
    with pytest.raises(ValueError, match="gamma"):
        EpisodeMetricsCallback(gamma=1.5)
    with pytest.raises(ValueError, match="window"):
        EpisodeMetricsCallback(window=0)


def test_evaluate_episodes_with_a_recurrent_policy_on_a_vec_env():
    env = make_vec_env(lambda: ScriptedEnv(rewards=(2.0, 2.0, 2.0, -20.0), success=False), n_envs=2)
    model = AGDQN("MlpDRQNPolicy", env, gamma=0.9, learning_starts=10_000, buffer_size=200, seed=0)
    result = evaluate_episodes(model, env, n_episodes=5)
    assert set(result) == {"returns", "discounted_returns", "lengths", "success", "flight_distance", "collision",
                           "outcomes"}
    assert all(len(values) == 5 for values in result.values())
    np.testing.assert_allclose(result["returns"], -14.0)
    np.testing.assert_allclose(result["discounted_returns"], discounted([2, 2, 2, -20], 0.9))
    np.testing.assert_array_equal(result["lengths"], 4)
    np.testing.assert_array_equal(result["collision"], 1.0)
    np.testing.assert_array_equal(result["success"], 0.0)
    np.testing.assert_allclose(result["flight_distance"], 6.0)
    np.testing.assert_array_equal(result["outcomes"], "unknown")  # ScriptedEnv has no `collided_with`


def test_evaluate_episodes_wraps_a_plain_env():
    model = make_model(ScriptedEnv())
    result = evaluate_episodes(model, ScriptedEnv(), n_episodes=2, gamma=1.0)
    np.testing.assert_allclose(result["discounted_returns"], 6.0)


def test_eval_callback_logs_the_papers_metrics(tmp_path):
    eval_env = make_vec_env(lambda: ScriptedEnv(rewards=(1.0, -20.0), success=False), n_envs=1)
    model = make_model(ScriptedEnv())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = EpisodeEvalCallback(eval_env, eval_freq=6, n_eval_episodes=3, verbose=0)
    model.learn(12, callback=callback)
    assert [t for t, _ in callback.evaluation_metrics] == [6, 12]
    metrics = callback.evaluation_metrics[-1][1]
    assert metrics["discounted_return"] == pytest.approx(1 - 0.9 * 20)
    assert metrics["flight_distance"] == pytest.approx(3.0)
    assert metrics["collision_rate"] == 1.0 and metrics["success_rate"] == 0.0
    with open(tmp_path / "progress.csv") as file:
        row = next(r for r in csv.DictReader(file) if r.get("eval/discounted_return"))
    assert float(row["eval/discounted_return"]) == pytest.approx(-17.0)
    assert float(row["eval/collision_rate"]) == 1.0
    assert float(row["eval/success_rate"]) == 0.0


@pytest.mark.parametrize(
    ("info", "action", "outcome"),
    [
        (dict(is_success=True, collided_with=None), 2, "success"),
        (dict(is_success=False, collided_with="obstacle"), 2, "forward_into_obstacle"),
        (dict(is_success=False, collided_with="obstacle"), 0, "sideways_into_obstacle"),
        (dict(is_success=False, collided_with="wall"), 1, "into_wall"),
        (dict(is_success=False, collided_with=None), 0, "time_out"),
        (dict(is_success=False), 2, "unknown"),
    ],
)
def test_episode_outcome(info, action, outcome):
    assert episode_outcome(info, action) == outcome


def test_evaluate_episodes_outcomes_on_the_uav_env():
    import gymnasium as gym

    import uav_env  # noqa: F401

    env = gym.make("UAVObstacleAvoidanceSmall-v0", image_size=16, n_obstacles=10, layout_split="eval")
    env.reset(seed=0)
    result = evaluate_episodes(AlwaysForwardPolicy(), env, n_episodes=12)
    outcomes = result["outcomes"]
    assert len(outcomes) == 12
    # Flying straight: never sideways, never into a side wall, never out of time (12 forward steps finish).
    assert set(outcomes) <= {"success", "forward_into_obstacle"}
    np.testing.assert_array_equal(outcomes == "success", result["success"] == 1.0)
    np.testing.assert_array_equal(outcomes == "forward_into_obstacle", result["collision"] == 1.0)


# ------------------------------------------------------------------------------ FreezeNormalizationCallback
def _normalized_model() -> tuple[AGDQN, VecNormalize]:
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, seed=0), norm_reward=False)
    return AGDQN("MlpPolicy", env, buffer_size=500, learning_starts=50, seed=0), env


def test_freeze_normalization_stops_the_statistics_at_its_step():
    model, env = _normalized_model()
    counts: dict[int, float] = {}

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            counts[self.num_timesteps] = float(env.obs_rms.count)
            return True

    model.learn(200, callback=[FreezeNormalizationCallback(freeze_at=120), Probe()])
    assert counts[100] > counts[50]  # updating before
    assert counts[200] == counts[120] and not env.training  # frozen from step 120 on
    assert counts[119] < counts[120]


def test_freeze_normalization_refreezes_a_resumed_run_at_once():
    model, env = _normalized_model()
    model.learn(60)
    assert env.training
    model.learn(10, reset_num_timesteps=False, callback=FreezeNormalizationCallback(freeze_at=30))
    assert not env.training


def test_freeze_normalization_from_a_zoo_callback_spec():
    from rl_zoo3.utils import get_callback_list

    (callback,) = get_callback_list(
        {"callback": [{"sb3_agdqn.common.callbacks.FreezeNormalizationCallback": {"freeze_at": 50000}}]})
    assert isinstance(callback, FreezeNormalizationCallback) and callback.freeze_at == 50000


@pytest.mark.parametrize("freeze_at", [-1, 1.5, True, "50k"])
def test_freeze_normalization_bad_step(freeze_at):
    with pytest.raises(ValueError, match="`freeze_at` must be an integer >= 0"):
        FreezeNormalizationCallback(freeze_at=freeze_at)


def test_freeze_normalization_needs_vecnormalize():
    model = AGDQN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=1, seed=0), buffer_size=100, learning_starts=10)
    with pytest.raises(ValueError, match="needs a VecNormalize training env"):
        model.learn(5, callback=FreezeNormalizationCallback(freeze_at=2))
