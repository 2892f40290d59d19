"""Double-buffered rollouts: the policy acts on one slice of envs while the other slices step.

SB3's ``OnPolicyAlgorithm.collect_rollouts`` steps every env, then runs the policy on every observation, then
steps again: on a machine of a few cores the env workers wait while the policy runs, and the policy's core waits
while they step. Sample Factory's double-buffered sampling (Petrenko et al., ICML 2020) and EnvPool's
asynchronous mode overlap the two by splitting the envs. Here the envs are the slices of a pipelined
:class:`~kgrl.envs.shm_vec_env.SharedMemoryVecEnv`, each stepped by a worker process; at each step this process
takes slice ``w``'s last step, computes its actions and sends them, then goes on to slice ``w + 1``, so that the
policy's forward pass on one slice runs while the other slices step.

PPO's semantics are unchanged: the parameters do not move within a rollout, so each action comes from the same
policy as in SB3's loop; the rollout buffer receives each step's transitions of every env in env order, with
SB3's time-limit bootstrap; the callbacks see each step once every env has made it. What differs is the order
in which the policy draws its random actions (slice by slice, not all envs at once), so a run is deterministic
for its seed but not the same run as the sequential one (``vec_env: shm``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.utils import obs_as_tensor

from kgrl.envs.shm_vec_env import SharedMemoryVecEnv


def can_double_buffer(algo: OnPolicyAlgorithm, env: Any) -> bool:
    """Whether ``env`` is a pipelined shared-memory vec env of several slices (gSDE's noise is drawn for all
    envs at once, so it keeps SB3's loop)."""
    return isinstance(env, SharedMemoryVecEnv) and env.pipelined and not algo.use_sde  # pipelined: 2 slices or more


def _rows(obs: Any, start: int, size: int) -> Any:
    if isinstance(obs, dict):
        return {k: v[start : start + size] for k, v in obs.items()}
    return obs[start : start + size]


def _joined(parts: list[Any]) -> Any:
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


class _Acted:
    """What the policy gave one slice at one step: SB3's actions, the env's (clipped) ones, values, log-probs."""

    def __init__(self, algo: OnPolicyAlgorithm, obs: Any):
        with th.no_grad():
            actions, self.values, self.log_probs = algo.policy(obs_as_tensor(obs, algo.device))
        self.actions = actions.cpu().numpy()
        self.clipped = self.actions
        if isinstance(algo.action_space, spaces.Box):  # as SB3's collect_rollouts
            if algo.policy.squash_output:
                self.clipped = algo.policy.unscale_action(self.actions)
            else:
                self.clipped = np.clip(self.actions, algo.action_space.low, algo.action_space.high)


def collect_double_buffered(
    algo: OnPolicyAlgorithm,
    env: SharedMemoryVecEnv,
    callback: BaseCallback,
    rollout_buffer: RolloutBuffer,
    n_rollout_steps: int,
    bootstrap_truncated: bool = True,
) -> bool:
    """SB3's ``collect_rollouts`` with the envs' slices stepping while the policy acts on another (see the
    module). ``bootstrap_truncated``: SB3's value bootstrap of time-limit ends (False: an end is an end)."""
    assert algo._last_obs is not None, "No previous observation was provided"
    algo.policy.set_training_mode(False)
    rollout_buffer.reset()
    callback.on_rollout_start()
    slices = env.slices
    obs = [_rows(algo._last_obs, s, n) for s, n in slices]  # each slice's observations now
    acted: list[_Acted | None] = [None] * len(slices)
    steps: list[Any] = [None] * len(slices)  # each slice's last step: (obs, rewards, dones, infos)
    last = len(slices) - 1
    for t in range(n_rollout_steps + 1):
        before = list(acted)  # step t-1's, which the last slice's wait completes
        for w in range(len(slices)):
            if t > 0:  # slice w's step t-1, sent one pass ago: it stepped while the slices before it acted
                steps[w] = env.step_slice_wait(w)
                obs[w] = steps[w][0]
            if t > 0 and w == last and not _record(algo, callback, rollout_buffer, before, steps, bootstrap_truncated):
                _drain(env, range(w) if t < n_rollout_steps else ())  # slices sent step t already
                return False
            if t < n_rollout_steps:
                act = acted[w] = _Acted(algo, obs[w])
                env.step_slice_async(w, act.clipped)
    new_obs, dones = algo._last_obs, algo._last_episode_starts
    with th.no_grad():
        values = algo.policy.predict_values(obs_as_tensor(new_obs, algo.device))
    assert dones is not None  # the rollout's last step set it
    rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
    callback.update_locals({"values": values, "dones": dones, "new_obs": new_obs})
    callback.on_rollout_end()
    return True


def _drain(env: SharedMemoryVecEnv, slices: Any) -> None:
    """Take the steps in flight of ``slices``, which a stopped rollout does not record."""
    for w in slices:
        env.step_slice_wait(w)


def _record(
    algo: OnPolicyAlgorithm,
    callback: BaseCallback,
    rollout_buffer: RolloutBuffer,
    acted: list[_Acted | None],
    steps: list[Any],
    bootstrap_truncated: bool,
) -> bool:
    """One step of every env, in env order, as SB3's loop records it once ``env.step`` returns; False where a
    callback stops the training."""
    parts = [a for a in acted if a is not None]
    new_obs = _joined([s[0] for s in steps])
    rewards = np.concatenate([s[1] for s in steps])
    dones = np.concatenate([s[2] for s in steps])
    infos = [info for s in steps for info in s[3]]
    actions = np.concatenate([a.actions for a in parts])
    values = th.cat([a.values for a in parts])
    log_probs = th.cat([a.log_probs for a in parts])
    algo.num_timesteps += len(dones)
    if not bootstrap_truncated:  # torch-ac's end: what TruncationAsTermination does to SB3's loop
        for info in infos:
            info.pop("TimeLimit.truncated", None)
    callback.update_locals(
        {"new_obs": new_obs, "rewards": rewards, "dones": dones, "infos": infos, "actions": actions, "values": values}
    )
    if not callback.on_step():
        return False
    algo._update_info_buffer(infos, dones)
    if isinstance(algo.action_space, spaces.Discrete):
        actions = actions.reshape(-1, 1)
    for idx, done in enumerate(dones):  # SB3's bootstrap of a time-limit end (its GitHub issue #633)
        info = infos[idx]
        if done and info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
            terminal_obs = algo.policy.obs_to_tensor(info["terminal_observation"])[0]
            with th.no_grad():
                terminal_value = algo.policy.predict_values(terminal_obs)[0]
            rewards[idx] += algo.gamma * terminal_value
    rollout_buffer.add(algo._last_obs, actions, rewards, algo._last_episode_starts, values, log_probs)  # type: ignore[arg-type]
    algo._last_obs = new_obs
    algo._last_episode_starts = dones
    return True
