"""PPO for KGRL policies with each knowledge computed once per collected state.

SB3's PPO calls the policy's ``evaluate_actions`` on every minibatch of every epoch, so a KGRL policy
calls its knowledge ``n_epochs`` times (4 in the paper's setting) on each collected state, and once
more while acting. The knowledge reads no learned parameter, so its outputs on a state do not change
between epochs: :class:`KnowledgeRolloutBuffer` computes them once per rollout, for every state of the
buffer in a few large batches, and hands each minibatch's rows to the policy's head
(:meth:`~kgrl.policies.core.KGRLHead.cache_outputs`), which uses them for that minibatch's observation
object only: SB3's ``PPO.train`` passes ``evaluate_actions`` the observations and the actions and nothing
else, so the observations object is the one thing that carries the rows to the head without a copy of
SB3's training loop. Everything else is SB3's ``PPO``: ``_setup_model`` is extended, to give the
buffer the head, and ``collect_rollouts``, to collect in inference mode (and, as an option, compiled).

Exact: the same functions of the same states, so a rule gives the same bits as it would again in the
minibatch; a knowledge that is itself a network (an exported agent) may differ in the last bit where
its matrix products round differently for another batch size (as they already do between PPO's epochs,
which draw other minibatches).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer

from kgrl.algos.base import KGRLAlgorithm
from kgrl.algos.ppo_update import PPOUpdate
from kgrl.policies.core import GaussianComponents, HeadOutputs, KGRLHead, KnowledgeSetMixin

CHUNK = 4096  # states per knowledge call when the buffer computes its outputs


def _rows(outputs: HeadOutputs, index: th.Tensor) -> HeadOutputs:
    if isinstance(outputs, GaussianComponents):
        return outputs.rows(index)
    return outputs[index]


def _cat(parts: list[HeadOutputs]) -> HeadOutputs:
    components = [p for p in parts if isinstance(p, GaussianComponents)]
    return GaussianComponents.cat(components) if components else th.cat([p for p in parts if isinstance(p, th.Tensor)])


class _KnowledgeOnce:
    """What the two buffers share: the outputs of every stored state, computed at the first minibatch."""

    head: KGRLHead | None = None  # the policy's head, given by KGRLPPO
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


class KGRLPPO(KGRLAlgorithm, PPOUpdate, PPO):
    """SB3's ``PPO`` whose rollout buffer computes each knowledge once per collected state (see the
    module), and which collects its rollouts in ``torch.inference_mode`` (SB3's ``no_grad`` also keeps
    autograd's version counters; the values are the same). Takes every argument of ``PPO``; with a
    policy that has no knowledge head (method ``rl``) it is plain PPO.

    Also takes torch-ac's semantics as options (:class:`~kgrl.algos.ppo_update.PPOUpdate`): ``value_loss``,
    ``init`` and ``bootstrap_truncated``; by default the update is SB3's ``PPO.train`` itself.

    :param compile_rollouts: act in the rollouts with ``torch.compile`` of the policy's forward pass
        (compiled at the first rollout, which takes a while; not saved with the model). The compiled kernels
        may round differently from the eager ones, so a run is not the same as without it; without a
        C++ compiler, or where compiling fails, it warns once and acts eagerly.
    :param train_threads: torch's intra-op threads during PPO's updates (None: as set for the process).
        With envs stepped in worker processes (``vec_env: shm``) the other cores idle while PPO updates,
        so 2 uses the second core there. Threads split some sums differently, so the run differs in the
        last bits from a one-thread run, and then in its trajectory.
    """

    kgrl_algo = "ppo_kgrl"

    def __init__(self, *args: Any, compile_rollouts: bool = False, train_threads: int | None = None, **kwargs: Any):
        self.compile_rollouts = compile_rollouts
        self.train_threads = train_threads
        self._compiled_forward: Any = None
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        if self.rollout_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.rollout_buffer_class = DictKnowledgeRolloutBuffer if dict_obs else KnowledgeRolloutBuffer
        super()._setup_model()
        if isinstance(self.rollout_buffer, _KnowledgeOnce) and isinstance(self.policy, KnowledgeSetMixin):
            self.rollout_buffer.head = self.policy.kgrl

    def train(self) -> None:
        threads, previous = self.train_threads, th.get_num_threads()
        if not threads or threads == previous:
            return super().train()
        th.set_num_threads(threads)
        try:
            super().train()
        finally:
            th.set_num_threads(previous)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_compiled_forward"]

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        compiled = None
        if self.compile_rollouts:
            if self._compiled_forward is None:
                self._compiled_forward = compiled_forward(self.policy)
            compiled = self._compiled_forward
        with forward_replaced(self.policy, compiled), th.inference_mode():
            return super().collect_rollouts(*args, **kwargs)


@contextlib.contextmanager
def forward_replaced(policy: th.nn.Module, forward: Callable[..., Any] | None) -> Iterator[None]:
    """Within the block, ``policy(...)`` calls ``forward`` (None: the policy's own ``forward``, unchanged).

    SB3's ``collect_rollouts`` acts by calling the policy module itself, and the policy may be any SB3
    policy (method ``rl`` trains SB3's own), so the compiled forward pass reaches it as the instance's
    ``forward`` for the block; the class's is back afterwards, whatever the block raised.
    """
    if forward is None:
        yield
        return
    policy.forward = forward  # type: ignore[method-assign]
    try:
        yield
    finally:
        del policy.forward


def compiled_forward(policy: th.nn.Module) -> Any:
    """``policy.forward`` through ``torch.compile``; where compiling fails at the first call (no C++
    compiler, an unsupported operation), a warning and the eager forward from then on."""
    import warnings

    import torch._inductor.config as inductor_config

    inductor_config.fallback_random = True  # sample actions with torch's own generator, as eagerly
    forward = th.compile(policy.forward, dynamic=False)

    def first_call(*args: Any, **kwargs: Any) -> Any:
        nonlocal call
        try:
            out = forward(*args, **kwargs)
        except Exception as e:  # the compiler's many error types; acting eagerly is always right
            warnings.warn(
                f"compile_rollouts: torch.compile failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                "acting eagerly",
                RuntimeWarning,
                stacklevel=2,
            )
            call = type(policy).forward.__get__(policy)
            return call(*args, **kwargs)
        call = forward
        return out

    call = first_call
    return lambda *args, **kwargs: call(*args, **kwargs)
