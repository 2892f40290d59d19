"""``InnerPolicySAC``: SAC-KGRL whose inner policy is also trained as a SAC actor of its own.

In the mixture of eq. 4 the inner policy only gets a gradient on the samples where it is the component
chosen, so while the agent follows its knowledge the inner policy barely learns; when the attention
later moves to it, it starts from scratch. This algorithm is
SB3's ``SAC`` with one more step after each of SAC's gradient steps: the SAC actor loss of the inner
policy alone,

    alpha_in * log pi_in(a | s) - min_k Q_k(s, a),    a ~ pi_in(. | s),

on a fresh replay batch (HER-relabelled where the buffer does that), against SAC's current critics. The
inner policy has its own entropy temperature ``alpha_in``, tuned as SAC tunes its own, because the
mixture's temperature collapses while a fixed-variance knowledge is followed. The attention, the keys
and the critics are not moved by this step.

The handover (``handover_episodes > 0``; the SAC presets use 0.2) keeps the knowledge acting until
the inner policy has shown, over whole episodes, that it can act alone. A fraction of the training
episodes is run greedily by the inner policy alone, as many greedily by the knowledge alone (while the
handover is closed), and the inner policy acts only once its last ``handover_window`` episodes average at
least the knowledge's last ``handover_window`` returns. The critic cannot decide this: it scores one step at
a time, and can rate the inner policy's actions higher while the inner policy alone still fails whole
episodes. The losses are SAC's and the inner step's either way; the handover gates only which component acts
(:meth:`kgrl.policies.sac.KGRLActor.leave_out_when_acting` and ``acting_rows``).

This is kgrl's addition, not the paper's method: plain ``SAC`` with ``KGRLSACPolicy`` is the paper's.
It is built as sb3-contrib builds its algorithms (a subclass whose ``train`` adds to SAC's), with SB3
itself unmodified.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

from kgrl.algos.base import KGRLAlgorithm
from kgrl.errors import ConfigError
from kgrl.policies.sac import MEASURE_INNER, MEASURE_KNOWLEDGE, TRAIN, KGRLActor, KGRLSACPolicy, target_entropy_value


class InnerPolicySAC(KGRLAlgorithm, SAC):
    """SAC whose KGRL actor's inner policy also takes a SAC actor step of its own on every update.

    Takes every argument of SB3's ``SAC``; the policy must be :class:`~kgrl.policies.sac.KGRLSACPolicy`.
    Its schedule is SAC's: each call of :meth:`train` runs SAC's ``gradient_steps`` updates, then as
    many inner-policy steps, each on its own batch of ``batch_size``. Saved and loaded models keep the
    inner temperature and its optimizer (:meth:`_get_torch_save_params`).

    :param inner_target_entropy: the inner policy's target entropy; ``"auto"`` is ``-dim(A)``, SAC's
        default for its own temperature.
    :param inner_ent_coef_init: the inner temperature's initial value.
    :param handover_episodes: the fraction of episodes, each, that measure the inner policy alone and
        the knowledge alone; 0 (the default here): no measurement episodes, and every component may act.
    :param handover_window: how many of the newest measured episodes of each kind are compared.
    :param inner_batch: ``"fresh"`` (the default): each inner step draws a replay batch of its own;
        ``"shared"``: it takes the batch SAC's gradient step of the same index drew (one replay sample
        per update instead of two, HER's relabelling included). The losses are the same functions; the
        inner step then sees SAC's batch rather than an independent one, so a run differs from a fresh one.
    :param shared_temperature: SAC's temperature is the inner step's: after the inner steps, SAC's
        log-temperature is set to the inner one, so every SAC loss uses the temperature that keeps the inner
        policy's entropy at its target on the replay batches, unweighted. SAC's own tuning still runs, and is
        overwritten. Why: with ``entropy_of="inner"`` SAC tunes its temperature on the inner policy's
        entropy weighted by its attention weight, and Adam normalises a gradient's scale away, so where that
        weight is small but not zero the temperature still moves at Adam's full rate, in whichever direction
        the inner entropy is off its target there. Needs ``ent_coef="auto"``.
    """

    kgrl_algo = "sac_inner"

    def __init__(
        self,
        policy: str | type[KGRLSACPolicy],
        env: Any,
        *args: Any,
        inner_target_entropy: str | float = "auto",
        inner_ent_coef_init: float = 1.0,
        handover_episodes: float = 0.0,
        handover_window: int = 10,
        inner_batch: str = "fresh",
        shared_temperature: bool = False,
        **kwargs: Any,
    ):
        if inner_batch not in ("fresh", "shared"):
            raise ConfigError(f"inner_batch must be 'fresh' or 'shared', got {inner_batch!r}")
        if not 0.0 <= handover_episodes < 0.5:
            raise ConfigError(f"handover_episodes is a fraction of episodes in [0, 0.5), got {handover_episodes}")
        if handover_window < 1:
            raise ConfigError(f"handover_window must be at least 1 episode, got {handover_window}")
        self.inner_target_entropy = inner_target_entropy
        self.inner_ent_coef_init = inner_ent_coef_init
        self.handover_episodes = handover_episodes
        self.handover_window = handover_window
        self.inner_batch = inner_batch
        self.shared_temperature = shared_temperature
        super().__init__(policy, env, *args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, KGRLSACPolicy):
            raise ConfigError(
                f"InnerPolicySAC trains the inner policy of kgrl's KGRLSACPolicy, not of {type(self.policy).__name__}; "
                "use KGRLSACPolicy, or plain SAC for a policy without knowledge"
            )
        if self.handover_episodes > 0 and not self.policy.knowledge_names:
            raise ConfigError(
                "the handover compares the inner policy with the knowledge, and this policy has none: "
                "give it knowledge, or handover_episodes=0"
            )
        if getattr(self, "shared_temperature", False) and self.log_ent_coef is None:
            raise ConfigError(
                f"shared_temperature sets SAC's learned temperature to the inner one; SAC's ent_coef is "
                f"{self.ent_coef!r}, not learned: use ent_coef='auto', or shared_temperature=False"
            )
        dim = int(np.prod(self.action_space.shape))  # type: ignore[arg-type]
        self._inner_target = target_entropy_value(self.inner_target_entropy, self.action_space)  # type: ignore[arg-type]
        init = float(np.log(self.inner_ent_coef_init))
        self.inner_log_ent_coef = th.full((1,), init, device=self.device).requires_grad_(True)
        self.inner_ent_coef_optimizer = th.optim.Adam([self.inner_log_ent_coef], lr=self.lr_schedule(1))
        self._inner_dist = SquashedDiagGaussianDistribution(dim)
        if not hasattr(self, "handover_open"):  # a loaded model keeps its own
            self.handover_open = self.handover_episodes == 0
            self._handover_returns: dict[str, list[float]] = {"inner": [], "knowledge": []}
            self._handover_rng = np.random.default_rng(self.seed)
        if getattr(self, "_episode_kinds", np.zeros(0)).shape != (self.n_envs,):  # new, or loaded with other envs
            self._episode_kinds = np.full(self.n_envs, TRAIN, dtype=np.int64)
            self._episode_return = np.zeros(self.n_envs)
            self._episode_counted = np.zeros(self.n_envs, dtype=bool)
        self._sync_handover()

    @property
    def kgrl_actor(self) -> KGRLActor:
        """SAC's actor, as the policy this algorithm requires builds it (SB3 types it as its own ``Actor``)."""
        actor = self.actor
        if not isinstance(actor, KGRLActor):
            raise TypeError(f"InnerPolicySAC needs KGRLSACPolicy's actor, got {type(actor).__name__}")
        return actor

    @property
    def _buffer(self) -> ReplayBuffer:
        """The replay buffer, which SB3 types as optional until ``_setup_model`` makes it."""
        if self.replay_buffer is None:
            raise RuntimeError("the replay buffer is made by _setup_model, which has not run")
        return self.replay_buffer

    @property
    def handover_returns(self) -> dict[str, list[float]]:
        """The greedy returns that decide the handover, a copy: the last ``handover_window`` measured episodes
        of each kind (``"inner"``: the inner policy alone, ``"knowledge"``: the mixture), oldest first."""
        return {kind: list(returns) for kind, returns in self._handover_returns.items()}

    def _sync_handover(self) -> None:
        """The actor acts without the inner policy while the handover is closed."""
        self.kgrl_actor.leave_out_when_acting(() if self.handover_open else ("inner",))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_inner_dist"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "inner_ent_coef_optimizer"], [*variables, "inner_log_ent_coef"]

    # -- handover: the knowledge acts until the inner policy alone scores as well -----------------------
    def _episodes_restarted(self) -> None:
        # e.g. a resumed run whose env state could not be saved: no partial return carries over
        self._episode_return[:] = 0.0
        self._episode_counted[:] = self.num_timesteps >= self.learning_starts

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1) -> Any:
        if self.handover_episodes == 0:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        with self.kgrl_actor.acting_rows(*self._episode_acting()):
            return super()._sample_action(learning_starts, action_noise, n_envs)

    def _episode_acting(self) -> tuple[np.ndarray, np.ndarray]:
        """``(may_act (n_envs, 1 + n), greedy (n_envs,))`` of each env's episode: a training episode acts with
        the components the handover allows, a measurement episode greedily with the inner policy alone or
        with the knowledge alone."""
        kinds = self._episode_kinds
        n_knowledge = len(self.policy.knowledge_names)  # type: ignore[union-attr]
        inner_may_act = "inner" not in self.kgrl_actor.acting_left_out
        inner = np.where(kinds == TRAIN, inner_may_act, kinds == MEASURE_INNER)
        knowledge = np.repeat((kinds != MEASURE_INNER)[:, None], n_knowledge, axis=1)
        return np.concatenate([inner[:, None], knowledge], axis=1), kinds != TRAIN

    def _store_transition(
        self, replay_buffer: Any, buffer_action: Any, new_obs: Any, reward: Any, dones: Any, infos: Any
    ) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        if self.handover_episodes > 0:
            self._track_handover(np.asarray(reward, dtype=float), np.asarray(dones, dtype=bool))

    def _track_handover(self, reward: np.ndarray, dones: np.ndarray) -> None:
        """Count each finished measurement episode's return for its kind, choose the next episode's kind,
        and open the handover once the inner policy's last ``handover_window`` greedy episodes score on
        average at least as well as the knowledge's (measured while it was closed)."""
        self._episode_return += reward
        for i in np.flatnonzero(dones):
            kind = int(self._episode_kinds[i])
            if self._episode_counted[i] and kind != TRAIN:  # it ran wholly after the random warm-up
                returns = self._handover_returns["inner" if kind == MEASURE_INNER else "knowledge"]
                returns.append(float(self._episode_return[i]))
                del returns[: -self.handover_window]
            self._episode_return[i] = 0.0
            self._episode_counted[i] = self.num_timesteps >= self.learning_starts
            u = self._handover_rng.random()
            if u < self.handover_episodes:
                self._episode_kinds[i] = MEASURE_INNER
            elif u < 2 * self.handover_episodes and not self.handover_open:
                self._episode_kinds[i] = MEASURE_KNOWLEDGE
            else:
                self._episode_kinds[i] = TRAIN
        inner, knowledge = self._handover_returns["inner"], self._handover_returns["knowledge"]
        if len(inner) == self.handover_window and len(knowledge) == self.handover_window:
            self.handover_open = bool(np.mean(inner) >= np.mean(knowledge))
            self._sync_handover()
        if dones.any():
            self.logger.record("rollout/handover_open", int(self.handover_open))
            for kind, returns in self._handover_returns.items():
                if returns:
                    self.logger.record(f"rollout/handover_{kind}_return", float(np.mean(returns)))

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        with self._sac_batches() as batches:
            super().train(gradient_steps, batch_size)
        self._update_learning_rate([self.inner_ent_coef_optimizer])
        losses, coefs = [], []
        for i in range(gradient_steps):
            loss, coef = self.inner_step(batch_size, batches[i] if batches else None)
            losses.append(loss)
            coefs.append(coef)
        if gradient_steps > 0 and getattr(self, "shared_temperature", False):  # models saved before it: off
            with th.no_grad():
                self.log_ent_coef.copy_(self.inner_log_ent_coef)  # type: ignore[union-attr]
        if gradient_steps > 0:
            self.logger.record("train/inner_actor_loss", float(np.mean(losses)))
            self.logger.record("train/inner_ent_coef", float(np.mean(coefs)))

    @contextlib.contextmanager
    def _sac_batches(self) -> Iterator[list[Any]]:
        """With ``inner_batch="shared"``, the replay batches SAC's own updates draw, recorded as they are
        drawn; else an empty list: each inner step draws its own.

        SAC's ``train`` draws its batches inside its loop and hands them to no one, so, for the block, the
        buffer's ``sample`` is wrapped by one that records what it returns, then put back as it was. Taking
        the batches from SAC itself would mean a copy of SB3's ``SAC.train``.
        """
        batches: list[Any] = []
        if self.inner_batch != "shared":
            yield batches
            return
        buffer = self._buffer
        own = vars(buffer).get("sample")  # an instance's own sample, if someone set one
        sample = buffer.sample

        def recorded(*args: Any, **kwargs: Any) -> Any:
            batches.append(sample(*args, **kwargs))
            return batches[-1]

        buffer.sample = recorded  # type: ignore[method-assign]
        try:
            yield batches
        finally:
            if own is not None:
                buffer.sample = own  # type: ignore[method-assign]
            else:
                del buffer.sample

    def inner_step(self, batch_size: int, batch: Any = None) -> tuple[float, float]:
        """One SAC actor step of the inner policy alone on ``batch`` (None: a fresh replay batch).

        :return: the inner actor loss and the inner temperature it used.
        """
        actor, critic = self.kgrl_actor, self.critic
        if batch is None:
            batch = self._buffer.sample(batch_size, env=self._vec_normalize_env)
        mean, log_std = actor.inner_params(batch.observations)
        # SB3's own squashed Gaussian, as SB3's SAC actor scores its actions.
        actions, log_prob = self._inner_dist.log_prob_from_params(mean, log_std)

        # The temperature, as SAC tunes its own (the log-probability detached).
        coef_loss = -(self.inner_log_ent_coef * (log_prob.detach() + self._inner_target)).mean()
        self.inner_ent_coef_optimizer.zero_grad()
        coef_loss.backward()
        self.inner_ent_coef_optimizer.step()
        alpha = self.inner_log_ent_coef.detach().exp()

        q_values = th.cat(critic(batch.observations, actions), dim=1)
        min_q, _ = th.min(q_values, dim=1)
        loss = (alpha * log_prob - min_q).mean()
        # Gradients for the actor's parameters only: the critics (and whatever gradient SAC's own step
        # left on them) are not touched, and a features extractor shared with the actor still learns.
        params = [p for p in actor.parameters() if p.requires_grad]
        grads = th.autograd.grad(loss, params, allow_unused=True)
        for p, g in zip(params, grads):
            p.grad = g  # None for the attention and the keys, which the inner policy does not use
        actor.optimizer.step()
        return float(loss.item()), float(alpha.item())
