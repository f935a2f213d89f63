"""`weight_init` of the baseline policies (DRQN, DARQN, Double DQN's CnnPolicy): what it changes, what it keeps."""

import numpy as np
import pytest
import torch as th
from helpers import make_image_env, policy_kwargs_for

from sb3_agdqn import AGDQN

IMAGE = 64
FAST = dict(learning_starts=10, buffer_size=200, batch_size=4, train_freq=2, target_update_interval=20)
BASELINES = ("DRQNPolicy", "DARQNPolicy", "CnnPolicy")


def make_model(policy: str, **policy_overrides) -> AGDQN:
    return AGDQN(policy, make_image_env(IMAGE), seed=0, policy_kwargs=policy_kwargs_for(policy, **policy_overrides),
                 **FAST)


@pytest.mark.parametrize("policy", BASELINES)
def test_orthogonal_init_changes_the_encoder_alone(policy: str) -> None:
    default, orthogonal = make_model(policy), make_model(policy, weight_init="orthogonal")
    before, after = default.policy.q_net.state_dict(), orthogonal.policy.q_net.state_dict()
    changed = {key for key in before if not th.equal(before[key], after[key])}
    assert changed and all(key.startswith("encoder.") for key in changed)  # the LSTM and Q head: default draws
    convolutions = [m for m in orthogonal.policy.q_net.encoder.modules() if isinstance(m, th.nn.Conv2d)]
    first = convolutions[0].weight.flatten(1)  # (out, in*k*k), out < in: orthogonal rows with gain sqrt(2)
    th.testing.assert_close(first @ first.t(), 2.0 * th.eye(first.shape[0]), atol=1e-4, rtol=0)
    assert all(not m.bias.any() for m in convolutions)
    # The target network starts as the online one.
    for key, value in orthogonal.policy.q_net_target.state_dict().items():
        assert th.equal(value, after[key])


@pytest.mark.parametrize("policy", BASELINES)
def test_weight_init_survives_save_and_load(policy: str, tmp_path) -> None:
    model = make_model(policy, weight_init="orthogonal")
    model.save(tmp_path / "model.zip")
    loaded = AGDQN.load(tmp_path / "model.zip", device="cpu")
    assert loaded.policy.weight_init == "orthogonal"
    obs = np.random.default_rng(0).integers(0, 256, size=(2, *model.observation_space.shape), dtype=np.uint8)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("policy", BASELINES)
def test_unknown_weight_init_is_refused(policy: str) -> None:
    with pytest.raises(ValueError, match=r"`weight_init` must be one of \('default', 'orthogonal'\), got 'xavier'"):
        make_model(policy, weight_init="xavier")


@pytest.mark.parametrize("policy", (*BASELINES, "AGDQNPolicy"))
def test_default_weight_init_is_the_same_as_none(policy: str) -> None:
    # docs/results/copy_runs.py relies on it: a run pinned to "default" is the run that named no init.
    if policy == "AGDQNPolicy":
        named = {"glimpse_kwargs": {**policy_kwargs_for(policy)["glimpse_kwargs"], "weight_init": "default"}}
    else:
        named = {"weight_init": "default"}
    plain, pinned = make_model(policy).policy.state_dict(), make_model(policy, **named).policy.state_dict()
    assert plain.keys() == pinned.keys()
    assert all(th.equal(plain[key], pinned[key]) for key in plain)


@pytest.mark.parametrize("policy", ("MlpDRQNPolicy", "MlpPolicy"))
def test_orthogonal_init_without_encoder_layers_is_refused(policy: str) -> None:
    # The vector policies flatten the observation straight into the core: nothing to re-initialise, so no silent no-op.
    with pytest.raises(ValueError, match=r"`weight_init='orthogonal'` re-initialises the encoder's layers"):
        AGDQN(policy, "CartPole-v1", seed=0, policy_kwargs=policy_kwargs_for(policy, weight_init="orthogonal"), **FAST)
