"""
The policies of :class:`sb3_agdqn.AGDQN`. They share :class:`RecurrentQPolicy` and differ only in their encoder:

================  ================================================  ==========================
alias             encoder                                           core
================  ================================================  ==========================
AGDQNPolicy       Glimpse Network + LSTM2 + Emission Network        LSTM1
DARQNPolicy       NatureCNN feature map + soft attention             LSTM
DRQNPolicy        NatureCNN                                          LSTM
MlpDRQNPolicy     flatten                                            LSTM
CnnPolicy         NatureCNN                                          none (Double DQN)
MlpPolicy         flatten                                            none (Double DQN)
================  ================================================  ==========================
"""

import io
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import get_device

from sb3_agdqn.common.policies import RecurrentQPolicy
from sb3_agdqn.nets.agdqn.encoder import GlimpseNetworkEncoder, check_remedies
from sb3_agdqn.nets.baselines.darqn import DARQNEncoder
from sb3_agdqn.nets.baselines.drqn import NATURE_CNN_MIN_SIDE, FrameEncoder
from sb3_agdqn.nets.core import RecurrentEncoder
from sb3_agdqn.nets.initialization import apply_weight_init, check_weight_init

# AGDQNPolicy's remedies when none are named: issue 16's winner over 3 seeds at 20k steps (docs/results/remedies),
# 0.73 [0.70, 0.78] success on unseen layouts against the paper network's 0.58 [0.53, 0.62].
DEFAULT_REMEDIES: tuple[str, ...] = ("saliency", "centre")


def resolve_remedies(remedies: Sequence[str] | None, paper: bool, glimpse_kwargs: Mapping[str, Any]) -> list[str]:
    """
    The remedies an :class:`AGDQNPolicy` builds.

    :param remedies: the names asked for; ``None`` asks for :data:`DEFAULT_REMEDIES`
    :param paper: the paper's network, no remedy
    :param glimpse_kwargs: the policy's ``glimpse_kwargs``; with ``use_emission=False`` the default drops
        ``"saliency"`` (which is an emission), and the glimpses stay where ``"centre"`` puts them
    :return: the checked names
    """
    if not isinstance(paper, bool):
        raise ValueError(f"`paper` must be True or False, got {paper!r}")
    if paper:
        if remedies:
            raise ValueError(f"`paper=True` is the paper's network: it takes no `remedies` (got {list(remedies)!r})")
        return []
    if remedies is None:
        if glimpse_kwargs.get("use_emission", True) is False:
            # The ablation of the default: its saliency is its emission, so the glimpses stay on the centred layout.
            return [name for name in DEFAULT_REMEDIES if name != "saliency"]
        return list(DEFAULT_REMEDIES)
    return list(check_remedies(remedies))


def pin_remedies(policy_kwargs: Mapping[str, Any], saved_before_default: bool = False) -> dict[str, Any]:
    """
    ``policy_kwargs`` of an :class:`AGDQNPolicy` with its remedies named, so that a checkpoint rebuilds the same
    network whatever :data:`DEFAULT_REMEDIES` becomes.

    :param policy_kwargs: the keyword arguments of the policy
    :param saved_before_default: they were read from a checkpoint: one without ``remedies`` predates the default
        and holds the paper's network
    :return: a copy with ``remedies`` set
    """
    kwargs = dict(policy_kwargs)
    if "remedies" not in kwargs:
        kwargs["remedies"] = [] if saved_before_default else resolve_remedies(
            None, kwargs.get("paper", False), kwargs.get("glimpse_kwargs") or {})
    return kwargs


class DRQNPolicy(RecurrentQPolicy):
    """
    DRQN (Hausknecht & Stone 2015): a features extractor per frame, an LSTM, the Q head.

    :param features_extractor_class: SB3 features extractor (NatureCNN for images)
    :param features_extractor_kwargs: its keyword arguments
    :param weight_init: ``"default"`` (PyTorch's, as SB3's DQN) or ``"orthogonal"`` (SB3's ``ortho_init`` for the
        features extractor; not in the DRQN paper; refused where the extractor has no layers, as the vector
        policies' flatten): see :mod:`sb3_agdqn.nets.initialization`
    :param kwargs: see :class:`RecurrentQPolicy`
    """

    requires_image: bool | None = True
    default_features_extractor: type[BaseFeaturesExtractor] = NatureCNN

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        weight_init: str = "default",
        **kwargs: Any,
    ) -> None:
        self.weight_init = check_weight_init(weight_init)
        # Not ``features_extractor_class``: SB3's BaseModel.__init__ overwrites that attribute with its own default.
        self.frame_extractor_class = features_extractor_class or self.default_features_extractor
        self.frame_extractor_kwargs = dict(features_extractor_kwargs or {})
        self.min_image_side = NATURE_CNN_MIN_SIDE if self.frame_extractor_class is NatureCNN else 0
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def make_encoder(self) -> RecurrentEncoder:
        encoder = FrameEncoder(self.frame_extractor_class(self.observation_space, **self.frame_extractor_kwargs))
        apply_weight_init(self.weight_init, (encoder,))
        return encoder

    def _encoder_kwargs(self) -> dict[str, Any]:
        return dict(
            features_extractor_class=self.frame_extractor_class,
            features_extractor_kwargs=self.frame_extractor_kwargs,
            weight_init=self.weight_init,
        )


class MlpDRQNPolicy(DRQNPolicy):
    """DRQN for vector observations: the flattened observation goes straight into the LSTM."""

    requires_image = False
    default_features_extractor = FlattenExtractor

    def __init__(self, *args: Any, net_arch: list[int] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, net_arch=[64] if net_arch is None else net_arch, **kwargs)


class CnnPolicy(DRQNPolicy):
    """Feed-forward Q policy on images (NatureCNN -> Q head): the Double DQN baseline of the paper."""

    def __init__(self, *args: Any, lstm_hidden_size: int = 0, net_arch: list[int] | None = None, **kwargs: Any) -> None:
        super().__init__(
            *args, lstm_hidden_size=lstm_hidden_size, net_arch=[] if net_arch is None else net_arch, **kwargs
        )


class MlpPolicy(MlpDRQNPolicy):
    """Feed-forward Q policy on vectors (SB3 DQN's MlpPolicy: two hidden layers of 64)."""

    def __init__(self, *args: Any, lstm_hidden_size: int = 0, net_arch: list[int] | None = None, **kwargs: Any) -> None:
        super().__init__(
            *args, lstm_hidden_size=lstm_hidden_size, net_arch=[64, 64] if net_arch is None else net_arch, **kwargs
        )


class DARQNPolicy(RecurrentQPolicy):
    """
    DARQN (Sorokin et al. 2015) with soft attention over the whole image's CNN feature map.

    :param attention_dim: hidden size of the soft attention
    :param weight_init: ``"default"`` or ``"orthogonal"`` for the CNN and the attention, as :class:`DRQNPolicy`'s
    :param kwargs: see :class:`RecurrentQPolicy`
    """

    requires_image = True
    min_image_side = NATURE_CNN_MIN_SIDE

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        attention_dim: int = 256,
        weight_init: str = "default",
        **kwargs: Any,
    ) -> None:
        self.attention_dim = attention_dim
        self.weight_init = check_weight_init(weight_init)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
        if self.lstm_hidden_size < 1:
            raise ValueError("`lstm_hidden_size` must be >= 1 for DARQNPolicy (its attention reads the LSTM state)")

    def make_encoder(self) -> RecurrentEncoder:
        encoder = DARQNEncoder(self.observation_space, self.lstm_hidden_size, self.attention_dim)  # type: ignore[arg-type]
        apply_weight_init(self.weight_init, (encoder,))
        return encoder

    def _encoder_kwargs(self) -> dict[str, Any]:
        return dict(attention_dim=self.attention_dim, weight_init=self.weight_init)


class AGDQNPolicy(RecurrentQPolicy):
    """
    AG-DQN (the paper's Fig. 3): K learned glimpses of g x g pixels instead of the whole image.

    :param n_glimpses: K, glimpses per step (Table 2: 4 to 96)
    :param glimpse_size: g, glimpse side in pixels (Table 2: 16 or 32)
    :param glimpse_kwargs: further arguments of :class:`GlimpseNetworkEncoder` (layer sizes, the ablation
        switches ``use_attention``, ``use_gating``, ``use_emission``, ``use_second_lstm``, ``use_location_stream``,
        and the remedies' settings ``gist_size``, ``gist_dim``, ``gist_to_gating``, ``retina_scales``)
    :param remedies: issue 16's remedies, names from :data:`~sb3_agdqn.nets.agdqn.encoder.REMEDIES`; ``None``,
        the default, is :data:`DEFAULT_REMEDIES` (``"saliency"`` and ``"centre"``, the study's winner over 3 seeds,
        docs/results/remedies; with ``use_emission=False``, ``"centre"`` alone); ``()`` is the paper's network
    :param paper: the paper's exact network (Fig. 3, no remedy); the same as ``remedies=()``
    :param emission_lr_multiplier: the Emission Network's learning rate is the schedule's times this (issue 16,
        remedy e; 1.0, the paper, keeps a single optimizer parameter group); it survives SB3's schedule updates
        (:meth:`sb3_agdqn.AGDQN._update_learning_rate`)
    :param kwargs: see :class:`RecurrentQPolicy`
    """

    requires_image = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_glimpses: int = 16,
        glimpse_size: int = 32,
        glimpse_kwargs: dict[str, Any] | None = None,
        remedies: Sequence[str] | None = None,
        emission_lr_multiplier: float = 1.0,
        paper: bool = False,
        **kwargs: Any,
    ) -> None:
        for name, value in (("n_glimpses", n_glimpses), ("glimpse_size", glimpse_size)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"`{name}` must be an integer >= 1, got {value!r}")
        self.n_glimpses = int(n_glimpses)
        self.glimpse_size = int(glimpse_size)
        self.glimpse_kwargs = dict(glimpse_kwargs or {})
        if "remedies" in self.glimpse_kwargs:
            raise ValueError(
                "pass `remedies` as a policy keyword (policy_kwargs=dict(remedies=[...])), not in glimpse_kwargs"
            )
        if not isinstance(emission_lr_multiplier, (int, float)) or not emission_lr_multiplier > 0:
            raise ValueError(f"`emission_lr_multiplier` must be a number > 0, got {emission_lr_multiplier!r}")
        if paper and emission_lr_multiplier != 1.0:
            raise ValueError("`paper=True` is the paper's network: it takes no `emission_lr_multiplier` (got "
                             f"{emission_lr_multiplier!r})")
        self.remedies = resolve_remedies(remedies, paper, self.glimpse_kwargs)
        self.emission_lr_multiplier = float(emission_lr_multiplier)
        if kwargs.get("lstm_hidden_size", 1) < 1:
            raise ValueError("`lstm_hidden_size` must be >= 1 for AGDQNPolicy (its attention reads LSTM1's state)")
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def make_encoder(self) -> RecurrentEncoder:
        return GlimpseNetworkEncoder(
            self.observation_space,  # type: ignore[arg-type]
            self.lstm_hidden_size,
            n_glimpses=self.n_glimpses,
            glimpse_size=self.glimpse_size,
            remedies=self.remedies,
            **self.glimpse_kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        if self.emission_lr_multiplier == 1.0:
            return  # the paper: one parameter group, as in checkpoints saved before issue 16
        emission = {id(p) for p in self.q_net.encoder.emission.parameters()}  # type: ignore[union-attr]
        rest = [p for p in self.q_net.parameters() if id(p) not in emission]
        lr = lr_schedule(1)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            [
                {"params": rest, "lr_multiplier": 1.0, "lr": lr},
                {
                    "params": list(self.q_net.encoder.emission.parameters()),  # type: ignore[union-attr]
                    "lr_multiplier": self.emission_lr_multiplier,
                    "lr": lr * self.emission_lr_multiplier,
                },
            ],
            lr=lr,
            **self.optimizer_kwargs,
        )

    @classmethod
    def load(cls, path: str | pathlib.Path | io.BufferedIOBase, device: th.device | str = "auto") -> "AGDQNPolicy":
        """
        :meth:`stable_baselines3.common.policies.BasePolicy.load`, keeping policies saved before
        :data:`DEFAULT_REMEDIES` existed (their constructor arguments lack ``remedies``) on the paper's network.
        """
        device = get_device(device)
        saved = th.load(path, map_location=device, weights_only=False)  # type: ignore[arg-type]  # SB3 types the path
        model = cls(**pin_remedies(saved["data"], saved_before_default=True))
        model.load_state_dict(saved["state_dict"])
        model.to(device)
        return model

    @property
    def coverage(self) -> float:
        """Fraction of the image's pixels the glimpses cover per step, K g^2 / (H W)."""
        return self.q_net.encoder.coverage  # type: ignore[return-value]

    def _encoder_kwargs(self) -> dict[str, Any]:
        return dict(
            n_glimpses=self.n_glimpses,
            glimpse_size=self.glimpse_size,
            glimpse_kwargs=self.glimpse_kwargs,
            remedies=self.remedies,
            emission_lr_multiplier=self.emission_lr_multiplier,
        )


POLICY_ALIASES: dict[str, type[RecurrentQPolicy]] = {
    "AGDQNPolicy": AGDQNPolicy,
    "DARQNPolicy": DARQNPolicy,
    "DRQNPolicy": DRQNPolicy,
    "MlpDRQNPolicy": MlpDRQNPolicy,
    "CnnPolicy": CnnPolicy,
    "MlpPolicy": MlpPolicy,
}

__all__: Sequence[str] = [*POLICY_ALIASES, "POLICY_ALIASES", "DEFAULT_REMEDIES"]
