"""``KGRLActorCriticPolicy``: the KGRL actor for unmodified SB3 ``PPO`` and ``A2C``.

It is SB3's ``ActorCriticPolicy`` with the action distribution replaced by the KGRL mixture: the
feature extractor, the actor/critic MLPs and the value head are SB3's own. The inner policy is the
usual action head; the query and inner-key heads read the actor's latent code (MiniGrid, A.1.3) or
the features through MLPs of their own (``key_query_arch``, as for Fetch in A.2.4).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from kgrl.knowledge.base import Knowledge, Regulation
from kgrl.nn.distributions import KGRLCategoricalDistribution, KGRLSquashedMixtureDistribution
from kgrl.policies.core import (
    HeadOptions,
    KGRLHead,
    KnowledgeSetMixin,
    action_size,
    actor_critic_latents,
    actor_latent,
    make_head,
)


class KGRLActorCriticPolicy(KnowledgeSetMixin, ActorCriticPolicy):
    """Actor-critic policy whose actor attends over external knowledge (paper section 4).

    :param knowledge: external knowledge: registered names, ``module:function`` specs or
        :class:`~kgrl.knowledge.Knowledge` objects. Saved models record the names only.
    :param regulations: regulations applied to the final mixture (names, ``module:function`` or
        :class:`~kgrl.knowledge.Regulation`): forbidden actions get probability 0 in training,
        evaluation and greedy acting alike. Discrete actions only. Saved models record the names only.
    :param kwargs: the head's options by keyword (:class:`~kgrl.policies.core.HeadOptions`: ``d_k``,
        ``similarity``, ``temperature``, ``beta``, ``key_query_arch``, ``inner_key``); everything else goes
        to SB3's ``ActorCriticPolicy``. For ``Box`` actions the inner policy's log-std is SB3's
        state-independent ``log_std`` (``log_std_init``), and actions are tanh-squashed (``squash_output``
        is set).
    """

    kgrl_options = ("knowledge", *HeadOptions.names(), "regulations")

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        lr_schedule: Schedule,
        *args: Any,
        knowledge: Sequence[str | Knowledge] = (),
        regulations: Sequence[str | Regulation] = (),
        **kwargs: Any,
    ):
        action_size(action_space)  # fail early on unsupported spaces
        if kwargs.get("use_sde"):
            raise ValueError("KGRLActorCriticPolicy does not support gSDE (use_sde=True)")
        # Read by _build, which ActorCriticPolicy.__init__ calls (lists copied: the caller's stay as they were).
        self._head_options = HeadOptions.take(kwargs)
        self._knowledge, self._regulations = list(knowledge), list(regulations)
        # SB3's ActorCriticPolicy accepts squash_output only with gSDE, so it is set after building
        # (a saved model records None here).
        kwargs.pop("squash_output", None)
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)
        if isinstance(action_space, gym.spaces.Box):
            # Actions come out of tanh in [-1, 1]; SB3 then rescales them to the bounds (predict and
            # PPO/A2C's rollouts read this flag), and stores the [-1, 1] action in its buffer.
            self._squash_output = True

    # -- building -----------------------------------------------------------------------------------
    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.kgrl: KGRLHead = make_head(
            self._knowledge,
            self.action_space,
            latent_dim=self.mlp_extractor.latent_dim_pi,
            features_dim=self.features_dim,
            observation_space=self.observation_space,
            regulations=self._regulations,
            options=self._head_options,
        )
        if self.discrete:
            self.action_dist = KGRLCategoricalDistribution(self.kgrl.n_actions)
        else:
            self.action_dist = KGRLSquashedMixtureDistribution(self.kgrl.action_dim)
        # SB3 built the optimizer before the KGRL head existed; build it again over every parameter.
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    @property
    def discrete(self) -> bool:
        return isinstance(self.action_space, gym.spaces.Discrete)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self._kgrl_constructor_parameters())
        return data

    # -- knowledge set (KnowledgeSetMixin) ----------------------------------------------------------
    def _kgrl_optimizer_owner(self) -> ActorCriticPolicy:
        return self  # one optimizer over actor, critic and the KGRL head

    def _attention_input(self, obs: PyTorchObs) -> th.Tensor:
        return self._pi_inputs(obs)[1]

    # -- forward passes ---------------------------------------------------------------------------------
    def _actor_inputs(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """``(latent_pi, key/query input, latent_vf)``."""
        pi_features, latent_pi, latent_vf = actor_critic_latents(self, obs)
        return latent_pi, (pi_features if self.kgrl.reads_features else latent_pi), latent_vf

    def _kgrl_distribution(self, obs: PyTorchObs, latent_pi: th.Tensor, kq: th.Tensor, knowledge_outputs: Any = None):
        inner = self.action_net(latent_pi)
        log_std = None if self.discrete else self.log_std
        return self.kgrl.distribution(
            obs, kq, inner, log_std, dist=self.action_dist, knowledge_outputs=knowledge_outputs
        )

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        latent_pi, kq, latent_vf = self._actor_inputs(obs)
        values = self.value_net(latent_vf)
        distribution = self._kgrl_distribution(obs, latent_pi, kq)
        actions = distribution.get_actions(deterministic=deterministic)
        if self.discrete:
            log_prob = distribution.log_prob(actions)
        else:  # score the pre-tanh sample itself, as SB3's squashed Gaussian does
            log_prob = distribution.log_prob(actions, distribution.gaussian_actions)
        actions = actions.reshape((-1, *self.action_space.shape))
        return actions, values, log_prob

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor, knowledge_outputs: Any = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """SB3's ``evaluate_actions``: values, log-probabilities and entropy of ``actions``.

        :param knowledge_outputs: the head's :meth:`~kgrl.policies.core.KGRLHead.knowledge_outputs` of ``obs``,
            computed earlier (KGRL-PPO's rollout buffer carries them in its samples, as sb3-contrib's
            ``MaskablePPO`` carries its action masks); None (SB3's own algorithms): the knowledge is called here.
        """
        latent_pi, kq, latent_vf = self._actor_inputs(obs)
        distribution = self._kgrl_distribution(obs, latent_pi, kq, knowledge_outputs)
        log_prob = distribution.log_prob(actions if not self.discrete else actions.flatten())
        values = self.value_net(latent_vf)
        return values, log_prob, distribution.entropy()

    def _pi_inputs(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        features, latent_pi = actor_latent(self, obs)
        return latent_pi, (features if self.kgrl.reads_features else latent_pi)

    def get_distribution(self, obs: PyTorchObs):  # type: ignore[override]
        latent_pi, kq = self._pi_inputs(obs)
        return self._kgrl_distribution(obs, latent_pi, kq)
