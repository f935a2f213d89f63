"""Tests of the Q head (dueling / noisy / C51) and of the C51 projection and loss."""

import itertools

import pytest
import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_agdqn.common.distributional import categorical_loss, categorical_projection
from sb3_agdqn.nets.q_head import NoisyLinear, QHead

FEATURES, ACTIONS = 12, 3


# ----------------------------------------------------------------------------------------- NoisyLinear


def test_noisy_linear_training_mode_changes_after_reset_noise() -> None:
    th.manual_seed(0)
    layer = NoisyLinear(8, 4).train()
    x = th.randn(5, 8)
    first = layer(x)
    assert th.equal(first, layer(x))  # same noise until it is resampled
    layer.reset_noise()
    second = layer(x)
    assert not th.allclose(first, second)
    # The noise really is in the weights: both differ from the mean-weight output.
    mean = F.linear(x, layer.weight_mu, layer.bias_mu)
    assert not th.allclose(first, mean) and not th.allclose(second, mean)


def test_noisy_linear_eval_mode_is_mean_weight_linear() -> None:
    layer = NoisyLinear(8, 4).eval()
    x = th.randn(5, 8)
    expected = F.linear(x, layer.weight_mu, layer.bias_mu)
    assert th.equal(layer(x), expected)
    layer.reset_noise()
    assert th.equal(layer(x), expected)


def test_noisy_linear_init_and_determinism() -> None:
    th.manual_seed(3)
    a = NoisyLinear(16, 4, sigma_0=0.4)
    a.reset_noise()
    th.manual_seed(3)
    b = NoisyLinear(16, 4, sigma_0=0.4)
    b.reset_noise()
    for (name, ta), tb in zip(a.state_dict().items(), b.state_dict().values()):
        assert th.equal(ta, tb), name
    assert th.allclose(a.weight_sigma, th.full((4, 16), 0.4 / 4.0))
    assert a.weight_mu.abs().max() <= 1 / 4.0
    with pytest.raises(ValueError, match="sigma_0"):
        NoisyLinear(4, 4, sigma_0=0.0)


def test_noisy_linear_gradients_reach_mu_and_sigma() -> None:
    layer = NoisyLinear(6, 2).train()
    layer(th.randn(4, 6)).pow(2).sum().backward()
    for name, param in layer.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name


# ----------------------------------------------------------------------------------------------- QHead

COMBINATIONS = list(itertools.product([False, True], [False, True], [1, 51]))


@pytest.mark.parametrize(("dueling", "noisy", "n_atoms"), COMBINATIONS)
def test_q_head_shapes_and_gradients(dueling: bool, noisy: bool, n_atoms: int) -> None:
    head = QHead(FEATURES, ACTIONS, net_arch=(16, 8), dueling=dueling, noisy=noisy, n_atoms=n_atoms)
    atoms = () if n_atoms == 1 else (n_atoms,)
    out = head(th.randn(4, FEATURES))
    assert out.shape == (4, ACTIONS, *atoms)
    assert head.q_values(th.randn(4, FEATURES)).shape == (4, ACTIONS)
    # Extra leading dims (a recurrent core's (B, T, F)) are kept, and match the flat result.
    seq = th.randn(2, 5, FEATURES)
    out_seq = head(seq)
    assert out_seq.shape == (2, 5, ACTIONS, *atoms)
    assert th.allclose(out_seq.reshape(10, ACTIONS, *atoms), head(seq.reshape(10, FEATURES)))
    assert head.q_values(seq).shape == (2, 5, ACTIONS)
    head.q_values(seq).sum().backward()
    for name, param in head.named_parameters():
        assert param.grad is not None, name
    n_noisy = sum(isinstance(m, NoisyLinear) for m in head.modules())
    n_linear = sum(isinstance(m, nn.Linear) for m in head.modules())
    assert (n_noisy, n_linear) == ((3 * (1 + dueling), 0) if noisy else (0, 3 * (1 + dueling)))


@pytest.mark.parametrize("n_atoms", [1, 51])
def test_q_head_without_hidden_layers(n_atoms: int) -> None:
    head = QHead(FEATURES, ACTIONS, net_arch=(), dueling=True, n_atoms=n_atoms)
    assert head.q_values(th.randn(3, FEATURES)).shape == (3, ACTIONS)


@pytest.mark.parametrize("noisy", [False, True])
def test_dueling_combination_is_equation_1(noisy: bool) -> None:
    head = QHead(FEATURES, ACTIONS, net_arch=(16,), dueling=True, noisy=noisy).train()
    x = th.randn(6, FEATURES)
    value = head.value_net(x)  # (N, 1)
    advantage = head.advantage_net(x)  # (N, A)
    expected = value + advantage - advantage.mean(dim=1, keepdim=True)
    q = head(x)
    assert th.allclose(q, expected, atol=1e-6)
    # Identifiability: the mean over actions of Q is V.
    assert th.allclose(q.mean(dim=1, keepdim=True), value, atol=1e-6)


def test_dueling_c51_combines_logits_per_atom() -> None:
    n_atoms = 11
    head = QHead(FEATURES, ACTIONS, net_arch=(16,), dueling=True, n_atoms=n_atoms)
    x = th.randn(6, FEATURES)
    value = head.value_net(x).view(6, 1, n_atoms)
    advantage = head.advantage_net(x).view(6, ACTIONS, n_atoms)
    logits = value + advantage - advantage.mean(dim=1, keepdim=True)
    assert th.allclose(head(x), th.log_softmax(logits, dim=-1), atol=1e-6)


@pytest.mark.parametrize("dueling", [False, True])
def test_c51_log_probs_normalise_and_q_is_expectation(dueling: bool) -> None:
    head = QHead(FEATURES, ACTIONS, dueling=dueling, n_atoms=51, v_min=-5.0, v_max=15.0)
    assert head.support.shape == (51,)
    assert head.support[0] == -5.0 and head.support[-1] == 15.0
    assert "support" in head.state_dict()
    x = th.randn(7, FEATURES)
    log_probs = head(x)
    assert th.allclose(log_probs.exp().sum(dim=-1), th.ones(7, ACTIONS), atol=1e-5)
    expected = (log_probs.exp() * th.linspace(-5.0, 15.0, 51)).sum(dim=-1)
    assert th.allclose(head.q_values(x), expected, atol=1e-5)
    q = head.q_values(x)
    assert (q >= -5.0).all() and (q <= 15.0).all()


def test_q_values_equals_forward_without_atoms() -> None:
    head = QHead(FEATURES, ACTIONS)
    x = th.randn(4, FEATURES)
    assert th.equal(head.q_values(x), head(x))
    assert not hasattr(head, "support")


@pytest.mark.parametrize("n_atoms", [1, 51])
def test_q_head_noise_only_in_training_mode(n_atoms: int) -> None:
    th.manual_seed(0)
    head = QHead(FEATURES, ACTIONS, noisy=True, n_atoms=n_atoms)
    x = th.randn(4, FEATURES)
    head.train()
    before = head.q_values(x)
    head.reset_noise()
    assert not th.allclose(before, head.q_values(x))
    head.eval()
    frozen = head.q_values(x)
    head.reset_noise()
    assert th.equal(frozen, head.q_values(x))


def test_reset_noise_is_noop_without_noisy() -> None:
    head = QHead(FEATURES, ACTIONS, dueling=True).train()
    x = th.randn(4, FEATURES)
    before = head(x)
    head.reset_noise()
    assert th.equal(before, head(x))


def test_q_head_deterministic_under_manual_seed() -> None:
    outs = []
    for _ in range(2):
        th.manual_seed(7)
        head = QHead(FEATURES, ACTIONS, dueling=True, noisy=True, n_atoms=5).train()
        head.reset_noise()
        outs.append(head(th.ones(2, FEATURES)))
    assert th.equal(outs[0], outs[1])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(n_atoms=0), "n_atoms"),
        (dict(n_atoms=2.5), "n_atoms"),
        (dict(n_atoms=51, v_min=1.0, v_max=1.0), "v_min"),
        (dict(v_min=2.0, v_max=-2.0), "v_min"),
        (dict(noisy=True, noisy_sigma_0=0.0), "noisy_sigma_0"),
        (dict(noisy_sigma_0=-1.0), "noisy_sigma_0"),
        (dict(n_actions=0), "n_actions"),
        (dict(features_dim=0), "features_dim"),
        (dict(net_arch=(8, 0)), "net_arch"),
    ],
)
def test_q_head_bad_inputs(kwargs: dict, name: str) -> None:
    args = dict(features_dim=FEATURES, n_actions=ACTIONS) | kwargs
    with pytest.raises(ValueError, match=name):
        QHead(**args)


def test_q_head_rejects_wrong_feature_size() -> None:
    with pytest.raises(ValueError, match="features"):
        QHead(FEATURES, ACTIONS)(th.randn(2, FEATURES + 1))


# ------------------------------------------------------------------------------------ C51 projection

SUPPORT5 = th.tensor([-2.0, -1.0, 0.0, 1.0, 2.0])
PROBS5 = th.tensor([0.1, 0.2, 0.3, 0.25, 0.15])


def project1(probs: th.Tensor, reward: float, discount: float, support: th.Tensor = SUPPORT5) -> th.Tensor:
    return categorical_projection(probs[None], th.tensor([reward]), th.tensor([discount]), support)[0]


def test_projection_between_atoms() -> None:
    # Tz = 0.5 + 0.5 z = [-0.5, 0, 0.5, 1, 1.5]: the outer and middle atoms split half/half between
    # neighbours, 0 and 1 land on atoms.
    expected = th.tensor([0.0, 0.05, 0.05 + 0.2 + 0.15, 0.15 + 0.25 + 0.075, 0.075])
    assert th.allclose(project1(PROBS5, 0.5, 0.5), expected, atol=1e-6)
    # Uneven split: one-hot at z = 0 moved to 0.3 -> 70% on atom 0, 30% on atom 1.
    one_hot = th.tensor([0.0, 0.0, 1.0, 0.0, 0.0])
    assert th.allclose(project1(one_hot, 0.3, 0.9), th.tensor([0.0, 0.0, 0.7, 0.3, 0.0]), atol=1e-6)


def test_projection_on_atoms_keeps_mass() -> None:
    # Shift by one atom (every Tz_j lands exactly on an atom, l == u): the mass must not be lost.
    # Tz = [-1, 0, 1, 2, 3] -> the last one is clipped to 2.
    assert th.allclose(project1(PROBS5, 1.0, 1.0), th.tensor([0.0, 0.1, 0.2, 0.3, 0.4]), atol=1e-6)
    # Identity: r = 0, discount 1.
    assert th.allclose(project1(PROBS5, 0.0, 1.0), PROBS5, atol=1e-6)
    # All mass on the first / last atom (b = 0 and b = n_atoms - 1 exactly).
    assert th.allclose(project1(PROBS5, -2.0, 0.0), th.tensor([1.0, 0, 0, 0, 0]), atol=1e-6)
    assert th.allclose(project1(PROBS5, 2.0, 0.0), th.tensor([0, 0, 0, 0, 1.0]), atol=1e-6)


def test_projection_clips_beyond_support() -> None:
    assert th.allclose(project1(PROBS5, 30.0, 0.99), th.tensor([0, 0, 0, 0, 1.0]), atol=1e-6)
    assert th.allclose(project1(PROBS5, -30.0, 0.99), th.tensor([1.0, 0, 0, 0, 0]), atol=1e-6)
    # Discount 2 stretches the outer atoms past both ends: [-4, -2, 0, 2, 4] -> clipped.
    assert th.allclose(project1(PROBS5, 0.0, 2.0), th.tensor([0.3, 0.0, 0.3, 0.0, 0.4]), atol=1e-6)


def test_projection_terminal_ignores_next_distribution() -> None:
    # discount = 0 (terminated): the target is the reward alone, whatever next_probs is.
    support3 = th.tensor([-1.0, 0.0, 1.0])
    for probs in (th.tensor([1.0, 0.0, 0.0]), th.tensor([0.2, 0.3, 0.5])):
        assert th.allclose(project1(probs, 0.25, 0.0, support3), th.tensor([0.0, 0.75, 0.25]), atol=1e-6)


def reference_projection(probs: th.Tensor, rewards: th.Tensor, discounts: th.Tensor, support: th.Tensor):
    """Bellemare et al. 2017 Algorithm 1 with explicit loops (and the l == u case)."""
    n_atoms = support.numel()
    v_min, v_max = float(support[0]), float(support[-1])
    dz = (v_max - v_min) / (n_atoms - 1)
    out = th.zeros_like(probs)
    for i in range(probs.shape[0]):
        for j in range(n_atoms):
            tz = min(max(float(rewards[i] + discounts[i] * support[j]), v_min), v_max)
            b = (tz - v_min) / dz
            lo, up = int(b // 1), int(-(-b // 1))
            if lo == up:
                out[i, lo] += probs[i, j]
            else:
                out[i, lo] += probs[i, j] * (up - b)
                out[i, up] += probs[i, j] * (b - lo)
    return out


def test_projection_matches_loop_reference_and_conserves_mass() -> None:
    gen = th.Generator().manual_seed(0)
    n, n_atoms = 16, 51
    support = th.linspace(-10.0, 10.0, n_atoms, dtype=th.float64)
    probs = th.softmax(th.randn(n, n_atoms, generator=gen, dtype=th.float64) * 3, dim=-1)
    rewards = th.randn(n, generator=gen, dtype=th.float64) * 8
    discounts = th.rand(n, generator=gen, dtype=th.float64) * 1.2
    discounts[:3] = 0.0
    projected = categorical_projection(probs, rewards, discounts, support)
    assert projected.dtype == th.float64 and projected.shape == (n, n_atoms)
    assert th.allclose(projected, reference_projection(probs, rewards, discounts, support), atol=1e-12)
    assert (projected >= 0).all()
    assert th.allclose(projected.sum(dim=1), th.ones(n, dtype=th.float64), atol=1e-12)


def test_projection_preserves_mean_without_clipping() -> None:
    # Linear interpolation onto neighbours keeps the expectation: E[Phi T Z] = r + discount E[Z].
    gen = th.Generator().manual_seed(1)
    support = th.linspace(-10.0, 10.0, 51)
    probs = th.softmax(th.randn(64, 51, generator=gen), dim=-1)
    rewards = th.rand(64, generator=gen) * 2 - 1
    discounts = th.rand(64, generator=gen) * 0.8  # |Tz| <= 9 < 10: nothing clipped
    projected = categorical_projection(probs, rewards, discounts, support)
    assert th.allclose((projected * support).sum(1), rewards + discounts * (probs * support).sum(1), atol=1e-4)


def test_projection_bad_shapes() -> None:
    with pytest.raises(ValueError, match="support"):
        categorical_projection(PROBS5[None], th.zeros(1), th.zeros(1), th.zeros(1))
    with pytest.raises(ValueError, match="next_probs"):
        categorical_projection(PROBS5[None, :4], th.zeros(1), th.zeros(1), SUPPORT5)
    with pytest.raises(ValueError, match="rewards"):
        categorical_projection(PROBS5[None], th.zeros(2), th.zeros(1), SUPPORT5)
    with pytest.raises(ValueError, match="discounts"):
        categorical_projection(PROBS5[None], th.zeros(1), th.zeros(1, 1), SUPPORT5)


def test_categorical_loss_is_cross_entropy() -> None:
    gen = th.Generator().manual_seed(2)
    target = th.softmax(th.randn(5, 7, generator=gen), dim=-1)
    logits = th.randn(5, 7, generator=gen, requires_grad=True)
    log_probs = th.log_softmax(logits, dim=-1)
    loss = categorical_loss(log_probs, target)
    assert loss.shape == (5,)
    assert th.allclose(loss, -(target * log_probs).sum(-1))
    entropy = -(target * target.log()).sum(-1)
    assert (loss >= entropy - 1e-6).all()  # Gibbs: minimal at log_probs = log(target)
    assert th.allclose(categorical_loss(target.log(), target), entropy, atol=1e-6)
    loss.sum().backward()
    assert logits.grad is not None
    with pytest.raises(ValueError, match="n_atoms"):
        categorical_loss(log_probs, target[:, :6])


def test_head_and_projection_together() -> None:
    # One C51 Double-Q target step on the head's own support, as the algorithm will do it.
    head = QHead(FEATURES, ACTIONS, dueling=True, n_atoms=51, v_min=-20.0, v_max=35.0)
    x_next = th.randn(8, FEATURES)
    with th.no_grad():
        best = head.q_values(x_next).argmax(dim=1)
        next_probs = head(x_next).exp()[th.arange(8), best]
        target = categorical_projection(next_probs, th.full((8,), 2.0), th.full((8,), 0.999), head.support)
    log_probs = head(th.randn(8, FEATURES))[th.arange(8), th.zeros(8, dtype=th.long)]
    loss = categorical_loss(log_probs, target).mean()
    loss.backward()
    assert th.isfinite(loss)
    assert th.allclose(target.sum(1), th.ones(8), atol=1e-5)
