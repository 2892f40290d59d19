"""SB3 callbacks for KGRL agents."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm


def _flat(x: np.ndarray) -> np.ndarray:
    """``(steps, envs, *shape)`` as ``(steps * envs, *shape)``."""
    return x.reshape(-1, *x.shape[2:])


class AttentionLogger(BaseCallback):
    """Log the mean attention weight of the inner policy and of each knowledge while the agent learns.

    Recorded as ``rollout/weight/<name>`` (``inner`` for the inner policy), so ``progress.csv`` and
    TensorBoard show which knowledge the agent follows as it trains. On-policy algorithms: over every
    state of each rollout. Off-policy ones: every ``every`` steps, over the newest ``batch`` states of the
    replay buffer (read in place: no random draw, so logging changes nothing in the training).
    No sampling happens here and the knowledge functions are not called: the weights need only the
    query and the keys.

    :param every: off-policy: steps between two records.
    :param batch: off-policy: states the mean is taken over.
    """

    def __init__(self, every: int = 1000, batch: int = 256):
        super().__init__()
        self.every = every
        self.batch = batch
        self.last: dict[str, float] = {}
        self._bucket = 0

    def _on_training_start(self) -> None:
        self._bucket = self.num_timesteps // self.every  # a resumed run records at the same frames

    def _on_step(self) -> bool:
        # Every `every` frames (n_envs at a time, so by bucket rather than by exact multiple).
        if isinstance(self.model, OffPolicyAlgorithm) and self.num_timesteps // self.every > self._bucket:
            self._bucket = self.num_timesteps // self.every
            self._record(self._replay_states())
        return True

    def _on_rollout_end(self) -> None:
        buffer = getattr(self.model, "rollout_buffer", None)
        if isinstance(buffer, DictRolloutBuffer):
            self._record({k: _flat(v) for k, v in buffer.observations.items()})
        elif isinstance(buffer, RolloutBuffer):
            self._record(_flat(buffer.observations))

    def _replay_states(self) -> Any:
        buffer = self.model.replay_buffer  # type: ignore[attr-defined]
        filled = buffer.buffer_size if buffer.full else buffer.pos
        if filled == 0:
            return None
        # The newest states: the rows just before pos, wrapping around once the buffer is full.
        rows = np.arange(buffer.pos - min(self.batch, filled), buffer.pos) % buffer.buffer_size
        obs = buffer.observations
        if isinstance(obs, dict):
            return {k: _flat(v[rows]) for k, v in obs.items()}
        return _flat(obs[rows])

    def _record(self, obs: Any) -> None:
        policy = self.model.policy
        if obs is None or not hasattr(policy, "knowledge_weights"):
            return
        weights = policy.knowledge_weights(obs)
        self.last = {name: float(np.mean(w)) for name, w in weights.items()}
        for name, value in self.last.items():
            self.logger.record(f"rollout/weight/{name}", value)
