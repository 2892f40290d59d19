"""``KGRLSACPolicy``: the KGRL actor for unmodified SB3 ``SAC`` (with or without ``HerReplayBuffer``).

It is SB3's ``SACPolicy`` with the actor replaced by :class:`KGRLActor`: SB3's own latent MLP, mean
and log-std heads form the inner policy, and a :class:`~kgrl.policies.core.ContinuousKGRLHead` adds the
query, the inner key and the knowledge keys (paper section 5.2: "we add the learnable inner key,
knowledge keys, and query on top of the actor model of SAC"). The critics are SB3's, untouched.

The knowledge is evaluated inside the actor on the very observations SAC hands it, so a batch that
``HerReplayBuffer`` relabelled with a new ``desired_goal`` gets suggestions for that new goal.

In the mixture the inner policy learns only from the samples where it is the component chosen; while
the agent follows its knowledge that is almost none. :class:`kgrl.algos.InnerPolicySAC` (the
``inner_sac`` setting, on in the Fetch presets) is SAC that also trains it as a SAC actor of its own.
"""

from __future__ import annotations

import contextlib
from collections.abc import Collection, Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, Actor, SACPolicy
from torch import nn

from kgrl.errors import ConfigError, RegulationError
from kgrl.knowledge.base import Knowledge
from kgrl.nn.distributions import KGRLSquashedMixtureDistribution
from kgrl.policies.core import ContinuousKGRLHead, HeadOptions, KGRLHead, KnowledgeSetMixin

DEFAULT_KEY_QUERY_ARCH = (32,)  # A.2.4, Reach: one hidden layer of 32 units
# SAC-KGRL's head: the paper's Fetch settings (A.2.4: d_k 4, separate query / key MLPs). beta reads masks,
# which continuous knowledge has none of: SAC's policies do not take it.
SAC_HEAD_OPTIONS = HeadOptions(d_k=4, key_query_arch=DEFAULT_KEY_QUERY_ARCH)
SAC_KGRL_OPTIONS = ("knowledge", *(name for name in HeadOptions.names() if name != "beta"))
# Whose entropy SAC's temperature is tuned against and its soft value rewards (see KGRLActor):
# the whole mixture's (the paper's method), or the inner policy's alone.
ENTROPY_OF = ("mixture", "inner")
# Kinds of training episode in kgrl.algos.InnerPolicySAC's handover: SAC's own, or a greedy measurement
# episode of the inner policy alone or of the knowledge alone.
TRAIN, MEASURE_INNER, MEASURE_KNOWLEDGE = 0, 1, 2


def target_entropy_value(target_entropy: float | str, action_space: gym.spaces.Box) -> float:
    """A target entropy as a number: ``"auto"`` is ``-dim(A)``, as SB3's SAC resolves its own (``_setup_model``)."""
    return -float(np.prod(action_space.shape)) if target_entropy == "auto" else float(target_entropy)


def check_entropy_of(entropy_of: str) -> str:
    """``entropy_of`` itself, or a :class:`~kgrl.errors.ConfigError` naming the choices."""
    if entropy_of not in ENTROPY_OF:
        raise ConfigError(f"entropy_of must be one of {', '.join(ENTROPY_OF)}, got {entropy_of!r}")
    return entropy_of


class KGRLActor(Actor):
    """SB3's SAC actor whose Gaussian is replaced by the KGRL mixture (eq. 4).

    :param observation_space: observation space (a Box, or a Dict such as Fetch's goal dict).
    :param action_space: 1-D Box action space.
    :param net_arch: hidden sizes of the inner actor's MLP.
    :param features_extractor: network turning observations into features.
    :param features_dim: size of the features.
    :param knowledge: external knowledge (names, ``module:function`` or :class:`Knowledge`).
    :param head_options: the head's options (:class:`~kgrl.policies.core.HeadOptions`; ``beta`` unused).
    :param attention_entropy: with ``entropy_of="mixture"``, whether SAC's entropy term trains the attention
        too (True: the paper's method, the mixture's log-density differentiated through everything); False
        leaves the attention to Q alone (:meth:`KGRLSquashedMixtureDistribution.log_prob_of_sample`).
    :param entropy_of: whose entropy SAC's losses count (:meth:`action_log_prob`). ``"mixture"`` (the
        paper's method): the mixture's, its log-density at the action taken. ``"inner"``: the inner
        policy's, in proportion to its attention weight ``w_in(s)``, with each knowledge counted at the
        target entropy ``H_0`` (:meth:`KGRLSquashedMixtureDistribution.inner_entropy_log_prob`). SAC then
        solves

            max E_pi[ sum_t gamma^t (r_t + alpha * h(s_t)) ],   h(s) = w_in(s) H(pi_in(.|s)) + (1 - w_in(s)) H_0,

        with its temperature tuned for ``E[w_in(s) (H(pi_in(.|s)) - H_0)] >= 0``. A knowledge's spread is
        fixed by the knowledge: with ``"mixture"``, while the agent follows a narrow knowledge the mixture's
        entropy stays below the target whatever the actor does, and SAC's temperature grows without bound.
        With ``"inner"`` the constrained entropy is one the actor controls (through the inner log-std), and
        where the inner policy has no weight the temperature is left where it is. The attention is trained
        by Q alone.
    :param target_entropy: with ``entropy_of="inner"``, SAC's target entropy ``H_0``; ``"auto"`` is
        ``-dim(A)``, SAC's own ``"auto"``. Give the same value as SAC's ``target_entropy``.
    :param activation_fn: activation of the inner actor's MLP.
    :param use_sde: must be False: gSDE has no place in a mixture of knowledge Gaussians.
    :param log_std_init: unused without gSDE (kept for SB3's signature).
    :param full_std: unused without gSDE.
    :param use_expln: unused without gSDE.
    :param clip_mean: unused without gSDE.
    :param normalize_images: whether SB3 divides image observations by 255.
    """

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        knowledge: Sequence[str | Knowledge] = (),
        head_options: HeadOptions = SAC_HEAD_OPTIONS,
        attention_entropy: bool = True,
        entropy_of: str = "mixture",
        target_entropy: float | str = "auto",
        activation_fn: type[nn.Module] = nn.ReLU,
        use_sde: bool = False,
        log_std_init: float = -3,
        full_std: bool = True,
        use_expln: bool = False,
        clip_mean: float = 2.0,
        normalize_images: bool = True,
    ):
        if use_sde:
            raise ValueError("KGRLSACPolicy does not support gSDE (use_sde=True)")
        check_entropy_of(entropy_of)
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn=activation_fn,
            use_sde=False,
            log_std_init=log_std_init,
            full_std=full_std,
            use_expln=use_expln,
            clip_mean=clip_mean,
            normalize_images=normalize_images,
        )
        latent_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        self.kgrl = ContinuousKGRLHead(
            knowledge,
            action_space,
            latent_dim=latent_dim,
            features_dim=features_dim,
            observation_space=observation_space,
            options=head_options,
        )
        self.action_dist = KGRLSquashedMixtureDistribution(self.kgrl.action_dim)  # type: ignore[assignment]
        self.attention_entropy = attention_entropy
        self.entropy_of = entropy_of
        self.target_entropy = target_entropy
        self._target = target_entropy_value(target_entropy, action_space)
        # Which components may act when the actor acts, beyond the head's mask (leave_out_when_acting,
        # acting_rows): kgrl.algos.InnerPolicySAC's handover sets them, the policy itself never does.
        self._acting_left_out: frozenset[str] = frozenset()
        self._acting_rows: tuple[th.Tensor, th.Tensor] | None = None

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            knowledge=self.kgrl.names,
            head_options=self.kgrl.options,
            attention_entropy=self.attention_entropy,
            entropy_of=self.entropy_of,
            target_entropy=self.target_entropy,
        )
        return data

    def _inputs(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """``(inner pre-tanh mean, inner log-std, key/query input, features)``."""
        features = self.extract_features(obs, self.features_extractor)
        latent_pi = self.latent_pi(features)
        mean = self.mu(latent_pi)
        # Same cap as SB3's SAC actor: keeps exp(log_std) finite early in training.
        log_std = th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        kq = features if self.kgrl.reads_features else latent_pi
        return mean, log_std, kq, features

    def inner_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """The inner policy alone: its pre-tanh mean and log-std, each ``(B, D)``."""
        mean, log_std, _, _ = self._inputs(obs)
        return mean, log_std

    def get_distribution(self, obs: PyTorchObs) -> KGRLSquashedMixtureDistribution:
        """The mixture for a batch; the knowledge reads ``obs`` itself (HER-relabelled goals included)."""
        mean, log_std, kq, _ = self._inputs(obs)
        dist = self.kgrl.distribution(obs, kq_input=kq, inner=mean, inner_log_std=log_std, dist=self.action_dist)
        assert isinstance(dist, KGRLSquashedMixtureDistribution)
        return dist

    # -- which components act (the mixture's density, for SAC's losses, is not restricted) ---------------
    def leave_out_when_acting(self, names: Collection[str]) -> None:
        """Components (``"inner"`` or knowledge names) that may not act when the actor acts (:meth:`forward`,
        and so ``predict``), until changed: the others' weights are renormalised. SAC's losses still read the
        whole mixture (:meth:`action_log_prob`). The handover of :class:`kgrl.algos.InnerPolicySAC` leaves
        the inner policy out while it is closed.

        :param names: the components left out; empty: every component the head's mask allows may act.
        """
        self._acting_left_out = frozenset(names)

    @property
    def acting_left_out(self) -> frozenset[str]:
        """The components :meth:`leave_out_when_acting` left out."""
        return self._acting_left_out

    @contextlib.contextmanager
    def acting_rows(self, may_act: np.ndarray | th.Tensor, greedy: np.ndarray | th.Tensor) -> Iterator[None]:
        """Within the block, a batch of ``len(may_act)`` states acts row by row: row ``i`` with the components
        ``may_act[i]`` allows (instead of :meth:`leave_out_when_acting`'s), greedily where ``greedy[i]``.

        SAC's ``_sample_action`` reaches :meth:`forward` through ``predict``, which takes no such argument;
        :class:`kgrl.algos.InnerPolicySAC` wraps it in this block for its measurement episodes (one row per env).

        :param may_act: boolean ``(B, 1 + n)``, inner first.
        :param greedy: boolean ``(B,)``: the rows that act at their mode even when sampling.
        """
        device = next(self.parameters()).device
        previous = self._acting_rows
        self._acting_rows = (th.as_tensor(may_act, device=device), th.as_tensor(greedy, device=device))
        try:
            yield
        finally:
            self._acting_rows = previous

    def acting_mask(self, batch: int) -> tuple[th.Tensor | None, th.Tensor | None]:
        """``(may_act, greedy)`` for a batch of ``batch`` states: the components that may act when the actor
        acts (the head's mask with :meth:`leave_out_when_acting`'s or :meth:`acting_rows`' restriction), and
        the rows that act greedily; ``(None, None)`` where nothing restricts the acting."""
        rows = self._acting_rows
        if rows is not None and len(rows[0]) == batch:
            return self.kgrl.may_act(rows=rows[0]), rows[1]
        if self._acting_left_out:
            return self.kgrl.may_act(left_out=self._acting_left_out), None
        return None, None

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Actions in [-1, 1] (SB3 rescales them to the action space), chosen among the components that may
        act (:meth:`acting_mask`) by their attention weights renormalised."""
        dist = self.get_distribution(obs)
        may_act, greedy = self.acting_mask(dist.log_weights.shape[0])
        if may_act is not None:
            dist.restrict(may_act)
        actions = dist.get_actions(deterministic=deterministic)
        if greedy is not None and not deterministic and greedy.any():
            actions = th.where(greedy.unsqueeze(1), dist.mode(), actions)
        return actions

    def action_log_prob(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """Reparameterised actions of the mixture, ``(B, D)``, and the log-density SAC's losses read, ``(B,)``:
        the mixture's at those actions (``entropy_of="mixture"``), or the inner policy's at its own draw,
        weighted by its attention weight, with the knowledge counted at the target entropy (``"inner"``).

        SB3's ``SAC.train`` uses it three ways, unchanged: ``alpha * log_prob - Q(s, a)`` for the actor,
        ``Q(s', a') - alpha * log_prob'`` in the critic's target, and ``-(log_alpha * (log_prob + target))``
        for the temperature.
        """
        dist = self.get_distribution(obs)
        actions = dist.sample()
        if self.entropy_of == "inner":
            return actions, dist.inner_entropy_log_prob(self._target)
        return actions, dist.log_prob_of_sample(attention_grad=self.attention_entropy)

    def attention_input(self, obs: PyTorchObs) -> th.Tensor:
        """What the query and inner-key heads read for a batch: the features, or the last hidden layer."""
        return self._inputs(obs)[2]


class KGRLSACPolicy(KnowledgeSetMixin, SACPolicy):
    """SAC policy whose actor attends over external knowledge (paper sections 4.2 and 5.2).

    :param observation_space: observation space; a Dict (Fetch's goal dict, as ``HerReplayBuffer``
        needs) gets SB3's ``CombinedExtractor`` unless ``features_extractor_class`` says otherwise.
    :param action_space: 1-D Box action space.
    :param lr_schedule: learning-rate schedule.
    :param knowledge: external knowledge: registered names, ``module:function`` specs or
        :class:`~kgrl.knowledge.Knowledge` objects. Saved models record the names only.
    :param d_k: and the head's other options by keyword (:class:`~kgrl.policies.core.HeadOptions` but
        ``beta``), with SAC's defaults (``SAC_HEAD_OPTIONS``): ``d_k`` 4 (Fetch), and ``key_query_arch``
        ``[32]``, the hidden sizes of the query and inner-key MLPs, which read the features and share no
        layer with the inner actor (A.2.4: ``[32]`` for Reach, ``[64, 64]`` for PickAndPlace); None puts
        linear heads on the inner actor's last hidden layer.
    :param attention_entropy: True (the paper's method): SAC's entropy term trains the attention with the
        rest; False: the attention is trained by Q alone (see :class:`KGRLActor`).
    :param entropy_of: ``"mixture"`` (the paper's method) or ``"inner"``: whose entropy SAC's temperature
        keeps at its target and its soft value rewards (see :class:`KGRLActor`). kgrl's SAC presets use
        ``"inner"``.
    :param target_entropy: with ``entropy_of="inner"``, SAC's target entropy (``"auto"``: ``-dim(A)``, as
        SAC's); give the same value as SAC's ``target_entropy``.
    :param features_extractor_class: SB3 features extractor (None: by observation space).
    :param kwargs: everything else goes to SB3's ``SACPolicy`` (``net_arch``, ``activation_fn``,
        ``n_critics``, ``share_features_extractor``, optimizer settings, ...).
    """

    actor: KGRLActor
    kgrl_options = SAC_KGRL_OPTIONS

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.spaces.Box,
        lr_schedule: Schedule,
        *args: Any,
        knowledge: Sequence[str | Knowledge] = (),
        attention_entropy: bool = True,
        entropy_of: str = "mixture",
        target_entropy: float | str = "auto",
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        **kwargs: Any,
    ):
        if kwargs.get("use_sde"):
            raise ValueError("KGRLSACPolicy does not support gSDE (use_sde=True)")
        if kwargs.pop("regulations", None):
            raise RegulationError(
                "regulations forbid discrete actions, but SAC acts in a continuous (Box) action space; regulations "
                "apply to PPO and A2C on Discrete action spaces only"
            )
        if features_extractor_class is None:
            dict_obs = isinstance(observation_space, gym.spaces.Dict)
            features_extractor_class = CombinedExtractor if dict_obs else FlattenExtractor
        # Read by make_actor, which SACPolicy.__init__ calls through _build.
        self._knowledge = list(knowledge)
        self._head_options = HeadOptions.take(kwargs, SAC_HEAD_OPTIONS, SAC_KGRL_OPTIONS[1:])
        self.attention_entropy = attention_entropy
        self.entropy_of = check_entropy_of(entropy_of)
        self.target_entropy = target_entropy
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            *args,
            features_extractor_class=features_extractor_class,
            **kwargs,
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> KGRLActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return KGRLActor(
            **actor_kwargs,
            knowledge=self._knowledge,
            head_options=self._head_options,
            attention_entropy=self.attention_entropy,
            entropy_of=self.entropy_of,
            target_entropy=self.target_entropy,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            self._kgrl_constructor_parameters(),
            attention_entropy=self.attention_entropy,
            entropy_of=self.entropy_of,
            target_entropy=self.target_entropy,
        )
        data["share_features_extractor"] = self.share_features_extractor  # SB3 leaves it out
        return data

    # -- knowledge set (KnowledgeSetMixin) ----------------------------------------------------------
    @property
    def kgrl(self) -> KGRLHead:  # type: ignore[override]
        """The actor's KGRL head (query, keys, knowledge), as :class:`KGRLActorCriticPolicy` exposes it."""
        return self.actor.kgrl

    def _kgrl_optimizer_owner(self) -> KGRLActor:
        return self.actor  # the critics read observations and actions only: their optimizer stays

    def _attention_input(self, obs: PyTorchObs) -> th.Tensor:
        return self.actor.attention_input(obs)

    def _acting_mask(self, batch: int) -> th.Tensor | None:
        return self.actor.acting_mask(batch)[0]
