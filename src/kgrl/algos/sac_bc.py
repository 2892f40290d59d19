"""SAC-BC: SAC (with HER where the env has goals) plus Nair et al.'s (2018) behaviour cloning with a
Q-filter, as the paper sets it in A.2.3 (``--algo sac --method rl+bc``).

- A demonstration buffer is collected once by running the knowledge, combined (KG1+KG2 on Fetch),
  acting at its means: 2e5 steps for Reach and 1e6 for PickAndPlace in the presets (``demo_steps``). It
  is cached on disk (``demo_cache``), so that every seed of an experiment reads the same one.
- Each gradient step also samples ``demo_batch_size`` (128) demonstrations. The actor's loss gains

      bc_coef * mean_i [ 1{Q(s_i, a_i) > Q(s_i, mu(s_i))} * || mu(s_i) - a_i ||^2 ],

  where ``mu(s)`` is the actor's mean action (``tanh`` of its Gaussian's mean: the loss acts on the
  mean only, the standard deviation gets no supervised signal), ``Q`` is the minimum over SAC's
  critics, and the indicator is Nair's Q-filter: a demonstration counts only where the critic rates
  it above the actor's own action. ``bc_coef`` is 1e-3 (A.2.3).
- HER relabels the agent's own transitions, as in plain SAC; the demonstrations are used as they were
  collected.

Nair et al. weight the RL objective and the BC loss with two coefficients (and sum the BC loss over
the demonstration batch); the paper gives one coefficient, 1e-3, which kgrl puts on the BC term's batch
mean. ``train`` is SAC's update written again (SB3's, term for term) with that term inside the actor's
loss, as sb3-contrib writes its algorithms; SB3 itself is unmodified.
"""

from __future__ import annotations

import warnings
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from kgrl.algos.base import DEFAULT_BC_COEF, KGRLAlgorithm, KnowledgeCloning
from kgrl.atomic import write_whole
from kgrl.errors import ConfigError, RunDirError
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.resolve import as_one, spec_names

DEFAULT_DEMO_BATCH = 128  # A.2.3
DEMO_FORMAT = 1  # bumped when a cached demonstration file can no longer be read


def q_filter(q_demo: th.Tensor, q_policy: th.Tensor) -> th.Tensor:
    """Nair's Q-filter: which demonstrations count, ``Q(s, a_demo) > Q(s, mu(s))``, as a bool ``(B,)``."""
    return (q_demo > q_policy).reshape(-1)


def demo_buffer(
    steps: int, observation_space: spaces.Space, action_space: spaces.Space, n_envs: int = 1
) -> ReplayBuffer:
    """An empty buffer for ``steps`` demonstration steps (a dict buffer for dict observations)."""
    buffer_class = DictReplayBuffer if isinstance(observation_space, spaces.Dict) else ReplayBuffer
    return buffer_class(steps, observation_space, action_space, device="cpu", n_envs=n_envs)


def collect_demos(
    knowledge: Knowledge,
    env: VecEnv,
    steps: int,
    scale_action: Callable[[np.ndarray], np.ndarray],
    seed: int | None = None,
    progress: bool = False,
) -> ReplayBuffer:
    """Run ``knowledge`` at its means in ``env`` for ``steps`` steps; its transitions in a replay buffer.

    :param scale_action: env-unit actions to the [-1, 1] the buffer stores (the policy's ``scale_action``).
    :param seed: reseed the env before its first reset (None: as it was made).
    """
    from kgrl.policies.knowledge_only import KnowledgePolicy

    acting = KnowledgePolicy(env.observation_space, env.action_space, knowledge=[knowledge])
    from tqdm import tqdm

    buffer = demo_buffer(steps, env.observation_space, env.action_space, env.num_envs)
    if seed is not None:
        env.seed(seed)
    obs = env.reset()
    with tqdm(total=steps, desc="demonstrations", unit="step", disable=not progress) as bar:
        for _ in range(0, steps, env.num_envs):
            action, _ = acting.predict(obs, deterministic=True)
            new_obs, rewards, dones, infos = env.step(action)
            next_obs = _with_terminal(new_obs, dones, infos)
            buffer.add(obs, next_obs, scale_action(action), rewards, dones, infos)  # type: ignore[arg-type]
            obs = new_obs
            bar.update(env.num_envs)
    return buffer


def _with_terminal(new_obs: Any, dones: np.ndarray, infos: list[dict]) -> Any:
    """The next observations, with the real last one where an episode ended (the env has reset)."""
    ended = [i for i, d in enumerate(dones) if d and "terminal_observation" in infos[i]]
    if not ended:
        return new_obs
    if isinstance(new_obs, dict):
        out = {k: v.copy() for k, v in new_obs.items()}
        for i in ended:
            for k in out:
                out[k][i] = infos[i]["terminal_observation"][k]
        return out
    out = new_obs.copy()
    for i in ended:
        out[i] = infos[i]["terminal_observation"]
    return out


_BUFFER_ARRAYS = ("actions", "rewards", "dones", "timeouts")


def save_demos(buffer: ReplayBuffer, path: Path, meta: dict[str, Any]) -> None:
    """Write a demonstration buffer as ``.npz`` (whole: to a temporary file, then renamed)."""
    arrays: dict[str, np.ndarray] = {name: getattr(buffer, name) for name in _BUFFER_ARRAYS}
    for prefix in ("observations", "next_observations"):
        value = getattr(buffer, prefix)
        if isinstance(value, dict):
            arrays.update({f"{prefix}/{k}": v for k, v in value.items()})
        else:
            arrays[prefix] = value
    arrays["_meta"] = np.array([repr(sorted({**meta, "format": DEMO_FORMAT}.items()))])
    path.parent.mkdir(parents=True, exist_ok=True)
    write_whole(path, lambda f: np.savez(f, **arrays))


def load_demos(buffer: ReplayBuffer, path: Path, meta: dict[str, Any]) -> ReplayBuffer:
    """Fill ``buffer`` (the right size and spaces) from a file written by :func:`save_demos`."""
    expected = repr(sorted({**meta, "format": DEMO_FORMAT}.items()))
    try:
        with np.load(path) as data:
            saved = str(data["_meta"][0])
            if saved == expected:
                _fill(buffer, data)
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise RunDirError(
            f"demonstration file '{path}' cannot be read ({type(e).__name__}: {e}); delete it to collect again"
        ) from e
    if saved != expected:
        raise RunDirError(f"demonstration file '{path}' was collected otherwise ({saved}); delete it to collect again")
    buffer.full, buffer.pos = True, 0
    return buffer


def _fill(buffer: ReplayBuffer, data: Any) -> None:
    """Copy a saved demonstration file's arrays into ``buffer`` (shapes must match)."""
    for name in _BUFFER_ARRAYS:
        getattr(buffer, name)[...] = data[name]
    for prefix in ("observations", "next_observations"):
        value = getattr(buffer, prefix)
        if isinstance(value, dict):
            for k in value:
                value[k][...] = data[f"{prefix}/{k}"]
        else:
            value[...] = data[prefix]


class SACBC(KGRLAlgorithm, KnowledgeCloning, SAC):
    """SB3's ``SAC`` plus Nair et al.'s Q-filtered behaviour cloning on demonstrations of the knowledge.

    Takes every argument of ``SAC`` (HER included) and:

    :param bc_knowledge: the knowledge that demonstrates, combined in order (Gaussian knowledge).
    :param bc_coef: the BC term's coefficient (A.2.3: 1e-3).
    :param demo_steps: demonstration steps to collect (A.2.3: 2e5 for Reach, 1e6 for PickAndPlace).
    :param demo_batch_size: demonstrations per gradient step (A.2.3: 128).
    :param demo_cache: an ``.npz`` file: read if it is there (collected with the same settings), else
        written after collecting. None collects every time.
    :param demo_env: the env the knowledge demonstrates in (a function returning a VecEnv, or a VecEnv),
        apart from the training env so that its episodes are untouched; None: ``gym.make`` of the
        training env's id.
    """

    kgrl_algo = "sac_bc"

    def __init__(
        self,
        policy: Any,
        env: Any,
        *args: Any,
        bc_knowledge: Sequence[str | Knowledge] = (),
        bc_coef: float = DEFAULT_BC_COEF,
        demo_steps: int = 200_000,
        demo_batch_size: int = DEFAULT_DEMO_BATCH,
        demo_cache: str | Path | None = None,
        demo_env: Callable[[], VecEnv] | VecEnv | None = None,
        **kwargs: Any,
    ):
        self.bc_knowledge = spec_names(bc_knowledge)
        self.bc_coef = float(bc_coef)
        self.demo_steps = int(demo_steps)
        self.demo_batch_size = int(demo_batch_size)
        self.demo_cache = None if demo_cache is None else str(demo_cache)
        self.demo_env = demo_env
        self.demo_buffer: ReplayBuffer | None = None
        super().__init__(policy, env, *args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._bc = as_one(self.bc_knowledge)
        if self._bc.kind != "gaussian":
            raise ConfigError(f"SAC-BC clones continuous (gaussian) knowledge; '{self._bc.name}' is {self._bc.kind}")
        if self.demo_steps < self.demo_batch_size:
            raise ConfigError(
                f"demo_steps ({self.demo_steps}) must be at least demo_batch_size ({self.demo_batch_size})"
            )

    def _excluded_save_params(self) -> list[str]:
        # The demonstrations are rebuilt (from the cache) when training goes on; the env is not saved.
        return [*super()._excluded_save_params(), "_bc", "demo_buffer", "demo_env"]

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        if self.demo_buffer is None:
            self.demo_buffer = self.demonstrations(progress=progress_bar)
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def demonstrations(self, progress: bool = True) -> ReplayBuffer:
        """The demonstration buffer: read from ``demo_cache`` if it is there, else collected (and cached)."""
        meta = {"knowledge": self._bc.name, "steps": self.demo_steps, "seed": 0}
        assert self.env is not None
        if self.demo_cache is not None and Path(self.demo_cache).is_file():
            empty = demo_buffer(self.demo_steps, self.observation_space, self.action_space)
            empty.device = self.device
            return load_demos(empty, Path(self.demo_cache), meta)
        env = self.demo_env() if callable(self.demo_env) else self.demo_env
        made_here = env is None
        if env is None:
            import gymnasium as gym
            from stable_baselines3.common.vec_env import DummyVecEnv

            spec = self.env.get_attr("spec")[0]
            env = DummyVecEnv([lambda: gym.make(spec.id)])
        try:
            if env.observation_space != self.observation_space or env.action_space != self.action_space:
                raise ConfigError(
                    f"the demonstration env's spaces ({env.observation_space}, {env.action_space}) are not the "
                    f"model's ({self.observation_space}, {self.action_space}); give demo_env an env like the "
                    "training env"
                )
            buffer = collect_demos(
                self._bc,
                env,
                self.demo_steps,
                self.policy.scale_action,
                seed=0 if made_here else None,
                progress=progress,
            )
        finally:
            if made_here or callable(self.demo_env):
                env.close()
        buffer.device = self.device
        if self.demo_cache is not None:
            save_demos(buffer, Path(self.demo_cache), meta)
        return buffer

    def bc_loss(self, demo: ReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        """The Q-filtered BC loss on a demonstration batch (before ``bc_coef``) and which rows counted."""
        mean_actions, _, _ = self.actor.get_action_dist_params(demo.observations)
        mu = th.tanh(mean_actions)  # the actor's mean action, in the buffer's [-1, 1]
        with th.no_grad():
            q_demo = th.cat(self.critic(demo.observations, demo.actions), dim=1).min(dim=1).values
            q_mu = th.cat(self.critic(demo.observations, mu), dim=1).min(dim=1).values
        keep = q_filter(q_demo, q_mu)
        errors = ((mu - demo.actions) ** 2).sum(dim=-1)
        return (errors * keep.to(errors.dtype)).mean(), keep

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's update with the BC term in the actor's loss.

        Long on purpose: SB3's ``SAC.train`` computes the actor's loss inside its loop with no hook, so this
        is that loop in SB3's order (``stable_baselines3/sac/sac.py``), the BC term added where the loss is."""
        if self.demo_buffer is None:
            warnings.warn("SACBC.train before learn(): collecting the demonstrations now", stacklevel=2)
            self.demo_buffer = self.demonstrations()
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        logs: dict[str, list[float]] = {k: [] for k in ("ent_coef", "ent_coef_loss", "actor", "critic", "bc", "kept")}
        for step in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()  # log_std may have changed since the last step
            actions_pi, log_prob = self.actor.action_log_prob(batch.observations)
            log_prob = log_prob.reshape(-1, 1)
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
                logs["ent_coef_loss"].append(ent_coef_loss.item())
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            logs["ent_coef"].append(ent_coef.item())

            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(batch.next_observations)
                next_q = (
                    th.cat(self.critic_target(batch.next_observations, next_actions), dim=1)
                    .min(dim=1, keepdim=True)
                    .values
                )
                next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
                target_q = batch.rewards + (1 - batch.dones) * discounts * next_q
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in self.critic(batch.observations, batch.actions))
            logs["critic"].append(float(critic_loss.item()))  # type: ignore[union-attr]
            self.critic.optimizer.zero_grad()
            critic_loss.backward()  # type: ignore[union-attr]
            self.critic.optimizer.step()

            min_q_pi = th.cat(self.critic(batch.observations, actions_pi), dim=1).min(dim=1, keepdim=True).values
            actor_loss = (ent_coef * log_prob - min_q_pi).mean()
            demo = self.demo_buffer.sample(self.demo_batch_size, env=self._vec_normalize_env)
            bc_loss, kept = self.bc_loss(demo)
            logs["actor"].append(actor_loss.item())
            logs["bc"].append(bc_loss.item())
            logs["kept"].append(float(kept.float().mean()))
            self.actor.optimizer.zero_grad()
            (actor_loss + self.bc_coef * bc_loss).backward()
            self.actor.optimizer.step()

            if step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(logs["ent_coef"]))
        self.logger.record("train/actor_loss", np.mean(logs["actor"]))
        self.logger.record("train/critic_loss", np.mean(logs["critic"]))
        self.logger.record("train/bc_loss", np.mean(logs["bc"]))
        self.logger.record("train/bc_kept", np.mean(logs["kept"]))
        if logs["ent_coef_loss"]:
            self.logger.record("train/ent_coef_loss", np.mean(logs["ent_coef_loss"]))
