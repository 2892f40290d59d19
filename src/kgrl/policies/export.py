"""A trained KGRL agent as knowledge for another agent (paper Figure 5, Table 3): its inner actor and keys.

The artifact's format, and reading it back as knowledge, are :mod:`kgrl.knowledge.learned`'s; this module
takes the parts out of a trained SB3 model, so it sits above the policies it reads.
"""

from __future__ import annotations

import copy
import time
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from kgrl.errors import ConfigError
from kgrl.knowledge.learned import ARTIFACT_FORMAT, InnerActor
from kgrl.policies.core import KnowledgeSetMixin
from kgrl.policies.sac import KGRLSACPolicy


def inner_actor_of(model: BaseAlgorithm) -> InnerActor:
    """A copy (on the CPU) of ``model``'s inner actor: PPO/A2C with ``KGRLActorCriticPolicy`` or SAC
    with ``KGRLSACPolicy``.

    :raises ConfigError: if ``model``'s policy is not a KGRL policy (it has no inner actor and keys).
    """
    policy = model.policy
    if not isinstance(policy, KnowledgeSetMixin):
        raise ConfigError(
            f"only a KGRL agent can be exported: this one's policy is {type(policy).__name__}, which holds no inner "
            "actor and keys (--method kgrl trains one)"
        )
    if isinstance(policy, KGRLSACPolicy):  # SB3's actor layers are the inner policy
        actor = policy.actor
        parts: tuple[Any, ...] = (actor.features_extractor, actor.latent_pi, actor.mu, actor.log_std)
        normalize = actor.normalize_images
    else:
        log_std = None if policy.discrete else policy.log_std
        parts = (policy.pi_features_extractor, policy.mlp_extractor.policy_net, policy.action_net, log_std)
        normalize = policy.normalize_images
    extractor, latent, head, log_std = (copy.deepcopy(p) for p in parts)
    actor = InnerActor(policy.observation_space, policy.action_space, extractor, latent, head, log_std, normalize).cpu()
    actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    return actor


def export_agent(model: BaseAlgorithm, name: str, source: dict[str, Any] | None = None) -> dict[str, Any]:
    """The artifact of a trained KGRL agent (see :mod:`kgrl.knowledge.learned`), ready for
    :func:`kgrl.knowledge.learned.save_artifact`.

    :param name: the exported agent's name, shown in its knowledge's description.
    :param source: what to record of where it came from (run directory, env, ...), besides its frames and
        the export time.
    """
    actor = inner_actor_of(model)
    policy = model.policy
    assert isinstance(policy, KnowledgeSetMixin)  # inner_actor_of refused any other
    keys = policy.kgrl.keys
    return {
        "kgrl_artifact": ARTIFACT_FORMAT,
        "name": name,
        "actor": actor,
        "keys": {n: keys.key(n).detach().cpu().clone() for n in keys.names},
        "observation_space": actor.observation_space,
        "action_space": actor.action_space,
        "source": {
            "frames": int(model.num_timesteps),
            "exported": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **(source or {}),
        },
    }


__all__ = ["export_agent", "inner_actor_of"]
