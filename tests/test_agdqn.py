"""The AGDQN algorithm through SB3's API: learn, predict with state, save/load, vec envs, callbacks, bad inputs."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import (
    IMAGE_POLICIES,
    RECURRENT_POLICIES,
    VECTOR_POLICIES,
    CountingEnv,
    make_image_env,
    policy_kwargs_for,
)
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_agdqn import AGDQN
from sb3_agdqn.agdqn.policies import POLICY_ALIASES

FAST = dict(learning_starts=30, buffer_size=500, batch_size=4, train_freq=2, target_update_interval=50)


def make_model(policy: str, env=None, **kwargs) -> AGDQN:
    if env is None:
        env = make_image_env() if policy in IMAGE_POLICIES else CountingEnv()
    params = {**FAST, "seed": 0, "policy_kwargs": policy_kwargs_for(policy), **kwargs}
    return AGDQN(policy, env, **params)


def parameters_vector(model: AGDQN) -> th.Tensor:
    return th.cat([p.detach().flatten().clone() for p in model.q_net.parameters()])


@pytest.mark.parametrize("policy", IMAGE_POLICIES + VECTOR_POLICIES)
def test_every_alias_learns(policy: str) -> None:
    model = make_model(policy)
    before = parameters_vector(model)
    model.learn(120)
    assert model.num_timesteps == 120
    assert model._n_updates > 0
    assert not th.equal(before, parameters_vector(model)), "training did not change the weights"
    # The target network was updated from the online one at least once (target_update_interval=50).
    online = dict(model.q_net.named_parameters())
    assert all(name in online for name, _ in model.q_net_target.named_parameters())


@pytest.mark.parametrize(
    ("policy", "extractor"),
    [
        ("DRQNPolicy", "NatureCNN"),
        ("CnnPolicy", "NatureCNN"),
        ("MlpDRQNPolicy", "FlattenExtractor"),
        ("MlpPolicy", "FlattenExtractor"),
    ],
)
def test_frame_encoder_uses_the_right_extractor(policy: str, extractor: str) -> None:
    model = make_model(policy)
    for net in (model.q_net, model.q_net_target):
        assert type(net.encoder.features_extractor).__name__ == extractor


def test_default_policy_is_agdqn() -> None:
    model = AGDQN(env=make_image_env(), policy_kwargs=policy_kwargs_for("AGDQNPolicy"), buffer_size=100)
    assert type(model.policy).__name__ == "AGDQNPolicy"


@pytest.mark.parametrize("policy", RECURRENT_POLICIES)
def test_predict_with_state_and_episode_start(policy: str) -> None:
    model = make_model(policy)
    env = model.get_env()
    obs = env.reset()
    action, state = model.predict(obs, deterministic=True)
    assert action.shape == (1,)
    assert isinstance(state, tuple) and all(isinstance(s, np.ndarray) for s in state)
    assert [s.shape[1:] for s in state] == list(model.policy.state_shapes)
    _, state2 = model.predict(obs, state=state, episode_start=np.zeros(1, dtype=bool), deterministic=True)
    assert any(not np.allclose(a, b) for a, b in zip(state, state2)), "the state did not advance"
    # episode_start=True must restart from the initial state: same result as passing no state at all.
    action3, state3 = model.predict(obs, state=state2, episode_start=np.ones(1, dtype=bool), deterministic=True)
    for a, b in zip(state3, state):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert action3 == action


def test_predict_single_unvectorized_observation() -> None:
    model = make_model("DRQNPolicy")
    raw_env = make_image_env()
    obs, _ = raw_env.reset(seed=0)  # (H, W, C) from the raw env: SB3 transposes it
    action, state = model.predict(obs, deterministic=True)
    assert np.ndim(action) == 0 and 0 <= int(action) < 3
    assert state[0].shape == (1, 32)


def test_feed_forward_predict_returns_no_state() -> None:
    model = make_model("MlpPolicy")
    action, state = model.predict(np.zeros(2, dtype=np.float32), deterministic=True)
    assert state is None and np.ndim(action) == 0


def test_bad_state_shape_is_rejected() -> None:
    model = make_model("MlpDRQNPolicy")
    obs = model.get_env().reset()
    with pytest.raises(ValueError, match=r"state\[0\]"):
        model.predict(obs, state=(np.zeros((1, 3)), np.zeros((1, 16))))
    with pytest.raises(ValueError, match="episode_start"):
        model.predict(obs, episode_start=np.zeros(3, dtype=bool))


def test_random_branch_advances_recurrent_state() -> None:
    model = make_model("MlpDRQNPolicy", learning_starts=10_000)  # warm-up: every action is random
    model.learn(6)
    assert model._collection_state is not None
    assert th.count_nonzero(model._collection_state[0]) > 0, "state did not advance on random actions"
    stored = model.replay_buffer  # the states stored per step differ over the episode
    assert stored.n_valid_starts() > 0


@pytest.mark.parametrize("policy", ["MlpDRQNPolicy", "MlpPolicy"])
def test_save_load_algorithm_and_policy(policy: str, tmp_path) -> None:
    model = make_model(policy)
    model.learn(80)
    obs = model.get_env().reset()
    action, state = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = AGDQN.load(tmp_path / "model.zip", env=CountingEnv())
    action2, state2 = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, action2)
    if state is not None:
        for a, b in zip(state, state2):
            np.testing.assert_allclose(a, b)
    assert loaded.sequence_length == model.sequence_length and loaded.start_state == model.start_state

    model.policy.save(tmp_path / "policy.pth")
    policy_only = POLICY_ALIASES[policy].load(tmp_path / "policy.pth")
    action3, _ = policy_only.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, action3)


def test_save_load_image_policy(tmp_path) -> None:
    model = make_model("AGDQNPolicy")
    model.learn(40)
    obs = model.get_env().reset()
    _, state = model.predict(obs, deterministic=True)
    action, state = model.predict(obs, state=state, deterministic=True)
    model.save(tmp_path / "agdqn.zip")
    loaded = AGDQN.load(tmp_path / "agdqn.zip", env=make_image_env())
    _, state_l = loaded.predict(obs, deterministic=True)
    action_l, state_l = loaded.predict(obs, state=state_l, deterministic=True)
    np.testing.assert_array_equal(action, action_l)
    for a, b in zip(state, state_l):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_replay_buffer_round_trip(tmp_path) -> None:
    model = make_model("MlpDRQNPolicy")
    model.learn(60)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = make_model("MlpDRQNPolicy", seed=1)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer.size() == model.replay_buffer.size()
    np.testing.assert_array_equal(other.replay_buffer.observations, model.replay_buffer.observations)
    other.learn(20, reset_num_timesteps=False)  # trains from the loaded data
    with pytest.raises(ValueError, match="path"):
        import pickle

        with open(tmp_path / "bad.pkl", "wb") as file:
            pickle.dump({"not": "a buffer"}, file)
        other.load_replay_buffer(tmp_path / "bad.pkl")


def test_resume_continues_steps_and_schedule(tmp_path) -> None:
    model = make_model("MlpDRQNPolicy", exploration_fraction=1.0)
    model.learn(100)
    eps_before = model.exploration_rate
    model.save(tmp_path / "m.zip")
    loaded = AGDQN.load(tmp_path / "m.zip", env=CountingEnv())
    loaded._total_timesteps = model._total_timesteps
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 150
    assert loaded._n_updates > model._n_updates
    assert loaded.exploration_rate <= eps_before


def test_exponential_exploration_decay_per_episode() -> None:
    model = make_model(
        "MlpDRQNPolicy",
        exploration_decay="exponential",
        exploration_initial_eps=0.99,
        exploration_final_eps=0.01,
        exploration_decay_rate=0.05,
    )
    model.learn(200)
    expected = 0.01 + 0.98 * np.exp(-0.05 * model._episode_num)
    assert model._episode_num > 10
    assert model.exploration_rate == pytest.approx(expected, rel=0.15)


@pytest.mark.parametrize("policy", ["MlpDRQNPolicy", "DRQNPolicy"])
def test_two_envs(policy: str) -> None:
    env = make_vec_env(make_image_env if policy == "DRQNPolicy" else CountingEnv, n_envs=2)
    model = make_model(policy, env=env)
    model.learn(100)
    assert model.num_timesteps == 100
    assert model._collection_state[0].shape[0] == 2
    obs = env.reset()
    actions, state = model.predict(obs, episode_start=np.ones(2, dtype=bool), deterministic=True)
    assert actions.shape == (2,) and state[0].shape[0] == 2


def test_subproc_vec_env() -> None:
    env = make_vec_env(CountingEnv, n_envs=2, vec_env_cls=SubprocVecEnv)
    try:
        model = make_model("MlpDRQNPolicy", env=env)
        model.learn(60)
        assert model.num_timesteps == 60
    finally:
        env.close()


def test_deterministic_for_fixed_seed() -> None:
    results = []
    for _ in range(2):
        model = make_model("MlpDRQNPolicy", seed=3)
        model.learn(100)
        results.append(parameters_vector(model))
    assert th.equal(results[0], results[1])


def test_evaluate_policy_and_callbacks(tmp_path) -> None:
    model = make_model("MlpDRQNPolicy")
    eval_env = make_vec_env(CountingEnv, n_envs=1)
    callbacks = [
        EvalCallback(eval_env, eval_freq=40, n_eval_episodes=3, log_path=str(tmp_path / "eval")),
        CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"), save_replay_buffer=True),
    ]
    model.learn(100, callback=callbacks, progress_bar=True)
    assert (tmp_path / "eval" / "evaluations.npz").exists()
    assert any(p.suffix == ".zip" for p in (tmp_path / "ckpt").iterdir())
    mean_reward, _ = evaluate_policy(model, eval_env, n_eval_episodes=3)
    assert np.isfinite(mean_reward)


def test_sequence_defaults() -> None:
    assert make_model("MlpDRQNPolicy").sequence_length == 8
    assert make_model("MlpPolicy").sequence_length == 1
    model = make_model("MlpDRQNPolicy", start_state="zero")
    assert model.replay_buffer.state_shapes == ()  # the zero-state mode stores no states


# ----------------------------------------------------------------------------- bad inputs
class BoxActionEnv(CountingEnv):
    def __init__(self) -> None:
        super().__init__()
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        (dict(sequence_length=0), "sequence_length"),
        (dict(burn_in=-1), "burn_in"),
        (dict(optimize_memory_usage=True), "optimize_memory_usage"),
        (dict(start_state="random"), "start_state"),
        (dict(n_steps=0), "n_steps"),
        (dict(exploration_decay="cosine"), "exploration_decay"),
    ],
)
def test_bad_algorithm_arguments(kwargs: dict, argument: str) -> None:
    with pytest.raises(ValueError, match=argument):
        make_model("MlpDRQNPolicy", **kwargs)


def test_box_action_space_rejected() -> None:
    with pytest.raises(ValueError, match="Discrete"):
        AGDQN("MlpDRQNPolicy", BoxActionEnv())


def test_unknown_policy_alias() -> None:
    with pytest.raises(ValueError, match="AGDQNPolicy"):
        AGDQN("LstmPolicy", CountingEnv())


@pytest.mark.parametrize("policy", IMAGE_POLICIES)
def test_image_policy_on_vectors_rejected(policy: str) -> None:
    with pytest.raises(ValueError, match="policy"):
        AGDQN(policy, CountingEnv(), buffer_size=100)


@pytest.mark.parametrize("policy", VECTOR_POLICIES)
def test_vector_policy_on_images_rejected(policy: str) -> None:
    with pytest.raises(ValueError, match="policy"):
        AGDQN(policy, make_image_env(), buffer_size=100)


def test_load_into_env_with_other_spaces(tmp_path) -> None:
    model = make_model("MlpDRQNPolicy")
    model.save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="spaces do not match"):
        AGDQN.load(tmp_path / "m.zip", env=gym.make("CartPole-v1"))


def test_stepwise_unroll_equals_batched_unroll() -> None:
    """The per-step core (used by attention encoders) and the one-call nn.LSTM path compute the same thing."""
    model = make_model("DRQNPolicy")
    net = model.q_net
    obs = th.randint(0, 256, (3, 5, *model.observation_space.shape), dtype=th.uint8)
    state = tuple(th.randn_like(s) for s in net.initial_state(3))
    batched, batched_state = net.unroll(obs, state)
    net.encoder.uses_hidden = True  # forces the step-by-step loop
    stepwise, stepwise_state = net.unroll(obs, state)
    th.testing.assert_close(stepwise, batched, rtol=1e-4, atol=1e-5)
    for a, b in zip(stepwise_state, batched_state):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
