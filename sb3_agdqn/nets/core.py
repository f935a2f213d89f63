"""
The recurrent core shared by every policy (paper Fig. 3, "Recurrent Network"): the encoder interface, LSTM1
and the unrolling over sequences.

Every Q network is ``encoder -> LSTM1 (the core) -> Q head``. The policies differ only in their
:class:`RecurrentEncoder`; :class:`RecurrentQNetwork` holds the encoder, LSTM1 and the
:class:`~sb3_agdqn.nets.q_head.QHead`, and runs them over a sequence. It knows no training loop and
nothing of SB3's policies (those are in :mod:`sb3_agdqn.common.policies`).
"""

from typing import Any, cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs
from torch import nn

from sb3_agdqn.nets.q_head import QHead

# A recurrent state is a tuple of tensors whose first dimension is the batch:
# (h, c) for DRQN/DARQN, (h1, c1, h2, c2, locations) for AG-DQN, () for feed-forward policies.
RecurrentState = tuple[th.Tensor, ...]


def check_attention_inputs(
    tokens: th.Tensor, h_prev: th.Tensor, feature_dim: int, hidden_dim: int, name: str, axis: str
) -> None:
    """Raise unless ``tokens`` is ``(B, axis, feature_dim)`` and ``h_prev`` ``(B, hidden_dim)`` (both attentions)."""
    b, _, d = tokens.shape
    if d != feature_dim or h_prev.shape != (b, hidden_dim):
        raise ValueError(
            f"expected {name} (B, {axis}, {feature_dim}) and h_prev (B, {hidden_dim}), "
            f"got {tuple(tokens.shape)} and {tuple(h_prev.shape)}"
        )


class RecurrentEncoder(nn.Module):
    """
    Turns an observation (and the previous recurrent state) into the input of the recurrent core.

    The work is split in two so that time-independent parts run batched over all ``B * T`` frames:
    :meth:`encode_frames` sees frames only; :meth:`attend` runs once per time step and may read the
    core's previous hidden state ``h_prev`` and the encoder's own extra state (AG-DQN's glimpse
    locations and second LSTM). Encoders with ``uses_hidden = False`` and no extra state let the
    core run over the whole sequence in one call.

    :param features_dim: size of the vector :meth:`attend` returns
    """

    uses_hidden: bool = False

    def __init__(self, features_dim: int) -> None:
        super().__init__()
        self.features_dim = features_dim

    def extra_state_shapes(self) -> tuple[tuple[int, ...], ...]:
        """Shapes (without batch) of the state entries this encoder adds after the core's ``(h, c)``."""
        return ()

    def initial_extra_state(self, batch_size: int, device: th.device) -> RecurrentState:
        """The extra state at an episode start."""
        return ()

    def encode_frames(self, frames: th.Tensor) -> th.Tensor:
        """Time-independent encoding of preprocessed frames ``(N, *obs_shape)``."""
        return frames

    def attend(self, encoded: th.Tensor, h_prev: th.Tensor | None, extra: RecurrentState) -> th.Tensor:
        """One step: encoded frames ``(B, ...)`` (and the previous state) -> core input ``(B, features_dim)``."""
        raise NotImplementedError

    def update_extra_state(self, h: th.Tensor, extra: RecurrentState) -> RecurrentState:
        """The extra state after the core produced ``h`` at this step."""
        return extra


class RecurrentQNetwork(nn.Module):
    """
    Encoder, LSTM core and Q head: maps a sequence of observations and a start state to head outputs.

    :param observation_space: observation space (channel-first for images, as SB3 transposes them)
    :param encoder: the policy's encoder
    :param n_actions: number of discrete actions
    :param lstm_hidden_size: size of the LSTM core; 0 builds a feed-forward network (no core, empty state)
    :param head_kwargs: keyword arguments of :class:`QHead` (net_arch, dueling, noisy, n_atoms, ...)
    :param normalize_images: divide uint8 images by 255
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        encoder: RecurrentEncoder,
        n_actions: int,
        lstm_hidden_size: int,
        head_kwargs: dict[str, Any],
        normalize_images: bool = True,
    ) -> None:
        super().__init__()
        if lstm_hidden_size < 0:
            raise ValueError(f"`lstm_hidden_size` must be >= 0 (0 = feed-forward), got {lstm_hidden_size}")
        self.observation_space = observation_space
        self.normalize_images = normalize_images
        self.encoder = encoder
        self.lstm_hidden_size = lstm_hidden_size
        self.lstm = nn.LSTM(encoder.features_dim, lstm_hidden_size, batch_first=True) if lstm_hidden_size else None
        head_input = lstm_hidden_size if lstm_hidden_size else encoder.features_dim
        self.q_head = QHead(head_input, n_actions, **head_kwargs)

    @property
    def is_recurrent(self) -> bool:
        return self.lstm is not None

    @property
    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        """Shapes (without batch) of the recurrent state entries: ``(h, c, *encoder extras)``."""
        if self.lstm is None:
            return ()
        hidden = (self.lstm_hidden_size,)
        return (hidden, hidden, *self.encoder.extra_state_shapes())

    def initial_state(self, batch_size: int, device: th.device | None = None) -> RecurrentState:
        """The state at an episode start: zeros for the core plus the encoder's own initial extras."""
        if self.lstm is None:
            return ()
        device = device if device is not None else next(self.parameters()).device
        zeros = th.zeros(batch_size, self.lstm_hidden_size, device=device)
        return (zeros, zeros.clone(), *self.encoder.initial_extra_state(batch_size, device))

    def reset_state(self, state: RecurrentState, episode_start: th.Tensor) -> RecurrentState:
        """Replace the state of the rows where ``episode_start`` is set by the initial state."""
        if not state:
            return state
        initial = self.initial_state(episode_start.shape[0], episode_start.device)
        reset = episode_start.bool()
        return tuple(th.where(reset.view(-1, *([1] * (s.dim() - 1))), init, s) for s, init in zip(state, initial))

    def _preprocess(self, obs: th.Tensor) -> th.Tensor:
        if obs.dtype == th.uint8 and self.normalize_images:
            return obs.float().div_(255.0)  # in place: SB3's out-of-place division costs a copy of every frame
        processed = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        return cast(th.Tensor, processed).float()  # Box spaces: never a dict

    def unroll(self, observations: th.Tensor, state: RecurrentState) -> tuple[th.Tensor, RecurrentState]:
        """
        Run the network over a sequence (no resets inside it).

        :param observations: ``(B, T, *obs_shape)`` raw observations
        :param state: the state before the first step (empty tuple for feed-forward networks)
        :return: the head outputs ``(B, T, n_actions)`` (or ``(B, T, n_actions, n_atoms)`` log-probabilities
            for C51) and the state after the last step
        """
        batch, steps = observations.shape[:2]
        encoded = self.encoder.encode_frames(self._preprocess(observations.flatten(0, 1)))
        if self.lstm is None:
            features = self.encoder.attend(encoded, None, ())
            return self.q_head(features).unflatten(0, (batch, steps)), ()
        encoded = encoded.unflatten(0, (batch, steps))
        h, c, *extra = state
        if not self.encoder.uses_hidden and not extra:
            # Nothing depends on the previous step: encode every frame at once, one LSTM call.
            features = self.encoder.attend(encoded.flatten(0, 1), None, ()).unflatten(0, (batch, steps))
            core_out, (h_n, c_n) = self.lstm(features, (h.unsqueeze(0).contiguous(), c.unsqueeze(0).contiguous()))
            new_state: RecurrentState = (h_n[0], c_n[0])
        else:
            # Step by step with the LSTM's own weights: torch.lstm_cell is ~5x cheaper per step than nn.LSTM's
            # oneDNN call on CPU, and gives the same result.
            lstm = self.lstm
            weights = cast(
                tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor],
                (lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0),
            )
            outputs = []
            extras: RecurrentState = tuple(extra)
            for t in range(steps):
                features = self.encoder.attend(encoded[:, t], h, extras)
                h, c = th.lstm_cell(features, (h, c), *weights)
                extras = self.encoder.update_extra_state(h, extras)
                outputs.append(h)
            core_out = th.stack(outputs, dim=1)
            new_state = (h, c, *extras)
        return self.q_head(core_out.flatten(0, 1)).unflatten(0, (batch, steps)), new_state

    def q_values(self, head_output: th.Tensor) -> th.Tensor:
        """Q-values from head outputs (the expectation over the support for C51)."""
        if self.q_head.n_atoms == 1:
            return head_output
        return (head_output.exp() * self.q_head.support).sum(-1)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """Q-values of single observations ``(B, *obs_shape)`` from the initial state (SB3's QNetwork API)."""
        out, _ = self.unroll(obs.unsqueeze(1), self.initial_state(obs.shape[0], obs.device))
        return self.q_values(out[:, 0])
