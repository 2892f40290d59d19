"""Jump-Start RL on PPO (Uchendu et al., ICML 2023): a guide opens each episode, the learner takes over.

The training env's episodes open with ``h`` steps of the guide (:class:`~kgrl.envs.guide.GuidePrefix`,
inside ``reset()``): the learner collects, and PPO updates on, its own steps only. ``h`` follows one of the
paper's two switching schemes:

- ``curriculum`` (the default, the paper's Algorithm 1): ``h`` starts at the guide's typical episode length
  ``H`` and falls in ``stages`` equal steps to 0. It moves to the next stage when the mean return of the
  last ``window`` training episodes of the stage reaches the best such mean of the earlier stages, less
  ``tolerance`` of its size (the first stage moves on once it has ``window`` episodes);
- ``random``: each episode's ``h`` is drawn from ``0 .. H``.

``h``, the stage and the guide's steps before each rollout are logged (``jsrl/horizon``, ``jsrl/stage``,
``jsrl/guide_steps``) and saved with the model, so a resumed run goes on from the same stage. The learner's
frames (``num_timesteps``) do not include the guide's. Evaluation uses envs without the guide: the learner
alone.
"""

from __future__ import annotations

import statistics
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from kgrl.algos.base import KGRLAlgorithm

SWITCHING = ("curriculum", "random")


class JSRLPPO(KGRLAlgorithm, PPO):
    """SB3's PPO whose training envs open each episode with a guide's steps (see the module docstring).

    :param guide_horizon: ``H``, the guide's typical episode length (``kgrl train`` measures it).
    :param switching: ``curriculum`` or ``random``.
    :param stages: the curriculum's steps from ``H`` to 0.
    :param tolerance: how far below the best earlier stage's mean return a stage may be and still move on,
        as a fraction of that mean's size.
    :param window: the training episodes a stage's mean return is taken over.
    """

    kgrl_algo = "jsrl_ppo"

    def __init__(
        self,
        policy: Any,
        env: Any,
        guide_horizon: int = 0,
        switching: str = "curriculum",
        stages: int = 10,
        tolerance: float = 0.05,
        window: int = 20,
        **kwargs: Any,
    ):
        if switching not in SWITCHING:
            raise ValueError(f"switching must be one of {', '.join(SWITCHING)}, got {switching!r}")
        if stages < 1 or window < 1 or not 0 <= tolerance < 1 or guide_horizon < 0:
            raise ValueError(
                f"JSRL needs stages >= 1, window >= 1, 0 <= tolerance < 1 and guide_horizon >= 0, got {stages}, "
                f"{window}, {tolerance} and {guide_horizon}"
            )
        self.guide_horizon, self.switching = int(guide_horizon), switching
        self.stages, self.tolerance, self.window = int(stages), float(tolerance), int(window)
        self.jsrl_stage = 0
        self.jsrl_best: float | None = None  # the best earlier stage's mean return
        self.jsrl_stage_returns: list[float] = []  # the returns of this stage's training episodes
        super().__init__(policy, env, **kwargs)

    @property
    def horizon(self) -> int:
        """The guide's steps now: the curriculum's stage's, or (random switching) the most an episode draws."""
        if self.switching == "random":
            return self.guide_horizon
        return round(self.guide_horizon * (1 - self.jsrl_stage / self.stages))

    def _set_horizon(self, env: VecEnv) -> None:
        env.env_method("set_guide_horizon", self.horizon, self.switching == "random")

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.env is not None:  # before SB3 resets the envs: the first episodes open with the guide too
            self._set_horizon(self.env)
        return super()._setup_learn(*args, **kwargs)

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        self._set_horizon(env)
        # Recorded before the rollout: the row a rollout's end writes says what the rollout ran with.
        self.logger.record("jsrl/horizon", self.horizon)
        self.logger.record("jsrl/stage", self.jsrl_stage)
        self.logger.record("jsrl/guide_steps", sum(env.get_attr("guide_steps")))  # before this rollout
        collected = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        self.advance()
        return collected

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: Any = None) -> None:
        super()._update_info_buffer(infos, dones)
        self.jsrl_stage_returns += [float(i["episode"]["r"]) for i in infos if "episode" in i]

    def advance(self) -> bool:
        """Move the curriculum to its next stage where this stage's recent mean return has come close
        enough to the best of the earlier stages; whether it moved."""
        if self.switching != "curriculum" or self.jsrl_stage >= self.stages:
            return False
        if len(self.jsrl_stage_returns) < self.window:
            return False
        mean = statistics.fmean(self.jsrl_stage_returns[-self.window :])
        best = self.jsrl_best
        if best is not None and mean < best - self.tolerance * abs(best):
            return False
        self.jsrl_best = mean if best is None else max(best, mean)
        self.jsrl_stage += 1
        self.jsrl_stage_returns = []
        return True
