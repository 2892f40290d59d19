"""PPO-BC and A2C-BC: on-policy RL plus a behaviour-cloning term towards the knowledge (paper eq. 5).

The objective is the algorithm's own plus

    L_BC = c_BC * E_s[ KL( pi(s) || pi_KG(s) ) ],

where ``pi_KG`` is the knowledge combined (KG1+KG2+KG3 on MiniGrid, A.1.4) as a probability vector: a
mask is a uniform choice among the suggested actions. States where the knowledge suggests nothing add
no loss (they count as zero in the batch mean). ``pi_KG`` is zero off its suggestions, where the KL's
``log pi_KG`` is read at :data:`KL_FLOOR`, so the term stays finite and pushes ``pi`` onto the
suggestions.

Where this differs from the authors' code (``torch_ac/algos/ppobc.py``): they compute
``F.kl_div(log pi, pi_KG)``, which is ``KL(pi_KG || pi)``, averaged over states *and* actions, with
``pi_KG = softmax(sum of the masks)``. kgrl follows the paper's equation.

Both algorithms are SB3's, subclassed the way sb3-contrib builds its own: ``train`` is written again
with the extra term inside the one loss that is back-propagated (a separate step on a 1e-3-scaled loss
would not be the same under Adam or RMSprop, which rescale each step), everything else is SB3's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

from kgrl.algos.base import DEFAULT_BC_COEF, KGRLAlgorithm, KnowledgeCloning
from kgrl.algos.ppo_update import PPOUpdate, entropy_loss
from kgrl.errors import ConfigError
from kgrl.knowledge.base import DiscreteOutput, Knowledge
from kgrl.knowledge.resolve import as_one, spec_names
from kgrl.policies.core import actor_critic_latents

KL_FLOOR = 1e-8  # where pi_KG is 0, KL(pi || pi_KG) reads log(1e-8) ~ -18.4 instead of -inf


def kl_to_knowledge(policy_probs: th.Tensor, knowledge_probs: th.Tensor, suggests: th.Tensor) -> th.Tensor:
    """``KL(pi(s) || pi_KG(s))`` for each state, 0 where the knowledge suggests nothing.

    :param policy_probs: ``(B, A)`` the policy's probabilities.
    :param knowledge_probs: ``(B, A)`` the knowledge's (zeros allowed: read at :data:`KL_FLOOR`).
    :param suggests: ``(B,)`` bool, where the knowledge suggests anything.
    :return: ``(B,)``.
    """
    log_p = th.log(policy_probs.clamp_min(th.finfo(policy_probs.dtype).tiny))
    log_q = th.log(knowledge_probs.clamp_min(KL_FLOOR))
    kl = (policy_probs * (log_p - log_q)).sum(dim=-1)
    return th.where(suggests, kl, th.zeros_like(kl))


class OnPolicyBCMixin(KnowledgeCloning):
    """What PPO-BC and A2C-BC share: the knowledge target, the BC term, and one forward pass that
    gives SB3's ``evaluate_actions`` outputs together with the policy's probabilities."""

    policy: ActorCriticPolicy
    action_space: spaces.Space

    def __init__(
        self,
        policy: Any,
        env: Any,
        *args: Any,
        bc_knowledge: Sequence[str | Knowledge] = (),
        bc_coef: float = DEFAULT_BC_COEF,
        **kwargs: Any,
    ):
        """The algorithm's own arguments, and:

        :param bc_knowledge: the knowledge to clone, combined in order (names or ``module:function``).
        :param bc_coef: ``c_BC`` (paper: 1e-3).
        """
        self.bc_knowledge = spec_names(bc_knowledge)
        self.bc_coef = float(bc_coef)
        super().__init__(policy, env, *args, **kwargs)  # type: ignore[call-arg]

    def _setup_model(self) -> None:
        super()._setup_model()  # type: ignore[misc]
        self._setup_bc()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_bc"]  # type: ignore[misc]

    def _setup_bc(self) -> None:
        if not isinstance(self.action_space, spaces.Discrete):
            raise ConfigError(
                f"rl+bc for {type(self).__name__} clones discrete knowledge (MiniGrid); the action space is "
                f"{self.action_space}. For continuous actions use SAC (--algo sac --method rl+bc)"
            )
        self._bc = as_one(self.bc_knowledge)
        self._bc.check_action_space(int(self.action_space.n), None)

    def bc_target(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """``pi_KG(s)`` and where it suggests anything, for a batch of observations."""
        out = self._bc(obs, int(self.action_space.n))  # type: ignore[attr-defined]
        assert isinstance(out, DiscreteOutput)
        return out.as_policy()

    def bc_loss(self, obs: PyTorchObs, policy_probs: th.Tensor) -> th.Tensor:
        """The mean over the batch of ``KL(pi || pi_KG)``, before ``c_BC``."""
        target, suggests = self.bc_target(obs)
        return kl_to_knowledge(policy_probs, target.to(policy_probs.dtype), suggests).mean()

    def _evaluate(
        self, obs: PyTorchObs, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor]:
        """``evaluate_actions``' values, log-probabilities and entropy, and the policy's probabilities."""
        policy = self.policy
        if type(policy).evaluate_actions is not ActorCriticPolicy.evaluate_actions:  # a policy of its own
            values, log_prob, entropy = policy.evaluate_actions(obs, actions)
            probs = policy.get_distribution(obs).distribution.probs  # type: ignore[attr-defined]
            return values, log_prob, entropy, probs
        _, latent_pi, latent_vf = actor_critic_latents(policy, obs)  # SB3's actor-critic, in one pass
        dist = policy._get_action_dist_from_latent(latent_pi)
        probs = dist.distribution.probs  # type: ignore[attr-defined]
        return policy.value_net(latent_vf), dist.log_prob(actions), dist.entropy(), probs


class PPOBC(KGRLAlgorithm, OnPolicyBCMixin, PPOUpdate):
    """SB3's ``PPO`` plus ``c_BC * KL(pi || pi_KG)`` (PPO-BC, paper eq. 5) in each minibatch's loss.

    Takes every argument of ``PPO``, ``bc_knowledge`` and ``bc_coef`` (:class:`OnPolicyBCMixin`), and
    torch-ac's semantics as options (:class:`~kgrl.algos.ppo_update.PPOUpdate`).
    """

    kgrl_algo = "ppo_bc"

    def evaluate_minibatch(self, batch: Any, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, Any]:
        return self._evaluate(batch.observations, actions)

    def extra_loss(self, observations: PyTorchObs, extra: Any) -> tuple[th.Tensor, dict[str, float]]:
        bc_loss = self.bc_loss(observations, extra)
        return self.bc_coef * bc_loss, {"bc_loss": float(bc_loss.item())}


class A2CBC(KGRLAlgorithm, OnPolicyBCMixin, A2C):
    """SB3's ``A2C`` plus ``c_BC * KL(pi || pi_KG)`` (paper eq. 5 on A2C).

    Takes every argument of ``A2C``, and ``bc_knowledge`` and ``bc_coef`` (:class:`OnPolicyBCMixin`).
    """

    kgrl_algo = "a2c_bc"

    def train(self) -> None:
        """A2C's single update over the rollout (SB3's, term for term) with the BC term in the loss."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        batch = next(iter(self.rollout_buffer.get(batch_size=None)))
        actions = batch.actions.long().flatten()
        values, log_prob, entropy, probs = self._evaluate(batch.observations, actions)
        advantages = batch.advantages
        if self.normalize_advantage:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        policy_loss = -(advantages * log_prob).mean()
        value_loss = F.mse_loss(batch.returns, values.flatten())
        e_loss = entropy_loss(entropy, log_prob)
        bc_loss = self.bc_loss(batch.observations, probs)
        loss = policy_loss + self.ent_coef * e_loss + self.vf_coef * value_loss + self.bc_coef * bc_loss
        self.policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        buffer = self.rollout_buffer
        self._n_updates += 1
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record(
            "train/explained_variance", explained_variance(buffer.values.flatten(), buffer.returns.flatten())
        )
        self.logger.record("train/entropy_loss", e_loss.item())
        self.logger.record("train/policy_loss", policy_loss.item())
        self.logger.record("train/value_loss", value_loss.item())
        self.logger.record("train/bc_loss", bc_loss.item())
