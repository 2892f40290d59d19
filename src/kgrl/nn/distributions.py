"""Mixture distributions of the KGRL actor (paper section 4.2).

Discrete (eq. 3): ``pi = w_in pi_in + sum_g w_g pi_g``, a categorical with exact ``log_prob`` and
``entropy``. Regulations (:mod:`kgrl.knowledge.regulations`) act on this final mixture: the forbidden
actions get probability 0 and the rest renormalise, ``pi_R(a) = pi(a) 1[a allowed] / sum_b pi(b) 1[b
allowed]``, and ``log_prob``, ``entropy`` and ``mode`` are those of ``pi_R``, so PPO's ratio stays exact.

Continuous (eq. 4): pick one component with a hard, straight-through Gumbel-softmax over the weights,
sample that component by reparameterisation and squash with tanh. The log-probability is the exact
density of the mixture of squashed Gaussians at the action taken::

    log pi(a) = logsumexp_j (log w_j + log N_j(u)) - sum_d log(1 - tanh(u_d)^2 + eps),   a = tanh(u)

The authors' released code uses an inexact log-probability and samples in deterministic mode; we do
neither. Deterministic actions are the mean of the highest-weight component.

Both mixtures take the attention's scores ``(B, 1 + n)`` (inner first; ``-inf`` for a component that may not
act, :func:`kgrl.nn.attention.mask_scores`) and turn them into their weights themselves: the categorical
needs the weights, the squashed mixture their logarithm, and each computes the one it needs from the scores
directly rather than one from the other.
"""

from __future__ import annotations

import math

import torch as th
from stable_baselines3.common.distributions import Distribution, TanhBijector
from torch import nn
from torch.nn import functional as F

from kgrl.nn.attention import restrict_log_weights

# Suggested actions on the bounds would sit at atanh(+-1) = inf in pre-tanh space.
ATANH_CLIP = 1.0 - 1e-6
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class _FromParams(Distribution):
    """SB3's one-call helpers, for distributions whose parameters are all tensors."""

    def actions_from_params(self, *args: th.Tensor, deterministic: bool = False) -> th.Tensor:
        self.proba_distribution(*args)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, *args: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        actions = self.actions_from_params(*args)
        return actions, self.log_prob(actions)


class KGRLCategoricalDistribution(_FromParams):
    """Mixture of categoricals over the inner policy and the knowledge (eq. 3).

    Computed in probability space, as eq. 3 is written: one batched product of the weights with the
    component probabilities. Knowledge probabilities of exactly zero need no special care there, and it
    costs a fraction of a log-space ``logsumexp`` plus ``torch.distributions.Categorical`` (which would
    normalise and validate the logits again) on every step.
    """

    def __init__(self, action_dim: int):
        super().__init__()
        self.action_dim = action_dim
        self.allowed: th.Tensor | None = None

    def proba_distribution_net(self, latent_dim: int) -> nn.Module:
        """The inner policy's logits head."""
        return nn.Linear(latent_dim, self.action_dim)

    def proba_distribution(  # type: ignore[override]
        self,
        inner_logits: th.Tensor,
        scores: th.Tensor,
        knowledge_probs: th.Tensor,
        allowed: th.Tensor | None = None,
    ) -> KGRLCategoricalDistribution:
        """
        :param inner_logits: ``(B, A)`` logits of the inner policy.
        :param scores: ``(B, 1 + n)`` attention scores, inner first; the weights are their softmax.
        :param knowledge_probs: ``(B, n, A)`` probabilities of each knowledge.
        :param allowed: ``(B, A)`` bool, the actions the regulations allow (each row allowing one at least);
            None: every action. The mixture before them is kept as ``unregulated``.
        """
        weights = F.softmax(scores, dim=-1)
        components = th.cat([F.softmax(inner_logits, dim=-1).unsqueeze(1), knowledge_probs], dim=1)
        self.weights = weights
        self.probs = th.bmm(weights.unsqueeze(1), components).squeeze(1)  # (B, A)
        self.allowed = allowed
        tiny = th.finfo(self.probs.dtype).tiny
        if allowed is not None:
            self.unregulated = self.probs
            allowed_f = allowed.to(self.probs.dtype)
            kept = self.probs * allowed_f
            total = kept.sum(dim=-1, keepdim=True)
            # Where the mixture gives the allowed actions no mass at all (every component that acts puts
            # exactly 0 there), the allowed actions are taken uniformly.
            uniform = allowed_f / allowed_f.sum(dim=-1, keepdim=True)
            self.probs = th.where(total > 0, kept / total.clamp_min(tiny), uniform)
        # A probability can underflow to 0 only where every component does; keep its log finite (a
        # forbidden action's too: log_prob reports it as -inf, and entropy multiplies it by 0).
        self.log_probs = th.log(self.probs.clamp_min(tiny))
        return self

    def log_prob(self, actions: th.Tensor) -> th.Tensor:
        """Log-probability of ``actions`` of shape ``(B,)``, or ``(N, B)`` for N samples per state."""
        actions = actions.long()
        log_probs = self.log_probs.expand(*actions.shape[:-1], *self.log_probs.shape)
        out = log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        if self.allowed is None:
            return out
        allowed = self.allowed.expand(*actions.shape[:-1], *self.allowed.shape)
        return out.masked_fill(~allowed.gather(-1, actions.unsqueeze(-1)).squeeze(-1), -th.inf)

    def entropy(self) -> th.Tensor:
        return -(self.probs * self.log_probs).sum(dim=-1)

    def sample(self) -> th.Tensor:
        return th.multinomial(self.probs, 1).squeeze(-1)

    def mode(self) -> th.Tensor:
        return th.argmax(self.probs, dim=1)


def gaussian_log_prob(x: th.Tensor, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
    """Diagonal Gaussian log-density summed over the last axis."""
    return (-0.5 * ((x - mean) / log_std.exp()) ** 2 - log_std - _LOG_SQRT_2PI).sum(dim=-1)


def knowledge_pre_tanh_mean(suggested: th.Tensor) -> th.Tensor:
    """A suggested action in [-1, 1] as the mean of its pre-tanh Gaussian: ``atanh(clip(a))``."""
    return th.atanh(suggested.clamp(-ATANH_CLIP, ATANH_CLIP))


class KGRLSquashedMixtureDistribution(_FromParams):
    """Mixture of tanh-squashed diagonal Gaussians; one component is selected per sample (eq. 4).

    Components are given in pre-tanh space: ``means`` and ``log_stds`` of shape ``(B, J, D)``, the
    inner policy first. Actions lie in (-1, 1); the policy rescales them to the action space.

    As SB3's ``SquashedDiagGaussianDistribution``, :meth:`sample` and :meth:`mode` keep the pre-tanh
    action they squashed in ``gaussian_actions``, and :meth:`log_prob` takes it as an explicit second
    argument: ``atanh`` of an action near the bounds loses the precision that the pre-tanh sample has.
    """

    def __init__(self, action_dim: int, gumbel_tau: float = 1.0):
        super().__init__()
        self.action_dim = action_dim
        self.gumbel_tau = gumbel_tau
        self.gaussian_actions: th.Tensor | None = None
        # SB3's log(1 - tanh(u)^2 + eps): what squashing by tanh subtracts from a pre-tanh log-density.
        self.bijector = TanhBijector()

    def proba_distribution_net(self, latent_dim: int) -> nn.Module:
        return nn.Linear(latent_dim, self.action_dim)

    def proba_distribution(  # type: ignore[override]
        self, scores: th.Tensor, means: th.Tensor, log_stds: th.Tensor
    ) -> KGRLSquashedMixtureDistribution:
        """
        :param scores: ``(B, J)`` attention scores, inner first; the log-weights are their log-softmax.
        :param means: ``(B, J, D)`` pre-tanh means of the components.
        :param log_stds: their log-stds, broadcastable to ``means``.
        """
        self.log_weights = F.log_softmax(scores, dim=-1)
        self.means = means
        self.log_stds = log_stds.expand_as(means)
        self.gaussian_actions = None
        return self

    def restrict(self, may_act: th.Tensor) -> None:
        """Act only with the components ``may_act`` allows: the weights renormalised over them
        (:func:`~kgrl.nn.attention.restrict_log_weights`; a row where none of them has a weight keeps its own).

        It renormalises the log-weights (the distribution does not keep the scores they came from): the same
        weights as masking those scores, up to rounding.

        :param may_act: boolean ``(J,)`` or ``(B, J)``, inner first.
        """
        if self.log_weights.shape[1] > 1:  # with the inner policy alone there is nothing to choose
            self.log_weights = restrict_log_weights(self.log_weights, may_act)

    def log_prob(self, actions: th.Tensor, gaussian_actions: th.Tensor | None = None) -> th.Tensor:
        """Exact mixture log-density at ``actions`` in (-1, 1), ``(B,)``.

        :param gaussian_actions: the pre-tanh actions, where the caller has them (as it does for the
            actions :meth:`sample` just returned); otherwise ``atanh(clip(actions))``.
        """
        u = th.atanh(actions.clamp(-ATANH_CLIP, ATANH_CLIP)) if gaussian_actions is None else gaussian_actions
        comp = gaussian_log_prob(u.unsqueeze(1), self.means, self.log_stds)  # (B, J)
        return th.logsumexp(self.log_weights + comp, dim=1) - self.bijector.log_prob_correction(u).sum(dim=-1)

    def log_prob_from_params(self, *args: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        actions = self.actions_from_params(*args)
        return actions, self.log_prob(actions, self.gaussian_actions)

    def entropy(self) -> th.Tensor | None:
        return None  # no closed form; SB3 falls back to -log_prob

    def sample(self) -> th.Tensor:
        # Hard Gumbel-softmax: a one-hot choice in the forward pass, soft gradients in the backward pass.
        choice = F.gumbel_softmax(self.log_weights, tau=self.gumbel_tau, hard=True)  # (B, J)
        noise = th.randn_like(self.means)
        components = self.means + noise * self.log_stds.exp()  # (B, J, D), reparameterised
        self.gaussian_actions = (choice.unsqueeze(-1) * components).sum(dim=1)
        self._choice, self._components = choice, components
        return th.tanh(self.gaussian_actions)

    def log_prob_of_sample(self, attention_grad: bool = True) -> th.Tensor:
        """The exact log-density of the action :meth:`sample` just drew, ``(B,)``.

        :param attention_grad: whether its gradient reaches the weights (through ``log w`` and through the
            straight-through choice). With False the value is the same, but only the components' means and
            log-stds get a gradient from it: in SAC's actor loss ``alpha * log pi(a) - Q(s, a)`` the entropy
            term then cannot move the attention, which Q alone trains (through the choice in ``a``).
        """
        if attention_grad:
            return self.log_prob(th.tanh(self.gaussian_actions), self.gaussian_actions)
        u = (self._choice.detach().unsqueeze(-1) * self._components).sum(dim=1)
        comp = gaussian_log_prob(u.unsqueeze(1), self.means, self.log_stds)
        return th.logsumexp(self.log_weights.detach() + comp, dim=1) - self.bijector.log_prob_correction(u).sum(dim=-1)

    def inner_log_prob_of_sample(self) -> th.Tensor:
        """The log-density, under the inner policy's squashed Gaussian alone, of the action the inner
        component drew in the last :meth:`sample` (whichever component was chosen), ``(B,)``.

        It is SB3's ``SquashedDiagGaussianDistribution`` log-density of that draw, reparameterised: its
        gradient reaches the inner policy's mean and log-std only. Its negative mean estimates the entropy
        of the inner policy, the one part of the mixture whose spread the agent controls.
        """
        u = self._components[:, 0]
        correction = self.bijector.log_prob_correction(u).sum(dim=-1)
        return gaussian_log_prob(u, self.means[:, 0], self.log_stds[:, 0]) - correction

    def inner_entropy_log_prob(self, target_entropy: float) -> th.Tensor:
        """What SAC's losses read as ``log pi`` when only the inner policy's entropy counts, ``(B,)``:

            w_in * (log pi_in(a_in) + target) - target,

        with ``w_in`` the inner policy's weight (detached: the attention learns from Q alone) and ``a_in``
        the inner component's draw (:meth:`inner_log_prob_of_sample`). Its negative estimates the entropy
        ``w_in * H(pi_in) + (1 - w_in) * target``: each knowledge counts at the target entropy, whatever its
        own spread, and the inner policy at its own. SAC's temperature loss
        ``-log_alpha * (log pi + target)`` is then ``-log_alpha * w_in * (log pi_in + target)``: it tunes the
        temperature on the inner policy's entropy where the inner policy has weight, and leaves it where its
        weight is exactly 0. SB3 steps the temperature with Adam, which normalises the gradient's scale away:
        where the weight is small but not 0, the temperature still moves at Adam's full rate
        (:class:`kgrl.algos.InnerPolicySAC`'s ``shared_temperature`` takes the inner step's instead).

        :param target_entropy: SAC's target entropy (``-dim(A)`` for its ``"auto"``).
        """
        w_inner = self.log_weights[:, 0].detach().exp()
        return w_inner * (self.inner_log_prob_of_sample() + target_entropy) - target_entropy

    def mode(self) -> th.Tensor:
        best = self.log_weights.argmax(dim=1)
        self.gaussian_actions = self.means[th.arange(self.means.shape[0], device=self.means.device), best]
        return th.tanh(self.gaussian_actions)
