"""SB3 callbacks for KGRL agents."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from kgrl.atomic import write_whole
from kgrl.policies import AttentionPolicy, KnowledgeSetMixin


def _flat(x: np.ndarray) -> np.ndarray:
    """``(steps, envs, *shape)`` as ``(steps * envs, *shape)``."""
    return x.reshape(-1, *x.shape[2:])


class AttentionLogger(BaseCallback):
    """Log the mean attention weight of the inner policy and of each knowledge while the agent learns.

    Recorded as ``rollout/weight/<name>`` (``inner`` for the inner policy), so ``progress.csv`` and
    TensorBoard show which knowledge the agent follows as it trains. A knowledge that abstains counts 0
    in the states where it abstains. With regulations, ``rollout/regulation/<name>`` is the mean
    probability mass each one removed from the unregulated mixture. On-policy algorithms: over every
    state of each rollout. Off-policy ones: every ``every`` steps, over the newest ``batch`` states of the
    replay buffer (read in place: no random draw, so logging changes nothing in the training).
    No sampling happens here. The knowledge functions are called only where some knowledge may abstain
    (whether it does is what they say) and the regulations only where there are some; otherwise the
    weights need only the query and the keys.

    :param every: off-policy: steps between two records.
    :param batch: off-policy: states the mean is taken over.
    """

    def __init__(self, every: int = 1000, batch: int = 256):
        super().__init__()
        self.every = every
        self.batch = batch
        self.last: dict[str, float] = {}
        self.last_removed: dict[str, float] = {}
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
        if not isinstance(self.model, OnPolicyAlgorithm):
            return
        buffer = self.model.rollout_buffer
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
        if obs is None or not isinstance(policy, AttentionPolicy):
            return
        weights = policy.knowledge_weights(obs)
        self.last = {name: float(np.mean(w)) for name, w in weights.items()}
        for name, value in self.last.items():
            self.logger.record(f"rollout/weight/{name}", value)
        if isinstance(policy, KnowledgeSetMixin) and policy.regulation_names:
            removed, _ = policy.regulation_effect(obs)
            self.last_removed = {name: float(np.mean(m)) for name, m in removed.items()}
            for name, value in self.last_removed.items():
                self.logger.record(f"rollout/regulation/{name}", value)


class EvalCurve(BaseCallback):
    """Evaluate the agent every ``every`` frames on envs of its own, one JSON line each in ``path``
    (``RUN_DIR/evaluations.jsonl``): ``frames``, ``mean_return``, ``min_return``, ``success_rate``,
    ``episodes``, ``deterministic``. It evaluates once at the start (frame 0) and once at the end.

    The evaluation draws from torch's, numpy's and Python's random states; they are saved before and
    put back after, so a run with an evaluation curve trains exactly as one without. The eval envs are
    made anew each time with the same seed, so every point is scored on the same episodes.

    :param make_env: builds the eval env (a ``VecEnv``); it is closed after each evaluation.
    :param resumed_at: the frame a resumed run goes on from: the points after it (written by the run
        that was killed, after its last checkpoint) are dropped, and none is written at the start.
    """

    def __init__(
        self,
        make_env: Any,
        path: Any,
        every: int,
        episodes: int,
        deterministic: bool,
        resumed_at: int | None = None,
    ):
        super().__init__()
        if every <= 0 or episodes <= 0:
            raise ValueError(f"EvalCurve needs every > 0 and episodes > 0, got {every} and {episodes}")
        self.make_env, self.every, self.episodes, self.deterministic = make_env, every, episodes, deterministic
        self.path = Path(path)
        self.resumed_at = resumed_at
        self._bucket = 0
        self._last_frames = -1

    def _on_training_start(self) -> None:
        self._bucket = self.num_timesteps // self.every
        if self.resumed_at is None:
            self.path.unlink(missing_ok=True)
            self._evaluate()
            return
        kept = [line for line in read_curve(self.path) if line["frames"] <= self.resumed_at]
        write_whole(self.path, "".join(json.dumps(p) + "\n" for p in kept))
        self._last_frames = kept[-1]["frames"] if kept else -1

    def _on_step(self) -> bool:
        if self.num_timesteps // self.every > self._bucket:
            self._bucket = self.num_timesteps // self.every
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps != self._last_frames:
            self._evaluate()

    def _evaluate(self) -> None:
        from kgrl.evaluation import evaluate
        from kgrl.rng import rng_state, set_rng_state

        state = rng_state(self.model)
        env = self.make_env()
        try:
            result = evaluate(self.model, env, self.episodes, deterministic=self.deterministic)
        finally:
            env.close()
            set_rng_state(state, self.model)
        point = {
            "frames": int(self.num_timesteps),
            "mean_return": result.mean_return,
            "min_return": result.min_return,
            "success_rate": result.success_rate,
            "episodes": len(result.returns),  # KGRL_MAX_FRAMES may cap them
            "deterministic": self.deterministic,
        }
        with self.path.open("a") as f:
            f.write(json.dumps(point) + "\n")
        self._last_frames = point["frames"]
        self.logger.record("eval/mean_return", point["mean_return"])
        if point["success_rate"] is not None:  # None: the env defines no success
            self.logger.record("eval/success_rate", point["success_rate"])


def read_curve(path: Any) -> list[dict[str, Any]]:
    """The points of an evaluation curve (``evaluations.jsonl``); a line cut short by a kill is skipped."""
    path = Path(path)
    if not path.is_file():
        return []
    points = []
    for line in path.read_text().splitlines():
        try:
            points.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return points


class RunLogSchedule(BaseCallback):
    """Write a log row every ``interval`` rollouts counted from the run's start (what SB3's
    ``log_interval`` does, counted from each ``learn`` call), with ``time/iterations`` for the whole run."""

    def __init__(self, interval: int):
        super().__init__()
        self.interval = interval

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        iteration = model.num_timesteps // (model.n_steps * model.n_envs)  # type: ignore[attr-defined]
        if iteration % self.interval == 0:
            model.dump_logs(iteration)  # type: ignore[attr-defined]
