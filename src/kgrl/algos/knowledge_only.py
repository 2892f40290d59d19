"""``KnowledgeOnlyAgent``: the paper's BC baseline, an SB3 algorithm that acts with the knowledge and
trains nothing (``--method bc``).

It holds a :class:`~kgrl.policies.knowledge_only.KnowledgePolicy`, saves and loads as any SB3 model
(the knowledge by name) and evaluates like any agent; :meth:`learn` collects no frames. The paper's
BC row (section 5) is this: "an agent follows only the external knowledge".
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm

from kgrl.algos.base import KGRLAlgorithm
from kgrl.policies.knowledge_only import KnowledgePolicy


class KnowledgeOnlyAgent(KGRLAlgorithm, BaseAlgorithm):
    """An algorithm whose policy is its knowledge: nothing is learned, ``num_timesteps`` stays 0.

    :param policy: :class:`KnowledgePolicy` (or its name, ``"KnowledgePolicy"``).
    :param env: the env (or its id), as for any SB3 algorithm.
    :param policy_kwargs: ``knowledge``: the knowledge to follow, combined in order.
    """

    kgrl_algo = "bc"
    policy_aliases = {"KnowledgePolicy": KnowledgePolicy}  # noqa: RUF012 (SB3's own class attribute)
    policy: KnowledgePolicy

    def __init__(
        self,
        policy: str | type[KnowledgePolicy],
        env: Any,
        learning_rate: float = 0.0,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        device: str = "auto",
        seed: int | None = None,
        _init_setup_model: bool = True,
        **unused: Any,
    ):
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(gym.spaces.Discrete, gym.spaces.Box),
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)

    def learn(
        self,
        total_timesteps: int = 0,
        callback: Any = None,
        log_interval: int = 100,
        tb_log_name: str = "BC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> KnowledgeOnlyAgent:
        """Train nothing: the knowledge is the policy."""
        return self
