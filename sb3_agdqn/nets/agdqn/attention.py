"""
AG-DQN's Attention Mechanism (paper Fig. 3, in the Glimpse Network).

:class:`GlimpseAttention` follows the paper's words: each glimpse feature is concatenated with the first
LSTM's previous hidden state ``h1_{t-1}``, reduced by a fully connected layer, and multi-head attention over
the K reduced glimpse tokens gives the context vector.

Design choice (the paper does not fix it): the attention *query* is a linear map of ``h1_{t-1}`` and the
K tokens are the keys and values, so each head yields one clean distribution over the glimpses ("which
glimpse matters given what the agent remembers"); the returned weights are those distributions averaged
over the heads (non-negative, sum 1 over K). The context adds the *mean token* as a residual:

- it gives every glimpse a direct gradient path from the start of training, when the attention is near
  uniform and its value projection still random;
- the context stays informative even if the attention collapses onto one glimpse;
- the ablation ``use_attention=False`` is then exactly "the residual alone" (mean of the tokens, uniform
  weights), so the switch removes only the attention and nothing else.

The paper's tokens carry no location: the context, a weighted sum over the glimpses, is the same whichever glimpse
saw an obstacle, so it cannot tell an obstacle on the left from one on the right (the location stream of the Gating
Mechanism holds the K locations, but not which features came from which). Issue 16's remedy "where" adds, as RAM's
glimpse network does ("what" + "where"), a linear embedding of each glimpse's location inside its token:
``token_k = ReLU(W_r [f_k, h1_{t-1}] + W_l L_k)``.

Issue 16's remedy "slots" keeps the glimpses apart instead: the K tokens, in glimpse order, are concatenated after
the pooled context (``context = [attended + mean token, token_1, ..., token_K]``), as a CNN's flatten keeps which
cell saw what. The glimpse order has a meaning because glimpse k starts from the k-th place of the layout and its
emitter moves it from there. Unlike "where", the obstacle's side survives even if the placement does not move.
"""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_agdqn.nets.core import check_attention_inputs


class GlimpseAttention(nn.Module):
    """
    AG-DQN's Attention Mechanism: glimpse features + previous hidden state -> context vector.

    :param feature_dim: size ``D`` of one glimpse feature (the Extraction Network's ``features_dim``).
    :param hidden_dim: size ``H`` of ``h1_{t-1}``, the first LSTM's hidden state.
    :param embed_dim: size of the reduced tokens and of the context vector; divisible by ``n_heads``.
    :param n_heads: number of attention heads.
    :param use_attention: ``False`` (ablation) replaces the attention by the mean of the reduced tokens
        and reports uniform weights; the reduction layer is kept.
    :param use_locations: remedy "where": each token also embeds its glimpse's location ``(x, y)``.
    :param slots: remedy "slots": the number K of glimpses whose tokens are also concatenated, in order, to the
        context (0, the paper: the pooled context alone). The context then has :attr:`context_dim`
        ``= embed_dim * (1 + slots)`` entries.
    """

    def __init__(
        self,
        feature_dim: int,
        hidden_dim: int,
        embed_dim: int = 128,
        n_heads: int = 4,
        use_attention: bool = True,
        use_locations: bool = False,
        slots: int = 0,
    ) -> None:
        super().__init__()
        if embed_dim % n_heads != 0:
            raise ValueError(f"embed_dim ({embed_dim}) must be divisible by n_heads ({n_heads})")
        if isinstance(slots, bool) or not isinstance(slots, int) or slots < 0:
            raise ValueError(f"`slots` must be an integer >= 0 (the number of glimpses, or 0), got {slots!r}")
        self.feature_dim, self.hidden_dim, self.embed_dim = feature_dim, hidden_dim, embed_dim
        self.slots = slots
        self.context_dim = embed_dim * (1 + slots)
        self.use_attention = use_attention
        # FC reduction of [glimpse feature, h_{t-1}] -> one token per glimpse.
        self.reduction = nn.Sequential(nn.Linear(feature_dim + hidden_dim, embed_dim), nn.ReLU())
        # Remedy "where": added before the reduction's ReLU (RAM's what + where). No bias: the reduction has one.
        self.where = nn.Linear(2, embed_dim, bias=False) if use_locations else None
        # Built even when unused, so both settings have the same parameters (ablations can share weights).
        self.query = nn.Linear(hidden_dim, embed_dim)
        self.attention = nn.MultiheadAttention(embed_dim, n_heads, batch_first=True)

    def forward(
        self, glimpse_features: th.Tensor, h_prev: th.Tensor, locations: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :param glimpse_features: ``(B, K, D)`` features of the K glimpses.
        :param h_prev: ``(B, H)`` first LSTM's hidden state of the previous step (zeros at an episode start).
        :param locations: ``(B, K, 2)`` where the glimpses were cut; needed with ``use_locations``, else unused.
        :return: ``(context (B, context_dim), weights (B, K))``; the weights sum to 1 over K.
        """
        check_attention_inputs(glimpse_features, h_prev, self.feature_dim, self.hidden_dim, "glimpse_features", "K")
        b, k, _ = glimpse_features.shape
        if self.slots and k != self.slots:
            raise ValueError(f"the remedy 'slots' was built for {self.slots} glimpses, got {k}")
        h_tiled = h_prev.unsqueeze(1).expand(b, k, self.hidden_dim)
        if self.where is None:
            tokens = self.reduction(th.cat([glimpse_features, h_tiled], dim=-1))  # (B, K, E)
        else:
            if locations is None or locations.shape != (b, k, 2):
                got = None if locations is None else tuple(locations.shape)
                raise ValueError(f"the remedy 'where' needs the glimpse locations (B, {k}, 2), got {got}")
            linear, relu = self.reduction[0], self.reduction[1]
            tokens = relu(linear(th.cat([glimpse_features, h_tiled], dim=-1)) + self.where(locations))
        mean_token = tokens.mean(dim=1)
        if not self.use_attention:
            context, weights = mean_token, tokens.new_full((b, k), 1.0 / k)
        else:
            query = self.query(h_prev).unsqueeze(1)  # (B, 1, E)
            attended, weights = self.attention(query, tokens, tokens, need_weights=True, average_attn_weights=True)
            context, weights = attended.squeeze(1) + mean_token, weights.squeeze(1)
        if self.slots:
            context = th.cat([context, tokens.flatten(1)], dim=-1)
        return context, weights
