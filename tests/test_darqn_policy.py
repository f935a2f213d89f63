"""DARQNPolicy: soft attention over the CNN's locations, its recurrent state (h, c), learning, bad input."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import CountingEnv, make_image_env, policy_kwargs_for

from sb3_agdqn import AGDQN, DARQNPolicy

IMAGE = 64  # px: NatureCNN's trunk leaves a 4x4 map, so L = 16 location vectors
HIDDEN = 32
FAST = dict(learning_starts=20, buffer_size=300, batch_size=4, train_freq=2, target_update_interval=20)


def make_model(**kwargs) -> AGDQN:
    params = {**FAST, "seed": 0, "policy_kwargs": policy_kwargs_for("DARQNPolicy"), **kwargs}
    return AGDQN("DARQNPolicy", make_image_env(IMAGE), **params)


def random_obs(space: spaces.Space, *lead: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(*lead, *space.shape), dtype=np.uint8)


def test_attention_weights_sum_to_one_and_follow_the_hidden_state() -> None:
    model = make_model()
    encoder = model.policy.q_net.encoder
    assert encoder.n_locations == 16 and encoder.feature_map_hw == (4, 4)
    obs = random_obs(model.policy.observation_space, 3)
    obs_tensor = th.as_tensor(obs)
    _, state = model.policy.predict(obs, deterministic=True)
    first = model.policy.q_net.diagnostics(obs_tensor, model.policy.initial_state(3)).attention_weights
    assert first.shape == (3, 16) and not first.requires_grad
    assert th.all(first >= 0)
    th.testing.assert_close(first.sum(dim=1), th.ones(3))
    # Same frames, a different previous hidden state: the weights change (conditioned on h_{t-1}).
    model.policy.predict(obs, state, deterministic=True)
    second = model.policy.q_net.diagnostics(obs_tensor, model.policy.state_to_tensor(state, 3)).attention_weights
    th.testing.assert_close(second.sum(dim=1), th.ones(3))
    assert not th.allclose(first, second)


def test_state_round_trips_through_predict_and_resets() -> None:
    model = make_model()
    policy = model.policy
    assert policy.state_shapes == ((HIDDEN,), (HIDDEN,))
    obs = random_obs(policy.observation_space, 2, 3, seed=1)
    state = None
    for t in range(3):
        _, state = model.predict(obs[:, t], state, episode_start=np.full(2, t == 0), deterministic=True)
    with th.no_grad():
        _, unrolled = policy.q_net.unroll(th.as_tensor(obs), policy.initial_state(2))
    for a, b in zip(state, unrolled):
        np.testing.assert_allclose(a, b.numpy(), rtol=1e-5, atol=1e-6)
    _, fresh = model.predict(obs[:, 0], None, deterministic=True)
    _, reset = model.predict(obs[:, 0], state, episode_start=np.array([True, False]), deterministic=True)
    for a, b in zip(reset, fresh):
        np.testing.assert_allclose(a[0], b[0], rtol=1e-5, atol=1e-6)
        assert not np.allclose(a[1], b[1])


def test_replay_buffer_stores_the_states_of_collection() -> None:
    model = make_model(start_state="stored", learning_starts=1_000)
    model.learn(15)
    buffer = model.replay_buffer
    policy = model.policy
    state = policy.initial_state(1)
    for t in range(buffer.pos):
        start = th.as_tensor([buffer.episode_steps[t, 0] == 0])
        with th.no_grad():
            _, used, state = policy.step(th.as_tensor(buffer.observations[t]), state, start)
        for store, expected in zip(buffer.states, used):
            np.testing.assert_allclose(store[t], expected.numpy(), rtol=1e-5, atol=1e-6)


def test_learns_and_survives_save_load(tmp_path) -> None:
    model = make_model()
    before = th.cat([p.detach().flatten().clone() for p in model.q_net.parameters()])
    model.learn(40)
    assert model._n_updates > 0
    assert not th.equal(before, th.cat([p.detach().flatten() for p in model.q_net.parameters()]))
    obs = random_obs(model.policy.observation_space, 1, seed=3)
    action, state = model.predict(obs, deterministic=True)
    model.save(tmp_path / "darqn.zip")
    loaded = AGDQN.load(tmp_path / "darqn.zip")
    assert isinstance(loaded.policy, DARQNPolicy) and loaded.policy.attention_dim == model.policy.attention_dim
    loaded_action, loaded_state = loaded.predict(obs, deterministic=True)
    assert loaded_action == action
    for a, b in zip(state, loaded_state):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


@pytest.mark.filterwarnings("ignore:Initializing zero-element tensors")
def test_bad_input_is_rejected() -> None:
    vector = spaces.Box(-1.0, 1.0, (4,), np.float32)
    with pytest.raises(ValueError, match="image observations"):
        DARQNPolicy(vector, spaces.Discrete(2), lambda _: 1e-4)
    with pytest.raises(ValueError, match="image observations"):
        AGDQN("DARQNPolicy", CountingEnv(), buffer_size=100)
    with pytest.raises(ValueError, match="lstm_hidden_size"):
        DARQNPolicy(
            spaces.Box(0, 255, (3, IMAGE, IMAGE), np.uint8), spaces.Discrete(2), lambda _: 1e-4, lstm_hidden_size=0
        )
