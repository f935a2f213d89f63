"""
Learning checks (slow, not in CI): ``python -m pytest -m slow tests/test_learning.py``.

CartPole without velocity (observation [x, theta]) needs memory: the recurrent MlpDRQNPolicy must reach a
mean evaluation return >= 450 of 500 within 100k steps, while the feed-forward MlpPolicy with the same
budget and hyperparameters stays far below. About 5 minutes per run on one core.
"""

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_agdqn import AGDQN
from sb3_agdqn.common.wrappers import make_cartpole_no_velocity

# The same values as zoo_configs/drqn.yml's CartPoleNoVelocity-v1 entry.
HYPERPARAMETERS = dict(
    learning_rate=1e-3,
    buffer_size=50_000,
    learning_starts=1_000,
    batch_size=32,
    gamma=0.99,
    train_freq=4,
    target_update_interval=1_000,
    exploration_fraction=0.2,
    exploration_final_eps=0.02,
    sequence_length=16,
    burn_in=8,
    n_steps=3,
)
POLICY_KWARGS = {"MlpDRQNPolicy": dict(lstm_hidden_size=64, net_arch=[64]), "MlpPolicy": dict(net_arch=[64, 64])}


def train_and_evaluate(policy: str, seed: int, steps: int = 100_000) -> float:
    env = make_vec_env(make_cartpole_no_velocity, n_envs=1, seed=seed)
    model = AGDQN(policy, env, seed=seed, policy_kwargs=POLICY_KWARGS[policy], **HYPERPARAMETERS)
    model.learn(steps)
    eval_env = make_vec_env(make_cartpole_no_velocity, n_envs=1, seed=2_000 + seed)
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=20, deterministic=True)
    return float(mean_return)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_drqn_solves_cartpole_without_velocity(seed: int) -> None:
    assert train_and_evaluate("MlpDRQNPolicy", seed) >= 450


@pytest.mark.slow
def test_feed_forward_stays_far_below() -> None:
    returns = [train_and_evaluate("MlpPolicy", seed) for seed in (0, 1, 2)]
    assert np.mean(returns) < 250, returns
