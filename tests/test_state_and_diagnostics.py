"""The recurrent state is named per encoder, and encoders report what they looked at through diagnostics()."""

import numpy as np
import pytest
import torch as th
from helpers import RECURRENT_POLICIES, CountingEnv, make_image_env, policy_kwargs_for

from sb3_agdqn import AGDQN
from sb3_agdqn.nets.agdqn.encoder import GlimpseState, GlimpseStateWithoutLSTM2
from sb3_agdqn.nets.core import LSTMState

NAMES = {
    "AGDQNPolicy": ("h", "c", "h2", "c2", "locations"),
    "DARQNPolicy": ("h", "c"),
    "DRQNPolicy": ("h", "c"),
    "MlpDRQNPolicy": ("h", "c"),
}


def make(policy: str, **overrides) -> AGDQN:
    env = CountingEnv() if policy.startswith("Mlp") else make_image_env()
    return AGDQN(policy, env, policy_kwargs=policy_kwargs_for(policy, **overrides), buffer_size=100, seed=0)


@pytest.mark.parametrize("policy", RECURRENT_POLICIES)
def test_state_is_named_inside_and_a_plain_tuple_at_predict(policy):
    model = make(policy)
    assert model.policy.state_names == NAMES[policy]
    state = model.policy.initial_state(2)
    assert state._fields == NAMES[policy]
    assert isinstance(state, GlimpseState if policy == "AGDQNPolicy" else LSTMState)
    obs = np.stack([model.observation_space.sample() for _ in range(2)])
    if policy != "MlpDRQNPolicy":
        obs = obs.transpose(0, 2, 3, 1)  # the env's channel-last images
    _, predicted = model.predict(obs, episode_start=np.ones(2, dtype=bool), deterministic=True)
    assert type(predicted) is tuple and len(predicted) == len(NAMES[policy])
    assert all(isinstance(entry, np.ndarray) for entry in predicted)
    for name, shape in zip(model.policy.state_names, model.policy.state_shapes):
        assert model.policy.state_entry(predicted, name).shape == (2, *shape)
    with pytest.raises(KeyError, match="entries"):
        model.policy.state_entry(predicted, "nope")


def test_agdqn_without_second_lstm_names_its_state():
    glimpse_kwargs = dict(policy_kwargs_for("AGDQNPolicy")["glimpse_kwargs"], use_second_lstm=False)
    model = make("AGDQNPolicy", glimpse_kwargs=glimpse_kwargs)
    assert model.policy.state_names == ("h", "c", "locations")
    assert isinstance(model.policy.initial_state(1), GlimpseStateWithoutLSTM2)


def test_diagnostics_report_what_each_encoder_looks_at():
    obs = th.randint(0, 256, (2, 3, 36, 36), dtype=th.uint8)
    agdqn = make("AGDQNPolicy", paper=True).policy
    state = agdqn.initial_state(2)
    seen = agdqn.q_net.diagnostics(obs, state)
    th.testing.assert_close(seen.locations, state.locations)  # the paper's L_t was emitted at step t-1
    # The default places the step's glimpses on its own frame: diagnostics report those, which the next state holds.
    default = make("AGDQNPolicy").policy
    state = default.initial_state(2)
    seen = default.q_net.diagnostics(obs, state)
    with th.no_grad():
        _, after = default.q_net.unroll(obs[:, None], state)
    th.testing.assert_close(seen.locations, after.locations)
    assert not th.allclose(seen.locations, state.locations)
    assert seen.attention_weights.shape == (2, 4) and seen.glimpse_size == 8 and seen.grid_hw is None
    assert seen.gates is not None and all(((g > 0) & (g < 1)).all() for g in seen.gates)
    darqn = make("DARQNPolicy").policy
    seen = darqn.q_net.diagnostics(obs, darqn.initial_state(2))
    assert seen.locations is None and seen.grid_hw == (1, 1) and seen.attention_weights.shape == (2, 1)
    drqn = make("DRQNPolicy").policy
    assert drqn.q_net.diagnostics(obs, drqn.initial_state(2)) == type(seen)()
    cnn = make("CnnPolicy").policy
    assert cnn.q_net.diagnostics(obs, ()) == type(seen)()
