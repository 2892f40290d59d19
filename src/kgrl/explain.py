"""Which knowledge the agent follows, step by step (paper Figure 4).

:func:`attention_trace` plays one episode and records, at every step, the attention weight of the
inner policy and of each knowledge, the action taken and the reward; :func:`plot_trace` draws it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from kgrl.errors import ConfigError


@dataclasses.dataclass
class AttentionTrace:
    """One episode: ``weights[name][t]`` is the weight of ``name`` ("inner" or a knowledge) at step t."""

    weights: dict[str, list[float]]
    actions: list[Any]
    rewards: list[float]

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.rewards))

    def to_dict(self) -> dict[str, Any]:
        return {
            "weights": self.weights,
            "actions": self.actions,
            "rewards": self.rewards,
            "return": self.episode_return,
        }


def attention_trace(
    model: BaseAlgorithm, env: VecEnv, deterministic: bool = False, max_steps: int = 10_000
) -> AttentionTrace:
    """Play one episode in the first env of ``env`` and record the attention weights at every step."""
    policy = model.policy
    if not hasattr(policy, "knowledge_weights"):
        raise ConfigError("this model has no knowledge attention to explain (it was trained with method 'rl')")
    obs = env.reset()
    weights: dict[str, list[float]] = {}
    actions: list[Any] = []
    rewards: list[float] = []
    for _ in range(max_steps):
        for name, w in policy.knowledge_weights(obs).items():
            weights.setdefault(name, []).append(float(w[0]))
        action, _ = model.predict(obs, deterministic=deterministic)
        obs, reward, done, _ = env.step(action)
        actions.append(np.asarray(action[0]).tolist())
        rewards.append(float(reward[0]))
        if done[0]:
            break
    return AttentionTrace(weights=weights, actions=actions, rewards=rewards)


def plot_trace(trace: AttentionTrace, out_path: str | Path, title: str = "") -> Path:
    """Weights against the step, one line per knowledge (and the inner policy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_path = Path(out_path)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, w in trace.weights.items():
        ax.plot(range(len(w)), w, label=name, linestyle="--" if name == "inner" else "-")
    ax.set_xlabel("step")
    ax.set_ylabel("attention weight")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title or f"attention over one episode (return {trace.episode_return:.2f})")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    fig.tight_layout()
    fig.savefig(out_path, dpi=120)
    plt.close(fig)
    return out_path


def save_trace(trace: AttentionTrace, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(trace.to_dict(), indent=2))
    return path
