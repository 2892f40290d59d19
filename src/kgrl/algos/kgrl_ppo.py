"""PPO for KGRL policies with each knowledge computed once per collected state.

SB3's PPO calls the policy's ``evaluate_actions`` on every minibatch of every epoch, so a KGRL policy
calls its knowledge ``n_epochs`` times (4 in the paper's setting) on each collected state, and once
more while acting. The knowledge reads no learned parameter, so its outputs on a state do not change
between epochs: :class:`KnowledgeRolloutBuffer` computes them once per rollout, for every state of the
buffer in a few large batches, and each minibatch it samples carries its rows in a field of its own
(``knowledge``), which :class:`KGRLPPO`'s update hands to the policy's ``evaluate_actions``
(``knowledge_outputs=``): the way sb3-contrib's ``MaskablePPO`` carries its action masks from its
``MaskableRolloutBuffer`` to its policy. The update is :class:`~kgrl.algos.ppo_update.PPOUpdate`'s, SB3's
``PPO.train`` term for term; ``_setup_model`` is extended, to give the buffer the policy's head, and
``collect_rollouts``, to collect in inference mode (and, as an option, compiled).

Exact: the same functions of the same states, so a rule gives the same bits as it would again in the
minibatch; a knowledge that is itself a network (an exported agent) may differ in the last bit where
its matrix products round differently for another batch size (as they already do between PPO's epochs,
which draw other minibatches).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.type_aliases import TensorDict

from kgrl.algos.base import KGRLAlgorithm
from kgrl.algos.ppo_update import PPOUpdate
from kgrl.envs.shm_vec_env import SharedMemoryVecEnv, available_cpus
from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import GaussianComponents, HeadOutputs, KGRLHead

CHUNK = 4096  # states per knowledge call when the buffer computes its outputs


def _rows(outputs: HeadOutputs, index: th.Tensor) -> HeadOutputs:
    """The rows ``index`` of :meth:`~kgrl.policies.core.KGRLHead.knowledge_outputs`' outputs."""
    if isinstance(outputs, GaussianComponents):
        return outputs.rows(index)
    return outputs[index]


def _cat(parts: list[HeadOutputs]) -> HeadOutputs:
    """:meth:`~kgrl.policies.core.KGRLHead.knowledge_outputs`' outputs of consecutive chunks, as one."""
    components = [p for p in parts if isinstance(p, GaussianComponents)]
    return GaussianComponents.cat(components) if components else th.cat([p for p in parts if isinstance(p, th.Tensor)])


class KnowledgeRolloutBufferSamples(NamedTuple):
    """SB3's ``RolloutBufferSamples`` and the knowledge's outputs on the same states (None: no knowledge)."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    knowledge: Any


class DictKnowledgeRolloutBufferSamples(NamedTuple):
    """SB3's ``DictRolloutBufferSamples`` and the knowledge's outputs on the same states (None: no knowledge)."""

    observations: TensorDict
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    knowledge: Any


KNOWLEDGE_SAMPLES = (KnowledgeRolloutBufferSamples, DictKnowledgeRolloutBufferSamples)


class _KnowledgeOnce:
    """What the two buffers share: the outputs of every stored state, computed at the first minibatch (once
    ``get`` has flattened the stored states), and each minibatch's rows of them in its samples."""

    head: KGRLHead | None = None  # the policy's head, given by KGRLPPO
    buffer_size: int
    n_envs: int
    device: th.device

    def reset(self) -> None:
        super().reset()  # type: ignore[misc]
        self._knowledge: tuple[list[str], Any] | None = None  # (the set's names, its outputs)

    def _obs_rows(self, start: int, stop: int) -> Any:
        raise NotImplementedError

    def _knowledge_rows(self, batch_inds: np.ndarray) -> Any:
        """The knowledge's outputs on the stored states ``batch_inds``; None where the policy has none."""
        head = self.head
        if head is None or not head.knowledge:
            return None
        if self._knowledge is None or self._knowledge[0] != head.names:  # a set changed since: what PPO would see
            n = self.buffer_size * self.n_envs
            with th.no_grad():
                outputs = _cat(
                    [head.knowledge_outputs(self._obs_rows(i, min(i + CHUNK, n))) for i in range(0, n, CHUNK)]
                )
            self._knowledge = (head.names, outputs)
        return _rows(self._knowledge[1], th.as_tensor(batch_inds, device=self.device))


class KnowledgeRolloutBuffer(_KnowledgeOnce, RolloutBuffer):
    """SB3's ``RolloutBuffer`` whose samples also carry the knowledge's outputs, computed once per stored state."""

    def _obs_rows(self, start: int, stop: int) -> th.Tensor:
        return self.to_torch(self.observations[start:stop])  # flattened by get() before any minibatch

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> KnowledgeRolloutBufferSamples:  # type: ignore[override]
        return KnowledgeRolloutBufferSamples(*super()._get_samples(batch_inds, env), self._knowledge_rows(batch_inds))


class DictKnowledgeRolloutBuffer(_KnowledgeOnce, DictRolloutBuffer):
    """The same for dict observations (SB3's ``DictRolloutBuffer``)."""

    def _obs_rows(self, start: int, stop: int) -> dict[str, th.Tensor]:
        return {k: self.to_torch(v[start:stop]) for k, v in self.observations.items()}

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> DictKnowledgeRolloutBufferSamples:  # type: ignore[override]
        samples = super()._get_samples(batch_inds, env)
        return DictKnowledgeRolloutBufferSamples(*samples, self._knowledge_rows(batch_inds))


class KGRLPPO(KGRLAlgorithm, PPOUpdate):
    """SB3's ``PPO`` whose rollout buffer computes each knowledge once per collected state and hands it to
    each minibatch (see the module), and which collects its rollouts in ``torch.inference_mode`` (SB3's
    ``no_grad`` also keeps autograd's version counters; the values are the same). Takes every argument of
    ``PPO``; with a policy that has no knowledge head (method ``rl``) it is plain PPO.

    Also takes torch-ac's semantics as options (:class:`~kgrl.algos.ppo_update.PPOUpdate`): ``value_loss``,
    ``init`` and ``bootstrap_truncated``; by default the update is SB3's ``PPO.train``, term for term.

    :param compile_rollouts: act in the rollouts with ``torch.compile`` of the policy's forward pass
        (compiled at the first rollout, which takes a while; not saved with the model). The compiled kernels
        may round differently from the eager ones, so a run is not the same as without it; without a
        C++ compiler, or where compiling fails, it warns once and acts eagerly.
    :param train_threads: torch's intra-op threads during PPO's updates. None (the default): 2 where the envs
        step in worker processes (a :class:`~kgrl.envs.shm_vec_env.SharedMemoryVecEnv` of several slices, whose
        workers idle while PPO updates) and this process may use 2 cores, else as set for the process. Two
        threads split some sums differently, so such a run differs in the last bits from a one-thread run, and
        then in its trajectory; it is the same run again for its seed on the same machine.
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
        if isinstance(self.rollout_buffer, _KnowledgeOnce) and isinstance(self.policy, KGRLActorCriticPolicy):
            self.rollout_buffer.head = self.policy.kgrl

    def evaluate_minibatch(self, batch: Any, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, Any]:
        """The policy's ``evaluate_actions``, given the knowledge's outputs the minibatch carries; where it carries
        none (SB3's own policy for method ``rl``, or a KGRL policy without knowledge), SB3's call."""
        policy = self.policy
        carried = isinstance(batch, KNOWLEDGE_SAMPLES) and batch.knowledge is not None
        if carried and isinstance(policy, KGRLActorCriticPolicy):
            values, log_prob, entropy = policy.evaluate_actions(
                batch.observations, actions, knowledge_outputs=batch.knowledge
            )
            return values, log_prob, entropy, None
        return super().evaluate_minibatch(batch, actions)

    def update_threads(self) -> int | None:
        """The threads PPO's update runs on (see ``train_threads``); None: as set for the process."""
        if self.train_threads is not None:
            return self.train_threads
        idle_workers = isinstance(self.env, SharedMemoryVecEnv) and len(self.env.slices) > 1
        return 2 if idle_workers and available_cpus() >= 2 else None

    def train(self) -> None:
        threads, previous = self.update_threads(), th.get_num_threads()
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
    policy.forward = forward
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
