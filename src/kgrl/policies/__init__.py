"""SB3 policies with the KGRL actor, and the baselines' and peers' policies (BC's, A2T's, KoGuN's, residual SAC's)."""

from typing import Any

from kgrl.knowledge.base import Knowledge, Regulation
from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import (
    AttentionPolicy,
    ContinuousKGRLHead,
    DiscreteKGRLHead,
    HeadOptions,
    KGRLHead,
    KnowledgeSetMixin,
    make_head,
)
from kgrl.policies.fusion import A2TPolicy, KoGuNPolicy
from kgrl.policies.knowledge_only import KnowledgePolicy
from kgrl.policies.multipolar import MultipolarPolicy
from kgrl.policies.residual import ResidualActorCriticPolicy, ResidualSACPolicy


def policy_knowledge(policy: Any) -> list[Knowledge]:
    """The knowledge a policy holds: a KGRL policy's head's, or a baseline's or peer's policy's own (BC's
    :class:`KnowledgePolicy`, :class:`A2TPolicy`, :class:`KoGuNPolicy`, :class:`MultipolarPolicy`, the residual
    policies); none for any
    other policy."""
    if isinstance(policy, KnowledgeSetMixin):
        return list(policy.kgrl.knowledge)
    peers = (KnowledgePolicy, A2TPolicy, KoGuNPolicy, MultipolarPolicy, ResidualSACPolicy, ResidualActorCriticPolicy)
    if isinstance(policy, peers):
        return list(policy.knowledge)
    return []


def policy_regulations(policy: Any) -> list[Regulation]:
    """The regulations a policy holds: a KGRL policy's head's; none for any other policy."""
    return list(policy.kgrl.regulations) if isinstance(policy, KnowledgeSetMixin) else []


__all__ = [
    "A2TPolicy",
    "AttentionPolicy",
    "ContinuousKGRLHead",
    "DiscreteKGRLHead",
    "HeadOptions",
    "KGRLActorCriticPolicy",
    "KGRLHead",
    "KnowledgePolicy",
    "KnowledgeSetMixin",
    "KoGuNPolicy",
    "MultipolarPolicy",
    "ResidualActorCriticPolicy",
    "ResidualSACPolicy",
    "make_head",
    "policy_knowledge",
    "policy_regulations",
]
