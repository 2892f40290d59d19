"""``KnowledgePolicy``: act with the knowledge alone (the paper's BC baseline, section 5).

The knowledge set is combined into one (:func:`kgrl.knowledge.resolve.as_one`: KG1+KG2+KG3 on MiniGrid,
KG1+KG2 on Fetch, A.1.4 and A.2.3). A mask becomes a uniform choice among the suggested actions (any
action where nothing is suggested); a probability output is sampled as it is; a Gaussian is sampled,
or acts at its mean when evaluated greedily (greedy discrete actions take the most probable action,
the first suggested one for a mask). The policy has no parameters: there is nothing to train.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs

from kgrl.knowledge.base import DiscreteOutput, GaussianOutput, Knowledge
from kgrl.knowledge.resolve import as_one, resolve
from kgrl.policies.core import action_size


class KnowledgePolicy(BasePolicy):
    """A policy that follows its knowledge, combined, and nothing else.

    :param observation_space: the env's observation space.
    :param action_space: Discrete or 1-D Box.
    :param knowledge: the knowledge, in priority order (names, ``module:function`` or
        :class:`~kgrl.knowledge.Knowledge`); saved models record the names.
    :param kwargs: ignored SB3 policy options (``net_arch`` and the like in a shared preset).
    """

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        lr_schedule: Any = None,
        knowledge: Sequence[str | Knowledge] = (),
        **kwargs: Any,
    ):
        super().__init__(observation_space, action_space)
        self.n_actions, self.action_dim = action_size(action_space)
        self.knowledge: list[Knowledge] = []
        self.set_knowledge(knowledge)

    @property
    def knowledge_names(self) -> list[str]:
        return [k.name for k in self.knowledge]

    def set_knowledge(self, knowledge: Sequence[str | Knowledge]) -> tuple[list[str], list[str]]:
        """Follow another knowledge set; returns ``(added, removed)`` names."""
        ks = resolve(knowledge)
        one = as_one(ks)
        one.check_action_space(self.n_actions, self.action_dim)
        for k in ks:
            k.check_observation_space(self.observation_space)
        old, new = self.knowledge_names, [k.name for k in ks]
        added = [n for n in new if n not in old]
        removed = [n for n in old if n not in new]
        self.knowledge, self.combined = ks, one
        return added, removed

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "knowledge": self.knowledge_names}

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """Actions in the env's units (SB3's ``predict`` clips Box actions to the bounds)."""
        if self.n_actions is not None:
            suggestion = self.combined(observation, self.n_actions)
            assert isinstance(suggestion, DiscreteOutput)
            probs, _ = suggestion.as_policy()
            return probs.argmax(dim=-1) if deterministic else th.multinomial(probs, 1).squeeze(-1)
        out = self.combined(observation, self.action_dim)  # an abstaining Gaussian acts where it abstains too
        assert isinstance(out, GaussianOutput)
        if deterministic:
            return out.mean
        return out.mean + th.randn_like(out.mean) * out.log_std.exp().expand_as(out.mean)
