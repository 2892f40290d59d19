"""The part of the KGRL actor that every policy shares: query, inner key, knowledge keys, knowledge.

A head (:func:`make_head`: :class:`DiscreteKGRLHead` or :class:`ContinuousKGRLHead`, which share
:class:`KGRLHead` and take their options as one :class:`HeadOptions`) turns a batch of observations plus
the actor's latent code into the mixture distribution of :mod:`kgrl.nn.distributions`. Policies for SB3's
algorithms own one and call it wherever SB3 would build its action distribution.
:class:`KnowledgeSetMixin` is the knowledge-set API every such policy offers (``knowledge_names``,
``set_knowledge``, ``knowledge_weights`` and the options saved with the model), written once, as
sb3-contrib keeps the parts its maskable policies share in ``common/maskable/``.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Collection, Sequence
from typing import Any, ClassVar, Protocol, Union, runtime_checkable

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn
from torch.nn import functional as F

from kgrl.knowledge.base import Knowledge, Obs, Regulation, evaluate_gaussian, evaluate_stacked
from kgrl.knowledge.regulations import allowed_actions
from kgrl.knowledge.resolve import resolve, resolve_regulations
from kgrl.nn.attention import KnowledgeKeys, mask_scores, restrict_log_weights
from kgrl.nn.distributions import (
    KGRLCategoricalDistribution,
    KGRLSquashedMixtureDistribution,
    knowledge_pre_tanh_mean,
)

BETAS = ("one", "norm")
INNER_KEYS = ("state", "constant")


@dataclasses.dataclass(frozen=True)
class HeadOptions:
    """The KGRL head's options, one set for every policy: a policy takes them by keyword beside SB3's
    (:meth:`take`), hands them to its head and saves them with the model (:meth:`saved`).

    :param d_k: key dimension (paper: 8 for MiniGrid, 4 for Fetch).
    :param similarity: ``"dot"`` (paper, eq. 1) or ``"cosine"``.
    :param temperature: softmax temperature of the attention.
    :param beta: for mask knowledge, ``pi_g = softmax(beta * mask)`` with ``beta = 1`` (``"one"``,
        paper) or ``beta = |u| |k_g|`` (``"norm"``, the later KIAN version); read by the discrete head.
    :param key_query_arch: hidden sizes of separate query and inner-key MLPs (ReLU) reading the features
        (Fetch, A.2.4), or None: single linear heads on the actor's latent code (MiniGrid, A.1.3).
    :param inner_key: ``"state"`` (the paper's text, section 4.1: the inner key is a function of the state,
        as the query) or ``"constant"`` (one learned vector, as the authors' SAC-KGRL code).
    """

    d_k: int = 8
    similarity: str = "dot"
    temperature: float = 1.0
    beta: str = "one"
    key_query_arch: tuple[int, ...] | None = None
    inner_key: str = "state"

    def __post_init__(self) -> None:
        if self.beta not in BETAS:
            raise ValueError(f"beta must be one of {BETAS}, got {self.beta!r}")
        if self.inner_key not in INNER_KEYS:
            raise ValueError(f"inner_key must be one of {INNER_KEYS}, got {self.inner_key!r}")
        if self.key_query_arch is not None:  # a config's list: kept as a tuple, so the options stay frozen
            object.__setattr__(self, "key_query_arch", tuple(self.key_query_arch))

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def take(
        cls, kwargs: dict[str, Any], defaults: HeadOptions | None = None, names: Sequence[str] = ()
    ) -> HeadOptions:
        """The options found in a policy's keyword arguments, removed from ``kwargs`` (the rest is SB3's).

        :param defaults: the policy's defaults for those not given (None: this class's).
        :param names: the options the policy takes (default: all).
        """
        given = {n: kwargs.pop(n) for n in (names or cls.names()) if n in kwargs}
        return dataclasses.replace(defaults or cls(), **given)

    def saved(self, names: Sequence[str] = ()) -> dict[str, Any]:
        """The options by name, as a saved model records them (``key_query_arch`` a list)."""
        out = {n: getattr(self, n) for n in (names or self.names())}
        if out.get("key_query_arch") is not None:
            out["key_query_arch"] = list(out["key_query_arch"])
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class GaussianComponents:
    """The continuous head's knowledge components on a batch, in pre-tanh space
    (:meth:`ContinuousKGRLHead.knowledge_outputs`).

    :param means: ``(B, n, D)``.
    :param log_stds: ``(B, n, D)``.
    :param speaks: ``(B, n)`` bool, where each knowledge has an opinion; None where no knowledge may abstain.
    """

    means: th.Tensor
    log_stds: th.Tensor
    speaks: th.Tensor | None = None

    def rows(self, index: th.Tensor) -> GaussianComponents:
        """The components of the states ``index`` of the batch."""
        return GaussianComponents(
            self.means[index], self.log_stds[index], None if self.speaks is None else self.speaks[index]
        )

    @staticmethod
    def cat(parts: Sequence[GaussianComponents]) -> GaussianComponents:
        """Batches of components, one after the other."""
        speaks = [p.speaks for p in parts if p.speaks is not None]
        return GaussianComponents(
            th.cat([p.means for p in parts]), th.cat([p.log_stds for p in parts]), th.cat(speaks) if speaks else None
        )


# What a head's knowledge says for a batch (:meth:`KGRLHead.knowledge_outputs`): the discrete head's stacked
# suggestions ``(B, n, A)``, or the continuous head's components.
HeadOutputs = Union[th.Tensor, GaussianComponents]


class ConstantKey(nn.Module):
    """An inner key that is one learned vector, the same in every state: the authors' SAC-KGRL
    (openai-robotics-kgrl/stable-baselines3/stable_baselines3/sac/actors.py, ``nn.Embedding(1, kg_emb_dim)``),
    initialised as that embedding is, from a standard normal."""

    def __init__(self, d_k: int):
        super().__init__()
        self.key = nn.Parameter(th.randn(d_k))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.key.expand(x.shape[0], -1)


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


class ObsDistributionPolicy(ActorCriticPolicy):
    """SB3's actor-critic whose action distribution reads the observation beside the actor's latent code (the
    knowledge's outputs are a function of it): ``forward``, ``evaluate_actions`` and ``get_distribution`` all go
    through :meth:`obs_distribution`, which a subclass defines; the critic is SB3's."""

    def obs_distribution(self, obs: PyTorchObs, features: th.Tensor, latent_pi: th.Tensor) -> Any:
        """The action distribution on ``obs``, given the actor's features and latent code on it."""
        raise NotImplementedError

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        features, latent_pi, latent_vf = actor_critic_latents(self, obs)
        dist = self.obs_distribution(obs, features, latent_pi)
        actions = dist.get_actions(deterministic=deterministic)
        return actions.reshape((-1, *self.action_space.shape)), self.value_net(latent_vf), dist.log_prob(actions)

    def evaluate_actions(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        features, latent_pi, latent_vf = actor_critic_latents(self, obs)
        dist = self.obs_distribution(obs, features, latent_pi)
        return self.value_net(latent_vf), dist.log_prob(actions), dist.entropy()

    def get_distribution(self, obs: PyTorchObs) -> Any:
        features, latent_pi = actor_latent(self, obs)
        return self.obs_distribution(obs, features, latent_pi)


def policy_obs(policy: BasePolicy, obs: np.ndarray | dict | PyTorchObs) -> PyTorchObs:
    """Observations as the policy's forward pass takes them: numpy (as a vec env returns them) is turned
    into tensors; tensors (or a dict of tensors) are used as they are."""
    is_tensor = isinstance(obs, th.Tensor) or (
        isinstance(obs, dict) and all(isinstance(v, th.Tensor) for v in obs.values())
    )
    return obs if is_tensor else policy.obs_to_tensor(obs)[0]  # type: ignore[arg-type, return-value]


class KGRLHead(nn.Module):
    """What the discrete and the continuous head share: query, inner key, knowledge keys by name, the
    knowledge, and the mask of which components may act.

    Build one with :func:`make_head`, which picks :class:`DiscreteKGRLHead` or :class:`ContinuousKGRLHead`
    for the action space; each builds its own mixture (eq. 3, eq. 4) from the scores computed here.
    The query, inner-key and key modules are this module's own children, so a policy's state dict names
    them ``kgrl.query_net``, ``kgrl.inner_key_net`` and ``kgrl.keys.keys.<name>`` whichever head it has.

    :param knowledge: the external knowledge (names, ``module:function`` or :class:`Knowledge`).
    :param action_space: the policy's action space (Discrete or 1-D Box).
    :param latent_dim: size of the actor's latent code; the query and inner-key heads read it when
        ``key_query_arch`` is None (MiniGrid, A.1.3: they share the actor's hidden layer).
    :param features_dim: size of the features; read by separate query / key MLPs when
        ``key_query_arch`` is a list of hidden sizes (Fetch, A.2.4).
    :param options: the head's :class:`HeadOptions`; or give them by keyword (``d_k=4, beta="norm"``).
    :param observation_space: the policy's; knowledge made for another (an exported agent) is refused.
    :param regulations: regulations (names, ``module:function`` or :class:`Regulation`) applied to the
        final mixture: their forbidden actions get probability 0 (discrete actions only).

    A knowledge declared with ``abstain=True`` leaves the softmax in the states where it abstains (score
    ``-inf``, the others renormalised), so the mixture there is exactly the one without it. Where every
    component that may act abstains (the inner policy left out, :meth:`set_inner`), that state keeps the
    paper's semantics: the knowledge acts as it would without abstention.
    """

    discrete: ClassVar[bool]

    def __init__(
        self,
        knowledge: Sequence[str | Knowledge],
        action_space: gym.Space,
        *,
        latent_dim: int,
        features_dim: int,
        observation_space: gym.Space | None = None,
        regulations: Sequence[str | Regulation] = (),
        options: HeadOptions | None = None,
        **option_values: Any,
    ):
        if type(self) is KGRLHead:
            raise TypeError(
                "KGRLHead is the part the discrete and the continuous head share; build a head with "
                "make_head(knowledge, action_space, ...), or DiscreteKGRLHead / ContinuousKGRLHead"
            )
        if options is not None and option_values:
            raise TypeError(
                f"give the head's options as options=HeadOptions(...) or by keyword, not both "
                f"(got options and {', '.join(option_values)})"
            )
        options = options if options is not None else HeadOptions(**option_values)
        super().__init__()
        self.options = options
        self.observation_space = observation_space
        self.action_space = action_space
        self.n_actions, self.action_dim = action_size(action_space)
        if self.discrete != (self.n_actions is not None):
            raise TypeError(f"{type(self).__name__} does not act in {action_space}; build the head with make_head")
        self.reads_features = options.key_query_arch is not None
        in_dim = features_dim if self.reads_features else latent_dim
        arch = list(options.key_query_arch or [])
        self.query_net = nn.Sequential(*create_mlp(in_dim, options.d_k, arch, nn.ReLU))
        self.inner_key_net: nn.Module = (
            ConstantKey(options.d_k)
            if options.inner_key == "constant"
            else nn.Sequential(*create_mlp(in_dim, options.d_k, arch, nn.ReLU))
        )
        self.knowledge: list[Knowledge] = []
        # The components that may not act in any pass, by name (so that the set can change): set_inner.
        self._left_out: frozenset[str] = frozenset()
        self.keys = KnowledgeKeys([], options.d_k, options.similarity, options.temperature)
        self.set_knowledge(knowledge, warn_new=False)
        self.regulations: list[Regulation] = []
        self.set_regulations(regulations)

    @property
    def beta(self) -> str:
        return self.options.beta

    @property
    def inner_key(self) -> str:
        return self.options.inner_key

    @property
    def names(self) -> list[str]:
        return [k.name for k in self.knowledge]

    @property
    def components(self) -> list[str]:
        """The mixture's components in the order of the scores: ``"inner"``, then the knowledge."""
        return ["inner", *self.names]

    def config(self, options: Sequence[str] | None = None) -> dict[str, Any]:
        """The head's constructor options, knowledge and regulations by name: what a saved policy records.

        :param options: only these (a policy's constructor takes a subset: SAC's has no ``beta``).
        """
        config = {
            "knowledge": self.names,
            **self.options.saved(),
            "regulations": self.regulation_names,
        }
        return config if options is None else {name: config[name] for name in options}

    def set_knowledge(self, knowledge: Sequence[str | Knowledge], warn_new: bool = True) -> tuple[list, list]:
        """Replace the knowledge set. Remaining names keep their keys; new names get fresh keys.

        :return: ``(added, removed)`` names.
        """
        ks = resolve(knowledge)
        if all(name in self._left_out for name in ["inner", *(k.name for k in ks)]):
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
                    self.keys.key(name).copy_(carried[name])
        fresh = [n for n in added if n not in carried]
        if fresh and warn_new:
            warnings.warn(
                f"knowledge {', '.join(fresh)} had no learned key; "
                f"{'they start with fresh random keys' if len(fresh) > 1 else 'it starts with a fresh random key'}",
                stacklevel=3,
            )
        self.knowledge = ks
        return added, removed

    # -- regulations -----------------------------------------------------------------------------------
    @property
    def regulation_names(self) -> list[str]:
        return [r.name for r in self.regulations]

    def set_regulations(self, regulations: Sequence[str | Regulation]) -> None:
        """Replace the regulations (no parameter depends on them: the optimizer stays)."""
        rs = resolve_regulations(regulations)
        for r in rs:
            r.check_action_space(self.n_actions, self.action_dim)
        self.regulations = rs

    def allowed(self, obs: Obs) -> th.Tensor | None:
        """The actions every regulation allows in each state, ``(B, A)`` bool; None without regulations."""
        return allowed_actions(self.regulations, obs, self.n_actions) if self.regulations else None

    # -- abstention -----------------------------------------------------------------------------------
    @property
    def abstains(self) -> bool:
        """Whether some knowledge may abstain (declared with ``abstain=True``)."""
        return any(k.abstain for k in self.knowledge)

    def speaking(self, outputs: HeadOutputs) -> th.Tensor:
        """Which components have an opinion in each state, ``(B, 1 + n)`` bool, inner first (always True), from
        :meth:`knowledge_outputs`."""
        raise NotImplementedError

    def _with_abstention(self, outputs: HeadOutputs, rows: th.Tensor | None) -> th.Tensor | None:
        """``rows`` (the components that may act per state, or None) with the abstaining knowledge left out;
        a state where that would leave nothing to act keeps ``rows``."""
        if not self.abstains:
            return rows
        says = self.speaking(outputs)
        out = says if rows is None else rows & says
        none_left = ~self.may_act(out).any(dim=1, keepdim=True)  # type: ignore[union-attr]
        return th.where(none_left, th.ones_like(says) if rows is None else rows, out)

    def abstention_rows(self, obs: Obs, rows: th.Tensor | None = None) -> th.Tensor | None:
        """:meth:`_with_abstention` for a batch of observations (the knowledge called)."""
        if not self.abstains:
            return rows
        return self._with_abstention(self.knowledge_outputs(obs, th.get_default_dtype()), rows)

    # -- which components may act -------------------------------------------------------------------
    def set_inner(self, use: bool) -> None:
        """Act with the inner policy (the default) or without it (paper Table 2, "KG1+KG2"): its weight is
        then 0 and the others are renormalised over the knowledge (:meth:`may_act`). Not saved with the model."""
        if not use and not self.knowledge:
            raise ValueError("without the inner policy and with no knowledge there is nothing to act with")
        self._left_out = self._left_out - {"inner"} if use else self._left_out | {"inner"}

    @property
    def uses_inner(self) -> bool:
        """Whether the inner policy may act (:meth:`set_inner`)."""
        return "inner" not in self._left_out

    def may_act(self, rows: th.Tensor | None = None, left_out: Collection[str] = ()) -> th.Tensor | None:
        """The mask of which components may act, inner first: the head's own (:meth:`set_inner`), with the
        names in ``left_out`` left out too, and combined with ``rows``. None where every component may act.

        :param rows: boolean ``(B, 1 + n)``, one row per state (e.g. the handover's per-env episodes, or
            knowledge that abstains in a state), on the head's device.
        :param left_out: more component names (``"inner"`` or a knowledge's) that may not act.
        :return: boolean ``(1 + n,)``, or ``(B, 1 + n)`` with ``rows``.
        """
        out = self._left_out.union(left_out)
        if not out and rows is None:
            return None
        device = rows.device if rows is not None else next(self.query_net.parameters()).device
        mask = th.tensor([name not in out for name in self.components], dtype=th.bool, device=device)
        return mask if rows is None else rows & mask

    # -- attention ------------------------------------------------------------------------------------
    def attention(self, kq_input: th.Tensor, may_act: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor]:
        """``(scores (B, 1+n), query (B, d_k))``: unnormalised attention, inner first (eq. 1), ``-inf`` for a
        component that may not act (:meth:`may_act` with ``may_act`` as its rows)."""
        scores, query, _ = self._attend(kq_input, may_act)
        return scores, query

    def _attend(self, kq_input: th.Tensor, may_act: th.Tensor | None = None) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:meth:`attention` plus the knowledge keys it stacked, ``(n, d_k)``."""
        query = self.query_net(kq_input)
        keys = self.keys.matrix(self.names)
        scores = self.keys.scores(query, self.inner_key_net(kq_input), self.names, keys)
        return mask_scores(scores, self.may_act(may_act)), query, keys

    def weights(
        self, kq_input: th.Tensor, restrict: th.Tensor | None = None, obs: Obs | None = None
    ) -> dict[str, th.Tensor]:
        """Attention weights by name (``"inner"`` first), each ``(B,)``: the softmax of :meth:`attention`.

        :param restrict: boolean ``(1 + n,)`` or ``(B, 1 + n)``: the weights renormalised over these, as
            :meth:`KGRLSquashedMixtureDistribution.restrict` renormalises the weights an actor acts by.
        :param obs: the observations ``kq_input`` comes from; with knowledge that abstains, needed for the
            weights the policy acts by (0 where a knowledge abstains). None: the attention alone.
        """
        rows = None if obs is None else self.abstention_rows(obs)
        scores = self.attention(kq_input, rows)[0]
        if restrict is None:
            w = F.softmax(scores, dim=-1)
        else:
            w = restrict_log_weights(F.log_softmax(scores, dim=-1), restrict).exp()
        return {name: w[:, j] for j, name in enumerate(self.components)}

    # -- knowledge outputs ----------------------------------------------------------------------------
    def knowledge_outputs(self, obs: Obs, dtype: th.dtype = th.float32) -> HeadOutputs:
        """What the knowledge says for a batch, before any learned parameter is read (each knowledge, or
        group of rules, called once)."""
        raise NotImplementedError

    def distribution(
        self,
        obs: Obs,
        kq_input: th.Tensor,
        inner: th.Tensor,
        inner_log_std: th.Tensor | None = None,
        dist: Any = None,
        may_act: th.Tensor | None = None,
        knowledge_outputs: Any = None,
    ) -> KGRLCategoricalDistribution | KGRLSquashedMixtureDistribution:
        """Build the mixture for one batch.

        :param inner: the inner policy's logits (discrete) or pre-tanh mean (continuous), ``(B, A|D)``.
        :param inner_log_std: continuous only: the inner policy's log-std, broadcastable to ``(B, D)``.
        :param dist: a distribution object of the head's kind to fill (a policy's ``action_dist``), or None.
        :param may_act: boolean ``(B, 1 + n)``: per state, which components are in the mixture (with the
            head's own mask, :meth:`may_act`).
        :param knowledge_outputs: :meth:`knowledge_outputs` of ``obs``, computed earlier (KGRL-PPO's rollout
            buffer computes them once per collected state); None: the knowledge is called here.
        """
        raise NotImplementedError


class DiscreteKGRLHead(KGRLHead):
    """The head for Discrete actions: a mixture of categoricals (eq. 3), :class:`KGRLCategoricalDistribution`."""

    discrete = True

    def knowledge_outputs(self, obs: Obs, dtype: th.dtype = th.float32) -> th.Tensor:
        """The outputs stacked ``(B, n, A)``: masks as given, probabilities as given."""
        return evaluate_stacked(self.knowledge, obs, self.n_actions, dtype)

    def speaking(self, outputs: HeadOutputs) -> th.Tensor:
        assert isinstance(outputs, th.Tensor)
        says = (outputs != 0).any(dim=-1)  # (B, n)
        abstain = th.tensor([k.abstain for k in self.knowledge], dtype=th.bool, device=outputs.device)
        return th.cat([says.new_ones(says.shape[0], 1), says | ~abstain], dim=1)

    def discrete_probs(
        self, obs: Obs, query: th.Tensor, keys: th.Tensor | None = None, stacked: th.Tensor | None = None
    ) -> th.Tensor:
        """``(B, n, A)`` probabilities of each knowledge, each knowledge called once for the batch.

        :param keys: the knowledge keys stacked (``beta="norm"`` reads their norms), if already at hand.
        :param stacked: :meth:`knowledge_outputs` of ``obs``, if already at hand.
        """
        batch = query.shape[0]
        if not self.knowledge:
            return query.new_zeros(batch, 0, self.n_actions)
        beta = None
        if self.beta == "norm":
            keys = self.keys.matrix(self.names) if keys is None else keys
            beta = query.norm(dim=-1, keepdim=True) * keys.norm(dim=-1)  # (B, n)
        stacked = self.knowledge_outputs(obs, query.dtype) if stacked is None else stacked
        if all(k.kind == "probs" for k in self.knowledge):
            return stacked
        # Masks become softmax(beta * mask); probability outputs pass through as they are.
        soft = F.softmax(stacked if beta is None else beta.unsqueeze(-1) * stacked, dim=-1)
        if all(k.kind == "mask" for k in self.knowledge):
            return soft
        is_mask = th.tensor([k.kind == "mask" for k in self.knowledge], device=stacked.device)
        return th.where(is_mask[None, :, None], soft, stacked)

    def distribution(
        self,
        obs: Obs,
        kq_input: th.Tensor,
        inner: th.Tensor,
        inner_log_std: th.Tensor | None = None,
        dist: Any = None,
        may_act: th.Tensor | None = None,
        knowledge_outputs: Any = None,
    ) -> KGRLCategoricalDistribution:
        stacked = knowledge_outputs
        if self.abstains:  # the knowledge is called first: its outputs say who abstains
            if stacked is None:
                stacked = self.knowledge_outputs(obs, inner.dtype)
            may_act = self._with_abstention(stacked, may_act)
        scores, query, keys = self._attend(kq_input, may_act)
        d = dist if isinstance(dist, KGRLCategoricalDistribution) else KGRLCategoricalDistribution(self.n_actions)
        probs = self.discrete_probs(obs, query, keys, stacked)
        return d.proba_distribution(inner, scores, probs, allowed=self.allowed(obs))


class ContinuousKGRLHead(KGRLHead):
    """The head for 1-D Box actions: a mixture of tanh-squashed Gaussians (eq. 4),
    :class:`KGRLSquashedMixtureDistribution`; the knowledge's suggested actions are scaled from the action
    space's bounds to [-1, 1]."""

    discrete = False

    def __init__(self, knowledge: Sequence[str | Knowledge], action_space: gym.Space, **kwargs: Any):
        super().__init__(knowledge, action_space, **kwargs)
        low = th.as_tensor(np.asarray(action_space.low), dtype=th.float32)
        high = th.as_tensor(np.asarray(action_space.high), dtype=th.float32)
        self.register_buffer("_low", low, persistent=False)
        self.register_buffer("_span", high - low, persistent=False)

    def knowledge_outputs(self, obs: Obs, dtype: th.dtype = th.float32) -> GaussianComponents:
        """The components' pre-tanh means and log-stds, each ``(B, n, D)``; with knowledge that may abstain,
        also where each speaks, ``(B, n)`` bool."""
        means, log_stds, says = [], [], []
        abstains = self.abstains
        for out in evaluate_gaussian(self.knowledge, obs, self.action_dim):
            scaled = 2.0 * (out.mean.to(dtype) - self._low) / self._span - 1.0
            means.append(knowledge_pre_tanh_mean(scaled))
            log_stds.append(out.log_std.to(dtype).expand_as(out.mean))
            if abstains:
                says.append(out.speaking())
        return GaussianComponents(
            th.stack(means, dim=1), th.stack(log_stds, dim=1), th.stack(says, dim=1) if abstains else None
        )

    def speaking(self, outputs: HeadOutputs) -> th.Tensor:
        assert isinstance(outputs, GaussianComponents)
        says = outputs.speaks
        if says is None:  # no knowledge may abstain
            says = th.ones(outputs.means.shape[:2], dtype=th.bool, device=outputs.means.device)
        return th.cat([says.new_ones(says.shape[0], 1), says], dim=1)

    def _gaussians(self, obs: Obs, like: th.Tensor) -> GaussianComponents:
        """Knowledge components in pre-tanh space (:meth:`knowledge_outputs`)."""
        batch = like.shape[0]
        if not self.knowledge:
            empty = like.new_zeros(batch, 0, self.action_dim)
            return GaussianComponents(empty, empty)
        return self.knowledge_outputs(obs, like.dtype)

    def distribution(
        self,
        obs: Obs,
        kq_input: th.Tensor,
        inner: th.Tensor,
        inner_log_std: th.Tensor | None = None,
        dist: Any = None,
        may_act: th.Tensor | None = None,
        knowledge_outputs: Any = None,
    ) -> KGRLSquashedMixtureDistribution:
        if inner_log_std is None:
            raise ValueError("the continuous head needs the inner policy's log-std (inner_log_std)")
        outputs = self._gaussians(obs, inner) if knowledge_outputs is None else knowledge_outputs
        k_means, k_log_stds = outputs.means, outputs.log_stds
        if self.abstains:
            may_act = self._with_abstention(outputs, may_act)
        scores, _, _ = self._attend(kq_input, may_act)
        means = th.cat([inner.unsqueeze(1), k_means], dim=1)
        log_stds = th.cat([inner_log_std.expand_as(inner).unsqueeze(1), k_log_stds], dim=1)
        d = (
            dist
            if isinstance(dist, KGRLSquashedMixtureDistribution)
            else KGRLSquashedMixtureDistribution(self.action_dim)
        )
        return d.proba_distribution(scores, means, log_stds)


def make_head(knowledge: Sequence[str | Knowledge], action_space: gym.Space, **options: Any) -> KGRLHead:
    """The head for ``action_space``: :class:`DiscreteKGRLHead` or :class:`ContinuousKGRLHead`.

    :param options: the heads' keyword options (see :class:`KGRLHead`).
    """
    n_actions, _ = action_size(action_space)
    head_class = DiscreteKGRLHead if n_actions is not None else ContinuousKGRLHead
    return head_class(knowledge, action_space, **options)


@runtime_checkable
class AttentionPolicy(Protocol):
    """A policy whose weights over the inner policy and its knowledge can be read (KGRL's attention, A2T's):
    what :func:`kgrl.explain.attention_trace` and the attention log read. Test with ``isinstance``."""

    def knowledge_weights(self, obs: np.ndarray | dict | th.Tensor) -> dict[str, np.ndarray]: ...


class KnowledgeSetMixin:
    """The knowledge-set API of a KGRL policy, for SB3 policies whose actor holds a :class:`KGRLHead`.

    A policy mixing it in provides ``kgrl`` (its head), ``_attention_input(obs)`` (what the query and
    inner-key heads read for a batch of tensor observations) and ``_kgrl_optimizer_owner()`` (the module
    whose ``optimizer`` covers the head: the policy for PPO/A2C, the actor for SAC), and lists in
    ``kgrl_options`` which of the head's options (:class:`HeadOptions`, ``knowledge``, ``regulations``) its
    constructor takes. A policy whose acting restricts
    the components further than the head's mask (SAC's handover) says how in ``_acting_mask(batch)``.
    ``isinstance(policy, KnowledgeSetMixin)`` is the test for a KGRL policy.
    """

    kgrl: KGRLHead
    kgrl_options: ClassVar[tuple[str, ...]] = ("knowledge", *HeadOptions.names())

    def _attention_input(self, obs: PyTorchObs) -> th.Tensor:
        raise NotImplementedError

    def _kgrl_optimizer_owner(self) -> nn.Module:
        raise NotImplementedError

    def _acting_mask(self, batch: int) -> th.Tensor | None:
        """Which components may act when the policy acts on a batch of ``batch`` states, beyond the head's own
        mask (for :meth:`KGRLHead.weights`' ``restrict``); None: as the head's mask says."""
        return None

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
        """The weights the agent acts by, of the inner policy (``"inner"``) and of each knowledge, by name:
        the attention's, renormalised over the components that may act (the head's mask and the policy's
        ``_acting_mask``).

        :param obs: a batch of observations: numpy (as the vec env returns them) or tensors (a tensor, or
            a dict of tensors, as the policy receives them).
        :return: ``{name: weights of shape (B,)}``.
        """
        obs = policy_obs(self, obs)  # type: ignore[arg-type]
        with th.no_grad():
            kq = self._attention_input(obs)
            weights = self.kgrl.weights(kq, restrict=self._acting_mask(kq.shape[0]), obs=obs)
            return {n: w.cpu().numpy() for n, w in weights.items()}

    @property
    def regulation_names(self) -> list[str]:
        return self.kgrl.regulation_names

    def regulation_effect(
        self, obs: np.ndarray | dict | th.Tensor
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """What each regulation does to the agent's choice in a batch of states.

        :return: ``(removed, changed)``, each by regulation name: the probability mass the regulation takes
            from the unregulated mixture, ``(B,)`` float, and whether it forbids the action the unregulated
            mixture would choose greedily, ``(B,)`` bool. Empty without regulations.
        """
        if not self.kgrl.regulations:
            return {}, {}
        obs = policy_obs(self, obs)  # type: ignore[arg-type]
        with th.no_grad():
            dist = self.get_distribution(obs)  # type: ignore[attr-defined]
            mixture = dist.unregulated
            greedy = mixture.argmax(dim=-1, keepdim=True)
            removed, changed = {}, {}
            for r in self.kgrl.regulations:
                allowed = r(obs, self.kgrl.n_actions).allowed  # type: ignore[arg-type]
                removed[r.name] = (mixture * ~allowed).sum(dim=-1).cpu().numpy()
                changed[r.name] = (~allowed.gather(1, greedy).squeeze(1)).cpu().numpy()
            return removed, changed
