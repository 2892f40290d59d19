"""Evaluation over a fixed number of episodes: mean and minimum return, and the success rate where the env
defines success (its ``is_success`` info, as Fetch's; MiniGrid's reward, given only at the goal).
Elsewhere (CartPole, Pendulum, MountainCar, ...) there is no success rate: ``None``, and ``null`` in
``eval.json``, rather than a number that means nothing there."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from kgrl.budget import cap_episodes


@dataclasses.dataclass
class EvalResult:
    """Returns and successes of ``episodes`` evaluation episodes."""

    returns: list[float]
    lengths: list[int]
    successes: list[bool] | None  # None: the env does not define success
    deterministic: bool
    env: str = ""
    knowledge: list[str] = dataclasses.field(default_factory=list)
    seed: int | None = None
    goal_scale: float | None = None
    inner: bool = True  # whether the inner policy acted (False: knowledge alone, Table 2's "KG1+KG2")
    path: Path | None = None  # where it was saved, if it was

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def min_return(self) -> float:
        return float(np.min(self.returns))

    @property
    def success_rate(self) -> float | None:
        """The fraction of episodes that succeeded; None where the env does not define success."""
        return None if self.successes is None else float(np.mean(self.successes))

    def to_dict(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "knowledge": self.knowledge,
            "inner": self.inner,
            "episodes": len(self.returns),
            "deterministic": self.deterministic,
            "seed": self.seed,
            "goal_scale": self.goal_scale,
            "mean_return": self.mean_return,
            "std_return": float(np.std(self.returns)),
            "min_return": self.min_return,
            "success_rate": self.success_rate,
            "mean_length": float(np.mean(self.lengths)),
            "returns": self.returns,
            "successes": self.successes,
        }

    def summary(self) -> str:
        kg = ", ".join(self.knowledge) if self.knowledge else "none"
        kg += "" if self.inner else "; inner policy left out"
        success = "" if self.success_rate is None else f", success rate {self.success_rate:.2f}"
        return (
            f"{self.env}: mean return {self.mean_return:.3f}, min return {self.min_return:.3f}{success} "
            f"over {len(self.returns)} episodes "
            f"({'greedy' if self.deterministic else 'sampled'} actions; knowledge: {kg})"
        )


def evaluate(model: BaseAlgorithm, env: VecEnv, episodes: int, deterministic: bool) -> EvalResult:
    """Run ``episodes`` episodes. Success is the env's ``is_success`` info where it gives one (Fetch), else,
    on MiniGrid, a positive return (MiniGrid rewards only reaching the goal); other envs define none
    (``successes`` None). ``KGRL_MAX_FRAMES`` caps the episodes (:mod:`kgrl.budget`)."""
    episodes = cap_episodes(episodes)
    flags: list[float | None] = []

    def record(locals_: dict[str, Any], _globals: dict[str, Any]) -> None:
        i = locals_["i"]
        if locals_["done"] and locals_["episode_counts"][i] < locals_["episode_count_targets"][i]:
            flags.append(locals_["info"].get("is_success"))

    returns, lengths = evaluate_policy(
        model, env, n_eval_episodes=episodes, deterministic=deterministic, return_episode_rewards=True, callback=record
    )
    successes: list[bool] | None = None
    if flags and all(f is not None for f in flags):
        successes = [bool(f) for f in flags]
    elif rewards_only_success(env):
        successes = [r > 0 for r in returns]
    return EvalResult(
        returns=[float(r) for r in returns],
        lengths=[int(n) for n in lengths],
        successes=successes,
        deterministic=deterministic,
    )


def rewards_only_success(env: VecEnv) -> bool:
    """Whether ``env``'s reward is positive only for success: MiniGrid's and BabyAI's, whose only reward is
    ``1 - 0.9 * steps / max_steps`` at the goal (lava and time-outs give 0)."""
    from kgrl.envs.factory import is_minigrid

    spec = env.get_attr("spec", [0])[0]
    return spec is not None and is_minigrid(spec.id)
