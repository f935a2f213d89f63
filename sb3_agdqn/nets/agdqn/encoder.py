"""
AG-DQN's encoder (paper Fig. 3): the Glimpse Network (Spatial Transformer, Extraction Network, Attention
Mechanism, Gating Mechanism) and the attention-control loop that moves the glimpses (second LSTM and
Emission Network). The first LSTM and the Q-Network are the shared core and head of
:class:`sb3_agdqn.nets.core.RecurrentQNetwork`.

Per step t, with the state :class:`GlimpseState` ``(h, c, h2, c2, locations)`` = (h1, c1, h2, c2, L_t):
    glimpses = SpatialTransformer(image_t, L_t)              K glimpses of g x g pixels
    f        = ExtractionNetwork(glimpses)                    shared over the K glimpses
    context  = GlimpseAttention(f, h1_{t-1})                  multi-head attention across glimpses
    g_t      = GatingMechanism(context, L_t)
    h1, c1   = LSTM1(g_t)                                     -> Q-Network, and attention at t+1
    h2, c2   = LSTM2(h1)
    L_{t+1}  = EmissionNetwork(h2)                            Tanh, in [-1, 1]^2

Remedies of issue 16 (``remedies=(...)``; the default ``()`` is the paper's network exactly, see
:data:`REMEDIES` and docs/architecture.md, "Remedies (issue 16)"):
    "detach"  the Gating Mechanism reads ``L_t.detach()``: the locations get gradient only through the sampler
    "gist"    L_{t+1} = EmissionNetwork([h2_t, Gist(image_t)]); ``gist_to_gating`` also feeds it to the gating;
              ``gist_timing="current"``: L_t = EmissionNetwork([h2_{t-1}, Gist(image_t)]), placed on the frame it
              is emitted from (the state's ``locations`` then holds the step's own glimpses)
    "centre"  the initial layout covers the image centre and every g x g box stays inside the image
    "retina"  each glimpse is a stack of patches at ``retina_scales`` (1x and 2x), resampled to g x g
    "saliency" L_t = soft-argmax of K maps computed from frame t (and h2_{t-1}) by a small CNN
              (:class:`~sb3_agdqn.nets.agdqn.saliency.SaliencyEmission`), in place of the Emission Network; the
              state's ``locations`` hold the step's own glimpses, as with ``gist_timing="current"``; with "gist"
              and ``gist_to_gating`` the gist of frame t reaches the gating alone (a coarse periphery)
    "where"   each glimpse's attention token embeds its location (RAM's what + where): the context then says
              where the agent saw what; the paper's tokens, pooled over the glimpses, do not
    "slots"   the K glimpse tokens, in glimpse order, are concatenated after the pooled context, so the context
              keeps which glimpse saw what (as a CNN's flatten keeps its cells)

``placement_noise=sigma > 0`` (any emitter; not in the paper): while the encoder trains with gradient, each step's
glimpses are cut at ``L_t + sigma * eps`` and the log-density of the offsets is kept for a REINFORCE loss
(:mod:`sb3_agdqn.nets.agdqn.placement`, taken by :meth:`GlimpseNetworkEncoder.take_placement_log_probs`). Acting,
evaluation and the target network use ``L_t`` itself.

``record_placement_maps = True`` (set by ``AGDQN(placement_target_coef > 0)`` around its online pass; remedy
"saliency" only): the training forward passes with gradient keep the placement map of the glimpse that starts
nearest the image centre (:attr:`GlimpseNetworkEncoder.targeted_glimpse`), for a supervised target of where to
look (:func:`~sb3_agdqn.nets.agdqn.placement.placement_target_loss`); with ``placement_target_bottom_up=True`` the
kept map is the frame's part alone (without the memory's top-down map).
"""

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_agdqn.nets.agdqn.attention import GlimpseAttention
from sb3_agdqn.nets.agdqn.emission import EmissionNetwork
from sb3_agdqn.nets.agdqn.extraction import ExtractionNetwork
from sb3_agdqn.nets.agdqn.gating import GatingMechanism
from sb3_agdqn.nets.agdqn.gist import GistNetwork
from sb3_agdqn.nets.agdqn.placement import check_placement_noise
from sb3_agdqn.nets.agdqn.saliency import SaliencyEmission, spatial_softmax
from sb3_agdqn.nets.agdqn.spatial_transformer import (
    SpatialTransformer,
    centred_initial_locations,
    glimpse_coverage,
    initial_locations,
    inside_extent,
)
from sb3_agdqn.nets.core import (
    EncoderDiagnostics,
    RecurrentEncoder,
    RecurrentState,
    replace_state,
    state_field,
)
from sb3_agdqn.nets.initialization import apply_weight_init, check_weight_init


class GlimpseState(NamedTuple):
    """
    AG-DQN's recurrent state. ``h, c``: LSTM1 (the core; h1, c1 in the paper), each ``(B, H)``;
    ``h2, c2``: LSTM2, each ``(B, second_lstm_size)``; ``locations``: ``(B, K, 2)`` glimpse centres
    L_t in ``[-1, 1]^2`` for the step this state goes into.
    """

    h: th.Tensor
    c: th.Tensor
    h2: th.Tensor
    c2: th.Tensor
    locations: th.Tensor


class GlimpseStateWithoutLSTM2(NamedTuple):
    """AG-DQN's state with the ablation ``use_second_lstm=False``: :class:`GlimpseState` without ``h2, c2``."""

    h: th.Tensor
    c: th.Tensor
    locations: th.Tensor


# The remedies of issue 16, by name (docs/architecture.md, "Remedies (issue 16)").
REMEDIES = ("detach", "gist", "centre", "retina", "saliency", "where", "slots")
GIST_TIMINGS = ("next", "current")


def check_remedies(remedies: Sequence[str]) -> tuple[str, ...]:
    """The remedy names as a tuple, or a ``ValueError`` naming an unknown one (a bare string is refused too)."""
    if isinstance(remedies, str):
        raise ValueError(f"`remedies` must be a list of names from {REMEDIES}, got the string {remedies!r}")
    names = tuple(remedies)
    unknown = [name for name in names if name not in REMEDIES]
    if unknown:
        raise ValueError(f"unknown remedy {unknown[0]!r} in `remedies`; choose from {REMEDIES}")
    return names


def _frame_key(encoded: th.Tensor) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    """Identifies one step's frames across views (``encoded[:, t]`` is a new view object at each call)."""
    return encoded.data_ptr(), tuple(encoded.shape), tuple(encoded.stride())


class LocationGradStats:
    """
    Squared norms of the gradient reaching the glimpse locations, summed over the steps and backward passes
    since the last :meth:`take`, per path: ``sampler`` (bilinear sampling) and ``gating`` (the location stream).
    """

    def __init__(self) -> None:
        self.sampler_sq = 0.0
        self.gating_sq = 0.0

    def hook(self, path: str) -> "_GradHook":
        return _GradHook(self, path)

    def take(self) -> dict[str, float]:
        """``{"grad_sampler": norm, "grad_gating": norm}`` since the last call, then reset."""
        out = {"grad_sampler": math.sqrt(self.sampler_sq), "grad_gating": math.sqrt(self.gating_sq)}
        self.sampler_sq = self.gating_sq = 0.0
        return out


class _GradHook:
    def __init__(self, stats: LocationGradStats, path: str) -> None:
        self.stats, self.path = stats, path

    def __call__(self, grad: th.Tensor) -> None:
        value = float(grad.detach().pow(2).sum())
        if self.path == "sampler":
            self.stats.sampler_sq += value
        else:
            self.stats.gating_sq += value


class GlimpseNetworkEncoder(RecurrentEncoder):
    """
    :param observation_space: channel-first image space (any size, aspect ratio and channel count)
    :param hidden_dim: size of LSTM1's hidden state (the attention's condition)
    :param n_glimpses: K, the number of glimpses per step
    :param glimpse_size: g, the side of a glimpse in image pixels
    :param glimpse_features_dim: output size of the Extraction Network per glimpse
    :param extraction_channels: channels of the Extraction Network's convolution/max-pool pairs
    :param extraction_first_stride: stride of the Extraction Network's first convolution. The default 2
        keeps AG-DQN cheaper than DRQN (16 glimpses of 32x32 on 227x227: 24.5 M MACs for the Extraction
        Network instead of 98 M with stride 1, against 80.8 M for NatureCNN; see docs/architecture.md)
    :param extraction_trunk: ``"paper"`` (the conv/pool pairs) or ``"nature"`` (not in the paper: NatureCNN's
        convolutions, DRQN's trunk, for glimpses of at least 36 px; see :class:`ExtractionNetwork`)
    :param attention_dim: size of the attention's reduced tokens and context vector
    :param n_heads: heads of the multi-head attention
    :param gating_hidden_dim: hidden size of the gating streams
    :param features_dim: size of g_t, the input of LSTM1
    :param second_lstm_size: hidden size of LSTM2
    :param emission_net_arch: hidden layers of the Emission Network
    :param use_attention: ablation switch: False replaces multi-head attention by a mean over glimpses
    :param use_gating: ablation switch: False removes the sigmoid gates
    :param use_emission: ablation switch: False keeps the glimpses at the fixed initial layout
    :param use_second_lstm: ablation switch: False feeds the Emission Network from LSTM1 directly
    :param use_location_stream: ablation switch (not in the paper): False drops the Gating Mechanism's location
        stream, so the locations act only through the pixels they cut (and the "where" tokens)
    :param remedies: issue 16's remedies to switch on, names from :data:`REMEDIES`; ``()`` is the paper
    :param gist_size: remedy "gist": side of the pooled frame the Gist Network reads (at most the image side)
    :param gist_dim: remedy "gist": size of the gist vector
    :param gist_to_gating: remedy "gist": also concatenate the gist to the context entering the gating
    :param gist_timing: remedy "gist": ``"next"`` (the paper's timing: the gist of frame t and h2_t emit the
        glimpses of frame t+1) or ``"current"`` (the gist of frame t and h2_{t-1} emit the glimpses of frame t
        itself, before they are cut; needs the second LSTM)
    :param retina_scales: remedy "retina": patch side multipliers, each resampled to g x g
    :param saliency_map_size: remedy "saliency": side of the saliency maps (at most the image side); ``None``: 16,
        or the image's smaller side when that is less
    :param saliency_channels: remedy "saliency": channels of the saliency CNN's hidden layers
    :param saliency_prior_width: remedy "saliency": width of each glimpse's initial Gaussian prior (normalised
        units, the image spans 2)
    :param saliency_gain: remedy "saliency": initial weight of the frame's standardised maps against the prior
    :param saliency_prior: remedy "saliency": ``"gaussian"`` (bumps centred on the layout; their soft-argmax starts
        the glimpses nearer the image centre than the layout, 16 px at 64 px: 24-40 px where the layout says 16-48) or
        ``"calibrated"`` (bumps moved so that a flat frame places every glimpse on the layout itself; not in the paper;
        see :class:`~sb3_agdqn.nets.agdqn.saliency.SaliencyEmission`)
    :param placement_noise: standard deviation (normalised units, the image spans 2) of the offsets added to the
        glimpse locations in training forward passes with gradient, for the placement's REINFORCE loss; 0 (the
        default, and the paper) adds none
    :param placement_target_bottom_up: remedy "saliency": the placement target (``AGDQN(placement_target_coef)``)
        supervises the frame's part of the targeted glimpse's map (:meth:`SaliencyEmission.bottom_up_logits`,
        without the memory's top-down map) instead of the whole map, so that it must be met from the frame itself
    :param weight_init: ``"default"`` (PyTorch's, as the paper's code would have) or ``"orthogonal"`` (not in the paper:
        SB3's ``ortho_init`` for the layers between the pixels and LSTM1, the Extraction Network, the Attention and the
        Gating Mechanism; the emitters, the gist and the LSTMs keep theirs; :mod:`sb3_agdqn.nets.initialization`)
    """

    uses_hidden = True
    init_locations: th.Tensor  # registered buffer, typed for mypy

    def __init__(
        self,
        observation_space: spaces.Box,
        hidden_dim: int,
        n_glimpses: int = 16,
        glimpse_size: int = 32,
        glimpse_features_dim: int = 128,
        extraction_channels: Sequence[int] = (32, 64),
        extraction_first_stride: int = 2,
        extraction_trunk: str = "paper",
        attention_dim: int = 128,
        n_heads: int = 4,
        gating_hidden_dim: int = 128,
        features_dim: int = 256,
        second_lstm_size: int = 128,
        emission_net_arch: Sequence[int] = (128,),
        use_attention: bool = True,
        use_gating: bool = True,
        use_emission: bool = True,
        use_second_lstm: bool = True,
        use_location_stream: bool = True,
        remedies: Sequence[str] = (),
        gist_size: int = 16,
        gist_dim: int = 64,
        gist_to_gating: bool = False,
        gist_timing: str = "next",
        retina_scales: Sequence[int] = (1, 2),
        saliency_map_size: int | None = None,
        saliency_channels: int = 16,
        saliency_prior_width: float = 0.5,
        saliency_gain: float = 1.0,
        saliency_prior: str = "gaussian",
        placement_noise: float = 0.0,
        placement_target_bottom_up: bool = False,
        weight_init: str = "default",
    ) -> None:
        remedies = check_remedies(remedies)
        weight_init = check_weight_init(weight_init)
        placement_noise = check_placement_noise(placement_noise)
        if n_glimpses < 1:
            raise ValueError(f"`n_glimpses` must be >= 1, got {n_glimpses}")
        if glimpse_size < 1:
            raise ValueError(f"`glimpse_size` must be >= 1, got {glimpse_size}")
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(
                f"`observation_space` must be a channel-first image Box (C, H, W) for the Glimpse Network, "
                f"got {observation_space}"
            )
        super().__init__(features_dim)
        n_channels, height, width = observation_space.shape
        if glimpse_size > min(height, width):
            raise ValueError(
                f"`glimpse_size` ({glimpse_size}) must not exceed the image's smaller side ({min(height, width)}); "
                f"the image is {height}x{width}"
            )
        self.n_glimpses = n_glimpses
        self.glimpse_size = glimpse_size
        self.image_hw = (height, width)
        self.coverage = glimpse_coverage(n_glimpses, glimpse_size, (height, width))
        self.use_emission = use_emission
        self.use_second_lstm = use_second_lstm
        self.remedies = remedies
        self.detach_locations = "detach" in remedies
        self.placement_noise = placement_noise
        self._placement_log_probs: list[th.Tensor] = []
        self.record_placement_maps = False
        if not isinstance(placement_target_bottom_up, bool):
            raise ValueError(f"`placement_target_bottom_up` must be a bool, got {placement_target_bottom_up!r}")
        if placement_target_bottom_up and "saliency" not in remedies:
            raise ValueError("`placement_target_bottom_up=True` needs the remedy 'saliency' in `remedies`")
        self.placement_target_bottom_up = placement_target_bottom_up
        self._placement_maps: list[th.Tensor] = []
        if gist_to_gating and "gist" not in remedies:
            raise ValueError("`gist_to_gating=True` needs the remedy 'gist' in `remedies`")
        self.gist = GistNetwork(n_channels, (height, width), gist_size, gist_dim) if "gist" in remedies else None
        self.gist_to_gating = gist_to_gating
        if gist_timing not in GIST_TIMINGS:
            raise ValueError(f"`gist_timing` must be one of {GIST_TIMINGS}, got {gist_timing!r}")
        if gist_timing == "current" and not use_second_lstm:
            raise ValueError("`gist_timing='current'` needs the second LSTM (`use_second_lstm=True`)")
        # "current": the state's locations are those the step cut, emitted in attend from the step's frame.
        self.gist_timing = gist_timing
        use_saliency = "saliency" in remedies
        # SaliencyEmission checks the value; without saliency the prior would be ignored, so only the default passes.
        if saliency_prior != "gaussian" and not use_saliency:
            raise ValueError(f"`saliency_prior={saliency_prior!r}` needs the remedy 'saliency' in `remedies`")
        if use_saliency and not use_emission:
            raise ValueError("the remedy 'saliency' replaces the Emission Network: it cannot be combined with "
                             "`use_emission=False`")
        if use_saliency and self.gist is not None and (not gist_to_gating or gist_timing != "next"):
            # The saliency maps replace the Emission Network the gist feeds: with them the gist is a coarse view of
            # the whole frame for the gating alone (a periphery), and it has no timing of its own.
            raise ValueError(
                "the remedy 'saliency' replaces the Emission Network the gist feeds: with 'gist' it needs "
                "`gist_to_gating=True` (the gist then reaches the gating alone) and the default `gist_timing`"
            )
        self.emits_for_current_frame = use_emission and (
            use_saliency or (self.gist is not None and gist_timing == "current"))
        scales = tuple(int(s) for s in retina_scales) if "retina" in remedies else (1,)
        self.spatial_transformer = SpatialTransformer(glimpse_size, scales=scales)
        # Off by default (zero cost): AGDQN(glimpse_diagnostics=True) switches it on during training.
        self.track_location_grads = False
        self.location_grad_stats = LocationGradStats()
        self.extraction = ExtractionNetwork(
            n_channels * len(scales),
            glimpse_size,
            features_dim=glimpse_features_dim,
            channels=tuple(extraction_channels),
            first_stride=extraction_first_stride,
            trunk=extraction_trunk,
        )
        self.attention = GlimpseAttention(
            glimpse_features_dim, hidden_dim, embed_dim=attention_dim, n_heads=n_heads, use_attention=use_attention,
            use_locations="where" in remedies, slots=n_glimpses if "slots" in remedies else 0,
        )
        gist_in_gating = gist_dim if gist_to_gating else 0
        self.gating = GatingMechanism(
            self.attention.context_dim + gist_in_gating,
            n_glimpses,
            hidden_dim=gating_hidden_dim,
            out_dim=features_dim,
            use_gating=use_gating,
            use_location_stream=use_location_stream,
        )
        if "centre" in remedies:
            if glimpse_size >= min(height, width):
                raise ValueError(
                    f"the remedy 'centre' keeps every glimpse inside the image: `glimpse_size` ({glimpse_size}) "
                    f"must be smaller than the image's smaller side ({min(height, width)})"
                )
            extent = inside_extent(glimpse_size, (height, width))
            layout = centred_initial_locations(n_glimpses, (height, width), extent)
        else:
            extent, layout = (1.0, 1.0), initial_locations(n_glimpses, (height, width))
        self.extent = (float(extent[0]), float(extent[1]))
        self.register_buffer("init_locations", layout.float())
        # The glimpse a placement target steers: the one starting nearest the centre (the centred layout's (0, 0)).
        self.targeted_glimpse = int(self.init_locations.norm(dim=1).argmin())
        self.second_lstm = nn.LSTMCell(hidden_dim, second_lstm_size) if use_second_lstm else None
        self.second_lstm_size = second_lstm_size
        memory_size = second_lstm_size if use_second_lstm else hidden_dim
        self.emission: EmissionNetwork | SaliencyEmission
        if use_saliency:
            self.emission = SaliencyEmission(
                n_channels, (height, width), n_glimpses, self.init_locations, condition_dim=memory_size,
                map_size=min(16, height, width) if saliency_map_size is None else saliency_map_size,
                hidden_channels=saliency_channels, prior_width=saliency_prior_width, gain=saliency_gain, extent=extent,
                prior=saliency_prior,
            )
        else:
            self.emission = EmissionNetwork(
                memory_size + (gist_dim if self.gist else 0),
                n_glimpses,
                net_arch=tuple(emission_net_arch),
                init_locations=self.init_locations,
                extent=extent,
            )
        # The layers between the pixels and LSTM1 (the emitters read the memory, not the pixels).
        apply_weight_init(weight_init, (self.extraction, self.attention, self.gating))
        self.state_type = GlimpseState if use_second_lstm else GlimpseStateWithoutLSTM2
        # The current-frame emitters' L_t from attend, for advance() of the same step (not recomputed).
        self._emitted: tuple[tuple[int, tuple[int, ...], tuple[int, ...]], th.Tensor] | None = None

    def extra_state_shapes(self) -> tuple[tuple[int, ...], ...]:
        locations = (self.n_glimpses, 2)
        if self.second_lstm is None:
            return (locations,)
        return ((self.second_lstm_size,), (self.second_lstm_size,), locations)

    def initial_extra_state(self, batch_size: int, device: th.device) -> tuple[th.Tensor, ...]:
        locations = self.init_locations.to(device).expand(batch_size, -1, -1).clone()
        if self.second_lstm is None:
            return (locations,)
        zeros = th.zeros(batch_size, self.second_lstm_size, device=device)
        return (zeros, zeros.clone(), locations)

    def attend_and_report(
        self, encoded: th.Tensor, state: RecurrentState | None
    ) -> tuple[th.Tensor, EncoderDiagnostics]:
        assert state is not None, "the Attention Mechanism needs LSTM1's previous hidden state"
        if self.emits_for_current_frame:
            record = self.record_placement_maps and self.training and th.is_grad_enabled()
            locations = self._current_locations(encoded, state, record=record)
        else:
            locations = state_field(state, "locations")
        if self.placement_noise > 0 and self.training and th.is_grad_enabled():
            locations = self._sample_placement(locations)
        if self.emits_for_current_frame:
            self._emitted = (_frame_key(encoded), locations)  # advance() of this step stores them in the state
        batch = encoded.shape[0]
        for_sampler, for_gating = locations, locations.detach() if self.detach_locations else locations
        if self.track_location_grads and locations.requires_grad and th.is_grad_enabled():
            # Two views of the same tensor, so each path's gradient is seen on its own.
            for_sampler = locations.view_as(locations)
            for_sampler.register_hook(self.location_grad_stats.hook("sampler"))
            if not self.detach_locations:
                for_gating = locations.view_as(locations)
                for_gating.register_hook(self.location_grad_stats.hook("gating"))
        glimpses = self.spatial_transformer(encoded, for_sampler)  # (B, K, C, g, g)
        # channels_last: on CPU, max-pool over NCHW maps is ~10x slower than over NHWC ones (it dominated
        # the step); the convolutions keep the layout and Flatten still reads in (C, h, w) order.
        glimpses = glimpses.flatten(0, 1).contiguous(memory_format=th.channels_last)
        features = self.extraction(glimpses).unflatten(0, (batch, self.n_glimpses))
        # The "where" tokens read the locations as an input feature, as the gating does ("detach" detaches both).
        context, weights = self.attention(features, state_field(state, "h"), for_gating)
        if self.gist is not None and self.gist_to_gating:
            context = th.cat([context, self.gist(encoded)], dim=-1)
        g_t, gates = self.gating.gated(context, for_gating)
        report = EncoderDiagnostics(
            locations=locations.detach(),
            attention_weights=weights.detach(),
            gates=None if gates is None else (gates[0].detach(), gates[1].detach()),
            glimpse_size=self.glimpse_size,
        )
        return g_t, report

    def _sample_placement(self, mean: th.Tensor) -> th.Tensor:
        """``mean + sigma * eps``, kept inside the emitter's extent; records the offsets' log-density."""
        sample = mean + self.placement_noise * th.randn_like(mean)
        log_prob = th.distributions.Normal(mean, self.placement_noise).log_prob(sample.detach())
        self._placement_log_probs.append(log_prob.sum(dim=(1, 2)))
        limit = mean.new_tensor(self.extent)
        return th.maximum(th.minimum(sample, limit), -limit)

    def take_placement_log_probs(self) -> th.Tensor | None:
        """
        ``(B, T)`` log-densities of the placements sampled since the last call, one column per step in order
        (``None`` if none was), then forget them.
        """
        log_probs, self._placement_log_probs = self._placement_log_probs, []
        return th.stack(log_probs, dim=1) if log_probs else None

    def take_placement_maps(self) -> th.Tensor | None:
        """
        ``(B, T, s, s)`` placement probabilities of :attr:`targeted_glimpse` recorded since the last call, one per
        step in order (``None`` if none was), then forget them.
        """
        maps, self._placement_maps = self._placement_maps, []
        return th.stack(maps, dim=1) if maps else None

    def placement_bin_centres(self) -> tuple[th.Tensor, th.Tensor]:
        """``(x, y)`` centres of the placement maps' columns and rows (remedy "saliency" only)."""
        if not isinstance(self.emission, SaliencyEmission):
            raise ValueError("placement maps exist with the remedy 'saliency' only")
        return self.emission.centres_x, self.emission.centres_y

    def _current_locations(self, encoded: th.Tensor, state: RecurrentState, record: bool = False) -> th.Tensor:
        """
        L_t for the frame it is cut from: ``Saliency(frame_t, h2_{t-1})`` (remedy "saliency"; ``h1_{t-1}`` without
        the second LSTM), or ``Emission([h2_{t-1}, Gist(frame_t)])`` (``gist_timing="current"``). ``record`` keeps
        the targeted glimpse's placement map (saliency only) for :meth:`take_placement_maps`.
        """
        if isinstance(self.emission, SaliencyEmission):
            memory = state_field(state, "h" if self.second_lstm is None else "h2")
            if not record:
                return self.emission.locate(self.emission.maps(encoded, memory))
            bottom_up = self.emission.bottom_up_logits(encoded)
            probs = self.emission.maps_from_logits(bottom_up, memory)
            kept = spatial_softmax(bottom_up) if self.placement_target_bottom_up else probs
            self._placement_maps.append(kept[:, self.targeted_glimpse])
            return self.emission.locate(probs)
        assert self.gist is not None
        return self.emission(th.cat([state_field(state, "h2"), self.gist(encoded)], dim=-1))

    def _emitted_locations(self, encoded: th.Tensor, state: RecurrentState) -> th.Tensor:
        """The L_t that ``attend`` emitted for this step's frames, else computed again from ``state``."""
        emitted, self._emitted = self._emitted, None
        if emitted is not None and emitted[0] == _frame_key(encoded):
            return emitted[1]
        if self.second_lstm is None:
            # The core has stepped: state.h is h1_t now, not the h1_{t-1} the locations were emitted from.
            raise ValueError("advance() of the remedy 'saliency' without the second LSTM must follow attend()")
        return self._current_locations(encoded, state)  # the state still holds h2_{t-1}

    def advance(self, state: RecurrentState, encoded: th.Tensor | None = None) -> RecurrentState:
        if self.emits_for_current_frame:
            # The step's own L_t (emitted in attend, from h2_{t-1} or h1_{t-1} and the frame) is stored as the
            # step's glimpses; then LSTM2 steps.
            if encoded is None:
                raise ValueError(
                    "the remedies 'gist' and 'saliency' need this step's frames in `advance(state, encoded)`")
            locations = self._emitted_locations(encoded, state)
            if self.second_lstm is None:  # only the saliency remedy runs without it (checked in __init__)
                return replace_state(state, locations=locations)
            h2, c2 = self.second_lstm(state_field(state, "h"), (state_field(state, "h2"), state_field(state, "c2")))
            return replace_state(state, h2=h2, c2=c2, locations=locations)
        h = state_field(state, "h")
        if self.second_lstm is None:
            emission_input, lstm2 = h, {}
        else:
            h2, c2 = self.second_lstm(h, (state_field(state, "h2"), state_field(state, "c2")))
            emission_input, lstm2 = h2, {"h2": h2, "c2": c2}
        if not self.use_emission:
            return replace_state(state, **lstm2, locations=state_field(state, "locations"))
        if self.gist is not None:
            # The paper's timing kept: L_{t+1} comes from step t's h2 and the gist of frame t, the newest frame.
            if encoded is None:
                raise ValueError("the remedy 'gist' needs this step's frames in `advance(state, encoded)`")
            emission_input = th.cat([emission_input, self.gist(encoded)], dim=-1)
        return replace_state(state, **lstm2, locations=self.emission(emission_input))

    def gradient_diagnostics(self) -> dict[str, float]:
        """
        Norms of the gradient that reached the glimpse locations through the sampler and through the gating,
        over the backward passes since the last call (``track_location_grads`` must be on); then reset.
        """
        return self.location_grad_stats.take()

    def describe(self) -> str:
        extra = f", remedies {'+'.join(self.remedies)}" if self.remedies else ""
        return f"AG-DQN: {self.n_glimpses} glimpses of {self.glimpse_size} px{extra}"
