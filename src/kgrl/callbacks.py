"""Training callbacks for KGRL agents on SB3's off-policy algorithms."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

from kgrl.nn.distributions import gaussian_log_prob, tanh_log_det


class InnerPolicySAC(BaseCallback):
    """Train a SAC-KGRL agent's inner policy as a SAC actor of its own, on every replayed state.

    In the mixture of eq. 4 the inner policy only gets a gradient on the samples where it is the
    component chosen, so while the agent follows its knowledge the inner policy barely learns. This
    callback adds, after each of SAC's gradient steps, one step on the inner policy alone: the SAC actor
    loss ``alpha_in log pi_in(a) - min_k Q_k(s, a)`` with ``a`` sampled from the inner policy, on a fresh
    replay batch (HER-relabelled where the buffer does that), using SAC's current critics. The inner
    policy has its own entropy temperature ``alpha_in``, tuned as SAC tunes its own (target entropy
    ``-dim(A)``), because the mixture's temperature collapses while a fixed-variance knowledge is
    followed. Attention, keys and critics are not touched by this step.

    It follows SAC's schedule: ``gradient_steps`` updates (``-1``: as many as the environment steps
    collected) every ``train_freq`` steps or episodes once ``learning_starts`` have passed, on batches
    of SAC's ``batch_size``. Its temperature is not saved
    with the model: training resumed from a saved model starts it again at 1.

    :param target_entropy: the inner policy's target entropy (None: ``-dim(A)``, SAC's default).
    """

    def __init__(self, target_entropy: float | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.target_entropy = target_entropy

    def _init_callback(self) -> None:
        model = self.model
        if not isinstance(model, OffPolicyAlgorithm) or not hasattr(model.policy, "kgrl"):
            raise TypeError("InnerPolicySAC needs SB3's SAC with kgrl's KGRLSACPolicy")
        dim = int(model.action_space.shape[0])  # type: ignore[index]
        self._target = -float(dim) if self.target_entropy is None else float(self.target_entropy)
        self.log_alpha = th.zeros(1, device=model.device, requires_grad=True)
        self.alpha_optimizer = th.optim.Adam([self.log_alpha], lr=model.lr_schedule(1))
        self._updates = 0
        # The step's gradient is for the actor only: the critics' own parameters are skipped (a features
        # extractor shared with the actor keeps its gradient). Knowledge changes touch the actor's keys only.
        shared = {id(p) for p in model.policy.actor.parameters()}  # type: ignore[attr-defined]
        critic = model.policy.critic  # type: ignore[attr-defined]
        self._critic_only = [p for p in critic.parameters() if p.requires_grad and id(p) not in shared]
        self._since = 0  # environment steps (or episodes) since the last update round
        self._steps = 0  # environment steps since the last update round (for gradient_steps=-1)

    def _on_step(self) -> bool:
        model = self.model
        self._steps += model.n_envs
        train_freq = model.train_freq  # type: ignore[attr-defined]
        if train_freq.unit == TrainFrequencyUnit.STEP:
            self._since += 1
        else:
            self._since += int(np.sum(self.locals.get("dones", 0)))
        if self._since < train_freq.frequency:
            return True
        self._since = 0
        steps, self._steps = self._steps, 0
        if model.num_timesteps <= model.learning_starts:  # type: ignore[attr-defined]
            return True
        # As SAC: gradient_steps per rollout, or -1 for as many as the environment steps collected.
        updates = model.gradient_steps if model.gradient_steps >= 0 else steps  # type: ignore[attr-defined]
        for _ in range(int(updates)):
            self._update()
        return True

    def _update(self) -> None:
        model = self.model
        actor, critic = model.policy.actor, model.policy.critic  # type: ignore[attr-defined]
        batch = model.replay_buffer.sample(model.batch_size, env=model._vec_normalize_env)  # type: ignore[attr-defined]
        mean, log_std = actor.inner_params(batch.observations)
        u = mean + th.randn_like(mean) * log_std.exp()
        action = th.tanh(u)
        log_prob = gaussian_log_prob(u, mean, log_std) - tanh_log_det(u)
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self._target)).mean()
        self.alpha_optimizer.zero_grad()
        alpha_loss.backward()
        self.alpha_optimizer.step()
        alpha = self.log_alpha.detach().exp()
        for p in self._critic_only:
            p.requires_grad_(False)
        try:
            q = th.cat(critic(batch.observations, action), dim=1).min(dim=1).values
        finally:
            for p in self._critic_only:
                p.requires_grad_(True)
        loss = (alpha * log_prob - q).mean()
        actor.optimizer.zero_grad()
        loss.backward()
        actor.optimizer.step()
        self._updates += 1
        if self._updates % 1000 == 0:
            self.logger.record("train/inner_ent_coef", alpha.item())
            self.logger.record("train/inner_actor_loss", loss.item())
