"""PPO for KGRL policies with each knowledge computed once per collected state (issue 12).

SB3's PPO calls the policy's ``evaluate_actions`` on every minibatch of every epoch, so a KGRL policy
calls its knowledge ``n_epochs`` times (4 in the paper's setting) on each collected state, and once
more while acting. The knowledge reads no learned parameter, so its outputs on a state do not change
between epochs: :class:`KnowledgeRolloutBuffer` computes them once per rollout, for every state of the
buffer in a few large batches, and hands each minibatch's rows to the policy's head
(:meth:`~kgrl.policies.core.KGRLHead.cache_outputs`), which uses them for that minibatch's observation
object only. Everything else is SB3's ``PPO``, unchanged: only ``_setup_model`` is extended, to give the
buffer the head.

Exact: the same functions of the same states, so a rule gives the same bits as it would again in the
minibatch; a knowledge that is itself a network (an exported agent) may differ in the last bit where
its matrix products round differently for another batch size (as they already do between PPO's epochs,
which draw other minibatches).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer

CHUNK = 4096  # states per knowledge call when the buffer computes its outputs


def _rows(outputs: Any, index: th.Tensor) -> Any:
    if isinstance(outputs, tuple):
        return tuple(o[index] for o in outputs)
    return outputs[index]


def _cat(parts: list[Any]) -> Any:
    if isinstance(parts[0], tuple):
        return tuple(th.cat([p[i] for p in parts]) for i in range(len(parts[0])))
    return th.cat(parts)


class _KnowledgeOnce:
    """What the two buffers share: the outputs of every stored state, computed at the first minibatch."""

    head: Any = None  # the policy's KGRLHead, given by KGRLPPO
    observations: Any
    buffer_size: int
    n_envs: int
    device: th.device

    def reset(self) -> None:
        super().reset()  # type: ignore[misc]
        self._outputs = None
        if self.head is not None:
            self.head.cache_outputs(None)

    def _obs_rows(self, start: int, stop: int) -> Any:
        raise NotImplementedError

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> Any:
        samples = super()._get_samples(batch_inds, env)  # type: ignore[misc]
        self._hand_over(samples.observations, batch_inds)
        return samples

    def _hand_over(self, observations: Any, batch_inds: np.ndarray) -> None:
        if self.head is None or not self.head.knowledge:
            return
        if self._outputs is None:
            n = self.buffer_size * self.n_envs
            with th.no_grad():
                self._outputs = _cat(
                    [self.head.knowledge_outputs(self._obs_rows(i, min(i + CHUNK, n))) for i in range(0, n, CHUNK)]
                )
        index = th.as_tensor(batch_inds, device=self.device)
        self.head.cache_outputs(observations, _rows(self._outputs, index))


class KnowledgeRolloutBuffer(_KnowledgeOnce, RolloutBuffer):
    """SB3's ``RolloutBuffer`` that also computes the knowledge's outputs once per stored state."""

    def _obs_rows(self, start: int, stop: int) -> th.Tensor:
        return self.to_torch(self.observations[start:stop])  # flattened by get() before any minibatch


class DictKnowledgeRolloutBuffer(_KnowledgeOnce, DictRolloutBuffer):
    """The same for dict observations (SB3's ``DictRolloutBuffer``)."""

    def _obs_rows(self, start: int, stop: int) -> dict[str, th.Tensor]:
        return {k: self.to_torch(v[start:stop]) for k, v in self.observations.items()}


class KGRLPPO(PPO):
    """SB3's ``PPO`` whose rollout buffer computes each knowledge once per collected state (see the
    module). Takes every argument of ``PPO``; with a policy that has no knowledge head (method ``rl``)
    it is plain PPO."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.kgrl_algo = "ppo_kgrl"  # saved with the model: kgrl.load finds the class by it
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        if self.rollout_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.rollout_buffer_class = DictKnowledgeRolloutBuffer if dict_obs else KnowledgeRolloutBuffer
        super()._setup_model()
        if isinstance(self.rollout_buffer, _KnowledgeOnce):
            self.rollout_buffer.head = getattr(self.policy, "kgrl", None)
