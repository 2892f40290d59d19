"""SB3 policies with the KGRL actor, and the baselines' policies (BC's, A2T's, KoGuN's)."""

from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import KGRLHead
from kgrl.policies.fusion import A2TPolicy, KoGuNPolicy
from kgrl.policies.knowledge_only import KnowledgePolicy

__all__ = ["A2TPolicy", "KGRLActorCriticPolicy", "KGRLHead", "KnowledgePolicy", "KoGuNPolicy"]
