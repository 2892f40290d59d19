"""The part of the KGRL actor that every policy shares: query, inner key, knowledge keys, knowledge.

:class:`KGRLHead` turns a batch of observations plus the actor's latent code into the mixture
distribution of :mod:`kgrl.nn.distributions`. Policies for SB3's algorithms own one and call it
wherever SB3 would build its action distribution. :class:`KnowledgeSetMixin` is the knowledge-set
API every such policy offers (``knowledge_names``, ``set_knowledge``, ``knowledge_weights`` and the
options saved with the model), written once, as sb3-contrib keeps the parts its maskable policies
share in ``common/maskable/``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn
from torch.nn import functional as F

from kgrl.knowledge.base import Knowledge, Obs, evaluate_knowledge, evaluate_stacked
from kgrl.knowledge.resolve import resolve
from kgrl.nn.attention import KnowledgeKeys
from kgrl.nn.distributions import (
    KGRLCategoricalDistribution,
    KGRLSquashedMixtureDistribution,
    knowledge_pre_tanh_mean,
)

BETAS = ("one", "norm")


def rebuild_optimizer(old: th.optim.Optimizer, params: list[nn.Parameter], optimizer_class: type, kwargs: dict):
    """A new optimizer over ``params`` (after the knowledge set changed) at the old learning rate;
    parameters that survive keep their state (Adam's moments), new ones start fresh."""
    new = optimizer_class(params, lr=old.param_groups[0]["lr"], **kwargs)
    for p in params:
        if p in old.state:
            new.state[p] = old.state[p]
    return new


def action_size(space: gym.Space) -> tuple[int | None, int | None]:
    """``(n_actions, action_dim)`` of a Discrete or 1-D Box space; raise for others."""
    if isinstance(space, gym.spaces.Discrete):
        return int(space.n), None
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return None, int(space.shape[0])
    raise TypeError(f"KGRL policies support Discrete and 1-D Box action spaces, got {space}")


def actor_critic_latents(policy: ActorCriticPolicy, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """``(actor's features, latent_pi, latent_vf)`` of an SB3 actor-critic for a batch, in one pass
    (what its ``forward`` computes before the action and value heads)."""
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
        return features, latent_pi, latent_vf
    pi_features, vf_features = features
    extractor = policy.mlp_extractor
    return pi_features, extractor.forward_actor(pi_features), extractor.forward_critic(vf_features)


def actor_latent(policy: ActorCriticPolicy, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
    """``(actor's features, latent_pi)``: the actor's path alone (what ``get_distribution`` reads)."""
    features = BasePolicy.extract_features(policy, obs, policy.pi_features_extractor)
    return features, policy.mlp_extractor.forward_actor(features)


def policy_obs(policy: BasePolicy, obs: np.ndarray | dict | PyTorchObs) -> PyTorchObs:
    """Observations as the policy's forward pass takes them: numpy (as a vec env returns them) is turned
    into tensors; tensors (or a dict of tensors) are used as they are."""
    is_tensor = isinstance(obs, th.Tensor) or (
        isinstance(obs, dict) and all(isinstance(v, th.Tensor) for v in obs.values())
    )
    return obs if is_tensor else policy.obs_to_tensor(obs)[0]  # type: ignore[arg-type, return-value]


class KGRLHead(nn.Module):
    """Query, inner key and knowledge keys, and the knowledge themselves.

    :param knowledge: the external knowledge (names, ``module:function`` or :class:`Knowledge`).
    :param action_space: the policy's action space (Discrete or 1-D Box).
    :param latent_dim: size of the actor's latent code; the query and inner-key heads read it when
        ``key_query_arch`` is None (MiniGrid, A.1.3: they share the actor's hidden layer).
    :param features_dim: size of the features; read by separate query / key MLPs when
        ``key_query_arch`` is a list of hidden sizes (Fetch, A.2.4).
    :param d_k: key dimension.
    :param similarity: ``"dot"`` (paper) or ``"cosine"``.
    :param temperature: softmax temperature of the attention.
    :param beta: for mask knowledge, ``pi_g = softmax(beta * mask)`` with ``beta = 1`` (``"one"``,
        paper) or ``beta = |u| |k_g|`` (``"norm"``, the later KIAN version).
    :param key_query_arch: hidden sizes of separate query and inner-key MLPs (ReLU), or None.
    :param observation_space: the policy's; knowledge made for another (an exported agent) is refused.
    """

    def __init__(
        self,
        knowledge: Sequence[str | Knowledge],
        action_space: gym.Space,
        *,
        latent_dim: int,
        features_dim: int,
        d_k: int,
        similarity: str = "dot",
        temperature: float = 1.0,
        beta: str = "one",
        key_query_arch: Sequence[int] | None = None,
        observation_space: gym.Space | None = None,
    ):
        super().__init__()
        self.observation_space = observation_space
        if beta not in BETAS:
            raise ValueError(f"beta must be one of {BETAS}, got {beta!r}")
        self.action_space = action_space
        self.n_actions, self.action_dim = action_size(action_space)
        self.discrete = self.n_actions is not None
        self.beta = beta
        self.key_query_arch = None if key_query_arch is None else list(key_query_arch)
        self.reads_features = key_query_arch is not None
        in_dim = features_dim if self.reads_features else latent_dim
        arch = list(key_query_arch or [])
        self.query_net = nn.Sequential(*create_mlp(in_dim, d_k, arch, nn.ReLU))
        self.inner_key_net = nn.Sequential(*create_mlp(in_dim, d_k, arch, nn.ReLU))
        self.knowledge: list[Knowledge] = []
        self.use_inner = True
        self.keys = KnowledgeKeys([], d_k, similarity, temperature)
        self.set_knowledge(knowledge, warn_new=False)
        if not self.discrete:
            low = th.as_tensor(np.asarray(action_space.low), dtype=th.float32)
            high = th.as_tensor(np.asarray(action_space.high), dtype=th.float32)
            self.register_buffer("_low", low, persistent=False)
            self.register_buffer("_span", high - low, persistent=False)

    @property
    def names(self) -> list[str]:
        return [k.name for k in self.knowledge]

    def config(self, options: Sequence[str] | None = None) -> dict[str, Any]:
        """The head's constructor options, knowledge by name: what a saved policy records.

        :param options: only these (a policy's constructor takes a subset: SAC's has no ``beta``).
        """
        config = dict(
            knowledge=self.names,
            d_k=self.keys.d_k,
            similarity=self.keys.similarity,
            temperature=self.keys.temperature,
            beta=self.beta,
            key_query_arch=None if self.key_query_arch is None else list(self.key_query_arch),
        )
        return config if options is None else {name: config[name] for name in options}

    def set_knowledge(self, knowledge: Sequence[str | Knowledge], warn_new: bool = True) -> tuple[list, list]:
        """Replace the knowledge set. Remaining names keep their keys; new names get fresh keys.

        :return: ``(added, removed)`` names.
        """
        self.cache_outputs(None)  # outputs of another set
        ks = resolve(knowledge)
        if not ks and not self.use_inner:
            raise ValueError("without the inner policy the knowledge set cannot be empty: nothing would act")
        for k in ks:
            if k.name == "inner":
                raise ValueError("'inner' names the inner policy; give the knowledge another name")
            k.check_action_space(self.n_actions, self.action_dim)
            k.check_observation_space(self.observation_space)
        old, new = set(self.names), {k.name for k in ks}
        added = [k.name for k in ks if k.name not in old]
        removed = [n for n in self.names if n not in new]
        for name in removed:
            self.keys.remove(name)
        # Keys that came with the knowledge (an exported agent's) start the new keys of those names.
        carried = {n: key for k in ks for n, key in (k.carried_keys or {}).items() if key.shape == (self.keys.d_k,)}
        for name in added:
            self.keys.add(name)
            if name in carried:
                with th.no_grad():
                    self.keys.keys[self.keys._param_names[name]].copy_(carried[name])
        fresh = [n for n in added if n not in carried]
        if fresh and warn_new:
            warnings.warn(
                f"knowledge {', '.join(fresh)} had no learned key; "
                f"{'they start with fresh random keys' if len(fresh) > 1 else 'it starts with a fresh random key'}",
                stacklevel=3,
            )
        self.knowledge = ks
        return added, removed

    # ----------------------------------------------------------------------------------------------
    def attention(self, kq_input: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``(scores (B, 1+n), query (B, d_k))``: unnormalised attention, inner first (eq. 1)."""
        scores, query, _ = self._attend(kq_input)
        return scores, query

    def _attend(self, kq_input: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`attention` plus the knowledge keys it stacked, ``(n, d_k)``."""
        query = self.query_net(kq_input)
        keys = self.keys.matrix(self.names)
        scores = self.keys.scores(query, self.inner_key_net(kq_input), self.names, keys)
        if not self.use_inner:  # weight 0 on the inner policy: the softmax renormalises over the knowledge
            scores = th.cat([th.full_like(scores[:, :1], -th.inf), scores[:, 1:]], dim=1)
        return scores, query, keys

    def set_inner(self, use: bool) -> None:
        """Act with the inner policy (the default) or without it (paper Table 2, "KG1+KG2"): its weight is
        then 0 and the others are renormalised over the knowledge. Not saved with the model."""
        if not use and not self.knowledge:
            raise ValueError("without the inner policy and with no knowledge there is nothing to act with")
        self.use_inner = use

    def _discrete_probs(self, obs: Obs, query: th.Tensor, keys: th.Tensor | None = None) -> th.Tensor:
        """``(B, n, A)`` probabilities of each knowledge, each knowledge called once for the batch.

        :param keys: the knowledge keys stacked (``beta="norm"`` reads their norms), if already at hand.
        """
        batch = query.shape[0]
        if not self.knowledge:
            return query.new_zeros(batch, 0, self.n_actions)
        beta = None
        if self.beta == "norm":
            keys = self.keys.matrix(self.names) if keys is None else keys
            beta = query.norm(dim=-1, keepdim=True) * keys.norm(dim=-1)  # (B, n)
        stacked = self._outputs(obs, query.dtype)
        if all(k.kind == "probs" for k in self.knowledge):
            return stacked
        # Masks become softmax(beta * mask); probability outputs pass through as they are.
        soft = F.softmax(stacked if beta is None else beta.unsqueeze(-1) * stacked, dim=-1)
        if all(k.kind == "mask" for k in self.knowledge):
            return soft
        is_mask = th.tensor([k.kind == "mask" for k in self.knowledge], device=stacked.device)
        return th.where(is_mask[None, :, None], soft, stacked)

    def _gaussians(self, obs: Obs, like: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Knowledge components in pre-tanh space: means and log-stds ``(B, n, D)``."""
        batch = like.shape[0]
        if not self.knowledge:
            empty = like.new_zeros(batch, 0, self.action_dim)
            return empty, empty
        return self._outputs(obs, like.dtype)

    def knowledge_outputs(self, obs: Obs, dtype: th.dtype = th.float32) -> Any:
        """What the knowledge says for a batch, before any learned parameter is read: discrete, the outputs
        stacked ``(B, n, A)`` (masks as given, probabilities as given; each knowledge, or group of rules,
        called once); continuous, the components' pre-tanh means and log-stds, each ``(B, n, D)``."""
        if self.discrete:
            return evaluate_stacked(self.knowledge, obs, self.n_actions, dtype)
        means, log_stds = [], []
        for mean, log_std in evaluate_knowledge(self.knowledge, obs, self.action_dim):
            scaled = 2.0 * (mean.to(dtype) - self._low) / self._span - 1.0
            means.append(knowledge_pre_tanh_mean(scaled))
            log_stds.append(log_std.to(dtype).expand_as(mean))
        return th.stack(means, dim=1), th.stack(log_stds, dim=1)

    def cache_outputs(self, obs: Obs | None, outputs: Any = None) -> None:
        """Use ``outputs`` (:meth:`knowledge_outputs` of ``obs``, computed earlier) instead of calling the
        knowledge again, for this very ``obs`` object only (checked by identity, so no other batch can
        read them); ``None`` forgets them. A rollout buffer that computed them once per collected state
        hands them over this way (:class:`kgrl.algos.KGRLPPO`)."""
        self._cached = None if obs is None else (obs, outputs)

    def _outputs(self, obs: Obs, dtype: th.dtype) -> Any:
        cached = getattr(self, "_cached", None)
        if cached is not None and cached[0] is obs:
            return cached[1]
        return self.knowledge_outputs(obs, dtype)

    def distribution(
        self,
        obs: Obs,
        kq_input: th.Tensor,
        inner: th.Tensor,
        inner_log_std: th.Tensor | None = None,
        dist: KGRLCategoricalDistribution | KGRLSquashedMixtureDistribution | None = None,
    ) -> KGRLCategoricalDistribution | KGRLSquashedMixtureDistribution:
        """Build the mixture for one batch.

        :param inner: the inner policy's logits (discrete) or pre-tanh mean (continuous), ``(B, A|D)``.
        :param inner_log_std: continuous only: the inner policy's log-std, broadcastable to ``(B, D)``.
        """
        scores, query, keys = self._attend(kq_input)
        if self.discrete:
            w = F.softmax(scores, dim=-1)
            d = dist if isinstance(dist, KGRLCategoricalDistribution) else KGRLCategoricalDistribution(self.n_actions)
            return d.proba_distribution(inner, w, self._discrete_probs(obs, query, keys))
        assert inner_log_std is not None
        log_w = F.log_softmax(scores, dim=-1)
        k_means, k_log_stds = self._gaussians(obs, inner)
        means = th.cat([inner.unsqueeze(1), k_means], dim=1)
        log_stds = th.cat([inner_log_std.expand_as(inner).unsqueeze(1), k_log_stds], dim=1)
        d = (
            dist
            if isinstance(dist, KGRLSquashedMixtureDistribution)
            else KGRLSquashedMixtureDistribution(self.action_dim)
        )
        return d.proba_distribution(log_w, means, log_stds)

    def weights(self, kq_input: th.Tensor) -> dict[str, th.Tensor]:
        """Attention weights by name (``"inner"`` first), each ``(B,)``."""
        w = F.softmax(self.attention(kq_input)[0], dim=-1)
        return {name: w[:, j] for j, name in enumerate(["inner", *self.names])}


def kgrl_kwargs(knowledge: Sequence[str | Knowledge], **options: Any) -> dict[str, Any]:
    """A policy's KGRL options as :class:`KGRLHead` takes them (lists copied, so that the caller's stay
    as they were)."""
    arch = options.get("key_query_arch")
    return {"knowledge": list(knowledge), **options, "key_query_arch": None if arch is None else list(arch)}


class KnowledgeSetMixin:
    """The knowledge-set API of a KGRL policy, for SB3 policies whose actor holds a :class:`KGRLHead`.

    A policy mixing it in provides ``kgrl`` (its head), ``_attention_input(obs)`` (what the query and
    inner-key heads read for a batch of tensor observations) and ``_kgrl_optimizer_owner()`` (the module
    whose ``optimizer`` covers the head: the policy for PPO/A2C, the actor for SAC), and lists in
    ``kgrl_options`` which of the head's options its constructor takes.
    """

    kgrl: KGRLHead
    kgrl_options: ClassVar[tuple[str, ...]] = ("knowledge", "d_k", "similarity", "temperature", "key_query_arch")

    def _attention_input(self, obs: PyTorchObs) -> th.Tensor:
        raise NotImplementedError

    def _kgrl_optimizer_owner(self) -> nn.Module:
        raise NotImplementedError

    def _kgrl_constructor_parameters(self) -> dict[str, Any]:
        """The options to save with the model (knowledge by name: re-bound by name on load)."""
        return self.kgrl.config(self.kgrl_options)

    @property
    def knowledge_names(self) -> list[str]:
        return self.kgrl.names

    def set_inner(self, use: bool) -> None:
        """Act with or without the inner policy (see :meth:`KGRLHead.set_inner`)."""
        self.kgrl.set_inner(use)

    def set_knowledge(self, knowledge: Sequence[str | Knowledge]) -> tuple[list[str], list[str]]:
        """Add or remove knowledge in place (training or evaluation).

        Names already present keep their learned keys, new names get fresh keys (with a warning),
        removed names are dropped. The optimizer over the head is rebuilt; surviving parameters keep
        their Adam state. (For SAC the critics are not touched: they read observations and actions only.)

        :param knowledge: the new knowledge set.
        :return: ``(added, removed)`` names.
        """
        owner = self._kgrl_optimizer_owner()
        added, removed = self.kgrl.set_knowledge(knowledge)
        owner.optimizer = rebuild_optimizer(
            owner.optimizer,
            list(owner.parameters()),
            self.optimizer_class,  # type: ignore[attr-defined]
            self.optimizer_kwargs,  # type: ignore[attr-defined]
        )
        return added, removed

    def knowledge_weights(self, obs: np.ndarray | dict | th.Tensor) -> dict[str, np.ndarray]:
        """Attention weight of the inner policy (``"inner"``) and of each knowledge, by name.

        :param obs: a batch of observations: numpy (as the vec env returns them) or tensors (a tensor, or
            a dict of tensors, as the policy receives them).
        :return: ``{name: weights of shape (B,)}``.
        """
        obs = policy_obs(self, obs)  # type: ignore[arg-type]
        with th.no_grad():
            return {n: w.cpu().numpy() for n, w in self.kgrl.weights(self._attention_input(obs)).items()}
